"""``docs/results.md`` and its figures, regenerated from every ``docs/results/*.json`` (nothing typed by hand).

Each experiment gets a section: what it asks, the commit and command that produced it, its splits, and one table per
protocol: a row per model, a column per split, each cell the median AP50 over the seeds with its range, and for every
model but the control its gain over the control's median and whether the two arms' seed ranges overlap. Figures (PNG,
beside the JSON files): AP50 per split (median, range as error bars) and, where the walk has several stages of the
memory's life, AP50 per stage.
"""
import glob
import json
import math
import os
import statistics
from typing import Dict, List, Optional, Sequence

from ..io import atomic_write

__all__ = ["load_results", "summarize", "write_report"]

CONTROL = "control"


def load_results(results_dir: str) -> List[Dict]:
    results = []
    for path in sorted(glob.glob(os.path.join(results_dir, "*.json"))):
        with open(path) as f:
            try:
                data = json.load(f)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: not valid JSON ({e})") from e
        if not isinstance(data, dict) or "rows" not in data or "experiment" not in data:
            raise ValueError(f"{path}: not an experiment result (needs 'experiment' and 'rows')")
        results.append(data)
    return results


def _finite(values: Sequence) -> List[float]:
    return [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]


def summarize(values: Sequence) -> Optional[Dict[str, float]]:
    """Median, min and max of the finite values (None when there are none)."""
    v = _finite(values)
    if not v:
        return None
    return {"median": statistics.median(v), "min": min(v), "max": max(v), "n": len(v)}


def _cell(summary: Optional[Dict]) -> str:
    if summary is None:
        return "–"
    if summary["n"] == 1:
        return f"{summary['median']:.2f}"
    return f"{summary['median']:.2f} [{summary['min']:.2f}–{summary['max']:.2f}]"


def _rows(result: Dict, protocol: str) -> List[Dict]:
    return [r for r in result["rows"] if r["protocol"] == protocol]


def _table(result: Dict, protocol: str) -> List[str]:
    rows = _rows(result, protocol)
    splits = list(dict.fromkeys(r["split"] for r in rows))
    models = list(dict.fromkeys(r["model"] for r in rows))
    by_key = {(r["model"], r["split"]): summarize(r["ap50"]) for r in rows}
    has_control = any(m == CONTROL for m in models)
    head = ["model"] + [f"{s}" for s in splits]
    if has_control:
        head += [f"{s}: gain over control" for s in splits]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for model in models:
        cells = [model] + [_cell(by_key.get((model, s))) for s in splits]
        if has_control:
            for s in splits:
                mine, control = by_key.get((model, s)), by_key.get((CONTROL, s))
                if model == CONTROL or mine is None or control is None:
                    cells.append("")
                    continue
                separate = mine["min"] > control["max"] or mine["max"] < control["min"]
                cells.append(f"{mine['median'] - control['median']:+.2f} "
                             f"({'ranges apart' if separate else 'ranges overlap'})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str) -> None:
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)


def _figure_ap50(result: Dict, path: str) -> bool:
    plt = _pyplot()
    rows = _rows(result, "scene") or result["rows"]
    splits = list(dict.fromkeys(r["split"] for r in rows))
    models = list(dict.fromkeys(r["model"] for r in rows))
    if not splits or not models:
        return False
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(splits) * max(1, len(models)) / 2, 3.2))
    width = 0.8 / len(models)
    for i, model in enumerate(models):
        xs, ys, lo, hi = [], [], [], []
        for j, split in enumerate(splits):
            row = next((r for r in rows if r["model"] == model and r["split"] == split), None)
            s = summarize(row["ap50"]) if row else None
            if s is None:
                continue
            xs.append(j + (i - (len(models) - 1) / 2) * width)
            ys.append(s["median"])
            lo.append(s["median"] - s["min"])
            hi.append(s["max"] - s["median"])
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=model)
    ax.set_xticks(range(len(splits)))
    ax.set_xticklabels(splits)
    ax.set_ylabel("AP50 (%)")
    ax.set_title(f"{result['experiment']}: AP50 ({rows[0]['protocol']} protocol; median, range over seeds)",
                 fontsize=9)
    ax.legend(fontsize=8)
    _save(plt, fig, path)
    return True


def _figure_stages(result: Dict, path: str) -> bool:
    rows = [r for r in result["rows"] if len([s for s, v in r.get("per_stage", {}).items() if _finite(v)]) > 1]
    if not rows:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    for r in rows:
        stages = [s for s, v in r["per_stage"].items() if _finite(v)]
        medians = [summarize(r["per_stage"][s])["median"] for s in stages]
        ax.plot(range(len(stages)), medians, marker="o", label=f"{r['model']} {r['split']} ({r['protocol']})")
        ax.set_xticks(range(len(stages)))
        ax.set_xticklabels([f"episodes {s}" for s in stages], fontsize=8)
    ax.set_ylabel("AP50 (%), median over seeds")
    ax.set_title(f"{result['experiment']}: AP50 by stage of the memory's life", fontsize=9)
    ax.legend(fontsize=7)
    _save(plt, fig, path)
    return True


def _figure_curve(result: Dict, path: str) -> bool:
    curve = result.get("base_curve") or {}
    points = [(it, ap) for it, ap in curve.get("points", []) if ap is not None]
    if not points:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.0))
    ax.plot([p[0] for p in points], [p[1] for p in points], marker="o")
    ax.set_xlabel("base training iteration")
    ax.set_ylabel(f"AP50 on {curve.get('split')} (%)")
    ax.set_title(f"{result['experiment']}: the base detector's learning curve", fontsize=9)
    _save(plt, fig, path)
    return True


def write_report(results_dir: str, output: str, figures: bool = True) -> str:
    """Write ``output`` (markdown) from every result in ``results_dir``; returns its text."""
    results = load_results(results_dir)
    lines = [
        "# Results",
        "",
        "Generated by `tools/run_experiments.py` from `docs/results/*.json`; do not edit by hand. AP50 is COCO AP at "
        "IoU 0.5 in percent; each cell is the median over the seeds with [min–max]. The control is the same base "
        "detector fine-tuned as long, with the same optimiser and data, without memory.",
        "",
    ]
    for result in results:
        name = result["experiment"]
        lines += [f"## {name}", ""]
        if result.get("description"):
            lines += [result["description"], ""]
        lines += [f"- command: `python tools/run_experiments.py {name}` (`{result.get('config', '')}`), "
                  f"commit `{result.get('commit', 'unknown')}`, wall time {result.get('wall_time_s', 0):.0f} s "
                  "for the stages that were not reused",
                  f"- seeds: {result.get('seeds')}; base {result.get('base_iterations')} iterations, each arm "
                  f"fine-tuned {result.get('finetune_iterations')} more"]
        for split, s in (result.get("splits") or {}).items():
            lines.append(f"- split `{split}`: style {s['style']}, {s['scenes']} scenes x {s['episodes']} episodes x "
                         f"{s['frames']} frames (seed {s['seed']})")
        curve = [(it, ap) for it, ap in (result.get("base_curve") or {}).get("points", []) if ap is not None]
        if curve:
            lines.append(f"- the base detector's AP50 on `{result['base_curve']['split']}` while it trained: " +
                         ", ".join(f"{ap:.2f} at {it}" for it, ap in curve))
        lines.append("")
        for protocol in dict.fromkeys(r["protocol"] for r in result["rows"]):
            lines += [f"Protocol `{protocol}`:", ""] + _table(result, protocol) + [""]
        if figures:
            folder = os.path.dirname(output)
            for kind, draw in (("ap50", _figure_ap50), ("stages", _figure_stages), ("base_curve", _figure_curve)):
                path = os.path.join(results_dir, f"{name}_{kind}.png")
                if draw(result, path):
                    lines += [f"![{name} {kind}]({os.path.relpath(path, folder)})", ""]
    text = "\n".join(lines)
    atomic_write(output, lambda f: f.write(text.encode()))
    return text
