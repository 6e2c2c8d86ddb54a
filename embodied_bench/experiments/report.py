"""``docs/results.md`` and its figures, regenerated from every ``docs/results/*.json`` (nothing typed by hand; the
figures of benchmarks that docs/speed.md quotes, in ``docs/results/benchmarks/``, are not experiment results).

Each experiment gets a section: what it asks, the commit and command that produced it, its splits, and one table per
protocol (and evaluation variant): a row per model, a column per split, each cell the median AP50 over the seeds with
its range, and for every model but the controls its gain over its control's median (the control fine-tuned as many
iterations from the same base: ``control``, or ``control_<...>`` for arms with their own length or base), whether
the two arms' seed ranges overlap, and the gain at each seed (both arms fine-tuned with that seed). Figures (PNG,
beside the JSON files): AP50 per split (median, range as error bars); where the walk has several stages of the
memory's life, AP50 per stage; where arms ran with geometric noise (``MODEL.MEMORY.NOISE.*`` in their opts), AP50
against the noise factor.
"""
import glob
import json
import math
import os
import statistics
from typing import Dict, List, Optional, Sequence

from detic_memory.io import atomic_write
from detic_memory.memory.box_write import AUTO_CHOICE_ON

__all__ = ["controls_of", "load_result", "load_results", "ranges_apart", "summarize", "write_report"]

CONTROL = "control"


def load_result(path: str) -> Dict:
    """One ``docs/results/<name>.json``; ValueError naming the file when it is not valid JSON or not a result."""
    with open(path) as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(data, dict) or "rows" not in data or "experiment" not in data:
        raise ValueError(f"{path}: not an experiment result (needs 'experiment' and 'rows')")
    return data


def load_results(results_dir: str) -> List[Dict]:
    return [load_result(path) for path in sorted(glob.glob(os.path.join(results_dir, "*.json")))]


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


def _rows(result: Dict, protocol: str, variant: str = "") -> List[Dict]:
    return [r for r in result["rows"] if r["protocol"] == protocol and r.get("variant", "") == variant]


def _tables(result: Dict) -> List[str]:
    """One table per (protocol, evaluation variant), in the order the rows come."""
    lines = []
    for protocol, variant in dict.fromkeys((r["protocol"], r.get("variant", "")) for r in result["rows"]):
        head = f"Protocol `{protocol}`"
        if variant:
            opts = next((r.get("eval_opts") for r in result["rows"] if r.get("variant") == variant), None) or []
            head += f", evaluation `{variant}`" + (" (at test time: `" + " ".join(opts) + "`)" if opts else "")
        lines += [head + ":", ""] + _table(result, protocol, variant) + [""]
    return lines + _stage_table(result)


def _stage_table(result: Dict) -> List[str]:
    """AP50 by stage of the memory's life, for the walks with more than one stage: median [range] per stage, and the
    gain of the median over its control's at that stage (the same split, protocol and evaluation)."""
    rows = [r for r in result["rows"] if len([s for s, v in r.get("per_stage", {}).items() if _finite(v)]) > 1]
    if not rows:
        return []
    stages = []
    for r in rows:
        stages += [s for s, v in r["per_stage"].items() if _finite(v) and s not in stages]
    control_of = controls_of(result, rows)
    by_key = {(r["model"], r["split"], r["protocol"], r.get("variant", "")): r for r in rows}
    head = ["model", "split (protocol)"] + [f"episodes {s}" for s in stages] + [f"{s}: gain" for s in stages]
    lines = ["AP50 by stage of the memory's life (the episodes of each scene's walk, in order):", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        control = by_key.get((control_of.get(r["model"]), r["split"], r["protocol"], r.get("variant", "")))
        cells = [r["model"], f"{r['split']} ({r['protocol']})"]
        mine = {s: summarize(r["per_stage"].get(s) or []) for s in stages}
        other = {s: summarize(control["per_stage"].get(s) or []) if control else None for s in stages}
        cells += [_cell(mine[s]) for s in stages]
        for s in stages:
            cells.append(f"{mine[s]['median'] - other[s]['median']:+.2f}" if mine[s] and other[s] else "")
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _is_control(model: str) -> bool:
    return model == CONTROL or model.startswith(CONTROL + "_")


def controls_of(result: Dict, rows: List[Dict]) -> Dict[str, Optional[str]]:
    """Model -> its control: a control model (``control``, ``control_<...>``) fine-tuned as many iterations from
    the same base."""
    default = result.get("finetune_iterations")
    setting = {r["model"]: (r.get("finetune_iterations", default), r.get("base", "")) for r in rows}
    controls = [m for m in setting if _is_control(m)]
    return {m: (None if _is_control(m) else next((c for c in controls if setting[c] == it), None))
            for m, it in setting.items()}


def ranges_apart(mine: Dict, control: Dict) -> bool:
    """Whether two summaries' seed ranges do not overlap."""
    return mine["min"] > control["max"] or mine["max"] < control["min"]


def _paired_gains(mine: Dict, control: Dict) -> str:
    """The gain at each seed both arms share (a fine-tuning seed fixes the data order and W_m's start for both),
    e.g. ``+0.89 +1.62 +2.80``; empty unless every seed of ``mine`` has a finite value in both."""
    values = []
    for seed, value in mine.items():
        other = control.get(seed)
        if not _finite([value]) or not _finite([other]):
            return ""
        values.append(f"{float(value) - float(other):+.2f}")
    return " ".join(values) if len(values) > 1 else ""


def _table(result: Dict, protocol: str, variant: str = "") -> List[str]:
    rows = _rows(result, protocol, variant)
    splits = list(dict.fromkeys(r["split"] for r in rows))
    models = list(dict.fromkeys(r["model"] for r in rows))
    by_key = {(r["model"], r["split"]): summarize(r["ap50"]) for r in rows}
    per_seed = {(r["model"], r["split"]): dict(zip(r.get("seeds") or result.get("seeds") or [], r["ap50"]))
                for r in rows}
    control_of = controls_of(result, rows)
    has_control = any(c is not None for c in control_of.values())
    head = ["model"] + [f"{s}" for s in splits]
    if has_control:
        head += [f"{s}: gain over its control" for s in splits]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for model in models:
        cells = [model] + [_cell(by_key.get((model, s))) for s in splits]
        if has_control:
            for s in splits:
                mine, control = by_key.get((model, s)), by_key.get((control_of[model], s))
                if mine is None or control is None:
                    cells.append("")
                    continue
                separate = ranges_apart(mine, control)
                paired = _paired_gains(per_seed[model, s], per_seed.get((control_of[model], s), {}))
                cells.append(f"{mine['median'] - control['median']:+.2f} "
                             f"({'ranges apart' if separate else 'ranges overlap'}"
                             + (f"; per seed {paired}" if paired else "") + ")"
                             + ("" if control_of[model] == CONTROL else f" vs {control_of[model]}"))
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
    rows = _rows(result, "scene") or [r for r in result["rows"] if not r.get("variant")] or result["rows"]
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
    # one x position per stage any row has (walks of different lengths share the axis), in the walks' order
    every = []
    for r in rows:
        every += [s for s, v in r["per_stage"].items() if _finite(v) and s not in every]
    for r in rows:
        stages = [s for s, v in r["per_stage"].items() if _finite(v)]
        medians = [summarize(r["per_stage"][s])["median"] for s in stages]
        ax.plot([every.index(s) for s in stages], medians, marker="o",
                label=f"{r['model']} {r['split']} ({r['protocol']})")
    ax.set_xticks(range(len(every)))
    ax.set_xticklabels([f"episodes {s}" for s in every], fontsize=8)
    ax.set_ylabel("AP50 (%), median over seeds")
    ax.set_title(f"{result['experiment']}: AP50 by stage of the memory's life", fontsize=9)
    ax.legend(fontsize=7)
    _save(plt, fig, path)
    return True


# the paper's sigma of the robustness study (Section V): depth (m), ground-plane position (m), heading (rad)
PAPER_NOISE = {"depth": 0.1, "position": 0.1, "heading": 0.01}
NOISE_OPTS = {"MODEL.MEMORY.NOISE.DEPTH_STD": "depth", "MODEL.MEMORY.NOISE.POSITION_STD": "position",
              "MODEL.MEMORY.NOISE.HEADING_STD": "heading"}


def noise_factor(opts: Sequence[str]) -> Optional[float]:
    """The multiple of the paper's sigma (0.1 m, 0.1 m, 0.01 rad) an arm's ``MODEL.MEMORY.NOISE.*`` opts ask for:
    0 without any, None when the three are not one multiple of the paper's."""
    pairs = dict(zip(opts[0::2], opts[1::2]))
    factors = [float(pairs.get(key, 0.0)) / PAPER_NOISE[kind] for key, kind in NOISE_OPTS.items()]
    return factors[0] if max(factors) - min(factors) <= 1e-6 * max(1.0, max(factors)) else None


def _figure_noise(result: Dict, path: str) -> bool:
    """AP50 against the noise factor (the paper's robustness figure), for results whose arms record noise opts:
    per split, the memory arms' medians (range as error bars) by factor, the control as a dashed line."""
    rows = [r for r in _rows(result, "scene") if "opts" in r]
    factors = {id(r): noise_factor(r["opts"]) for r in rows}
    if not any(f for f in factors.values()):
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    xs_all = sorted({factors[id(r)] for r in rows if not _is_control(r["model"]) and factors[id(r)] is not None})
    for i, split in enumerate(dict.fromkeys(r["split"] for r in rows)):
        colour = f"C{i}"
        memory = sorted(((factors[id(r)], summarize(r["ap50"])) for r in rows
                         if r["split"] == split and not _is_control(r["model"]) and factors[id(r)] is not None
                         and summarize(r["ap50"])), key=lambda p: p[0])
        if memory:
            pos = [xs_all.index(f) for f, _ in memory]
            med = [s["median"] for _, s in memory]
            err = [[s["median"] - s["min"] for _, s in memory], [s["max"] - s["median"] for _, s in memory]]
            ax.errorbar(pos, med, yerr=err, marker="o", capsize=3, color=colour, label=f"memory, {split}")
        for r in rows:
            if r["split"] == split and _is_control(r["model"]) and summarize(r["ap50"]):
                ax.axhline(summarize(r["ap50"])["median"], linestyle="--", color=colour, label=f"control, {split}")
    ax.set_xticks(range(len(xs_all)))
    ax.set_xticklabels([f"{f:g}x" for f in xs_all])
    ax.set_xlabel("noise, times the paper's sigma (0.1 m depth, 0.1 m position, 0.01 rad heading)", fontsize=7)
    ax.set_ylabel("AP50 (%), median [range] over seeds")
    ax.set_title(f"{result['experiment']}: AP50 against geometric noise", fontsize=9)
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


HEADROOM_COLUMNS = (("found_seen_before", "found, seen before"), ("found_first_time", "found, first time"),
                    ("recoverable", "recoverable: missed, seen before"), ("never_seen", "missed, never seen"))


def _side_result(path: str, kind: str) -> Optional[Dict]:
    """The JSON of a tool's result beside an experiment's (``docs/results/<kind>/<name>.json``), or None when there
    is none; a file that is not such a result raises, naming it."""
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
        raise ValueError(f"{path}: not a {kind} result (needs 'rows')")
    return data


def _headroom_section(path: str) -> List[str]:
    """The table of ``tools/memory_headroom.py``'s file for this experiment, if there is one."""
    data = _side_result(path, "headroom")
    if data is None:
        return []
    lines = [f"What a memory of detections can recover (`python {data.get('command', 'tools/memory_headroom.py')}`, "
             f"commit `{data.get('commit', 'unknown')}`): each ground-truth object of each frame of the walk, found "
             "(a detection of its class above tau_s at IoU >= 0.5) or missed, and whether it was found earlier in the "
             "walk; percent of all (frame, object) pairs, median [min–max] over the seeds.", "",
             "| model | split | protocol | " + " | ".join(label for _, label in HEADROOM_COLUMNS) + " |",
             "|" + " --- |" * (3 + len(HEADROOM_COLUMNS))]
    for row in data["rows"]:
        cells = [row["model"], row["split"], row.get("protocol", "scene")]
        for key, _ in HEADROOM_COLUMNS:
            cells.append(_cell(summarize([100.0 * h["fractions"][key] if h["fractions"][key] is not None else None
                                          for h in row["headroom"]])))
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


VISIT_ARMS = {
    "base": "base (control detector, no memory)",
    "reset": "memory reset before each visit",
    "kept": "memory kept across visits",
    "kept_decay": "memory kept, decayed between visits",
}


def _visits_section(path: str) -> List[str]:
    """The table of ``tools/visits_experiment.py``'s file for this experiment, if there is one."""
    data = _side_result(path, "visits")
    if data is None:
        return []
    places = data.get("places", [])
    moved = "; ".join(
        f"{p['place']}: " + ", ".join(
            f"visit {v + 1} swaps " + " and ".join(f"{a}/{b}" for _, _, a, b in pairs)
            for v, pairs in enumerate(p["moved"]) if pairs)
        for p in places)
    lines = [f"Memory across visits (`python {data.get('command', 'tools/visits_experiment.py')}`, commit "
             f"`{data.get('commit', 'unknown')}`, {data.get('wall_time_s', 0):.0f} s): {data.get('visits')} visits "
             f"of each of {len(places)} synthetic places of the test style ({data.get('frames_per_visit')} frames a "
             f"visit, {data.get('substeps')} frames per step of the path, so that consecutive frames overlap as a "
             "robot's recording does), some objects swapped between visits, visit 3 walking the path backwards, "
             "memory persisting through each visit. The detectors: "
             f"`{data.get('control')}` (base) and `{data.get('memory')}` (memory), one per seed; decay "
             f"{data.get('decay')} (chosen beforehand, not tuned). The object-recall task (the paper's Table 4 "
             f"rules, episodes of {data.get('recall_episode_length')} frames) counted over the places, and AP50 "
             "(mean over the places); median [min–max] over the seeds.", "", f"Moved: {moved}.", "",
             "| arm | visit | recall | precision | accuracy | AP50 |", "| --- | --- | --- | --- | --- | --- |"]
    for row in data["rows"]:
        cells = [VISIT_ARMS.get(row["arm"], row["arm"]), str(row["visit"])]
        for key, scale in (("recall", 100.0), ("precision", 100.0), ("accuracy", 100.0), ("ap50", 1.0)):
            cells.append(_cell(summarize([None if v is None else scale * v for v in row[key]])))
        lines.append("| " + " | ".join(cells) + " |")
    return lines + ["", "Recall, precision and accuracy in percent.", ""]


BENCHMARK_FIGURES = (
    ("memory_overhead_ratio", "end-to-end time with implicit object memory over without (box path, the headline; "
                              "the median of the per-frame ratios)"),
    ("growth_200m_over_10m", "per-frame time with a 200 m map over a 10 m one (the median of the per-frame ratios)"),
    ("training_step_ratio", "a training step with memory (precomputed, W_m trained) over one without"),
    ("precompute_frames_per_s", "precomputation throughput, frames/s (detect + write)"),
    ("mamba_banks_mb", "MAMBA's banks at capacity, MB (fixed, whatever the area)"),
    ("mamba_pixel_banks_mb", "MAMBA pixel-only's banks at capacity, MB"),
)


def _benchmark_section(result: Dict) -> List[str]:
    """The ``kind: benchmark`` result of tools/benchmark_memory.py: a row per timed arm, then its other figures."""
    command = result.get("command", "tools/benchmark_memory.py")
    lines = [f"- command: `python {command}` (`{result.get('config', '')}`), "
             f"commit `{result.get('commit', 'unknown')}`, wall time {result.get('wall_time_s', 0):.0f} s; device "
             f"{result.get('device')}, {result.get('threads')} threads, {result['image'][0]}x{result['image'][1]} "
             f"frames, {result.get('detections')} detections a frame, medians of {result.get('frames')} frames "
             "(base and memory frames interleaved)", "",
             "| arm | without memory (ms) | with memory (ms) | ratio: per-frame median [min–max] | ratio of the medians "
             "| read (ms) | z_o (ms) | write (ms) | 1 + stages / base | storage (MB per 100 m²) |",
             "|" + " --- |" * 10]
    for row in result["rows"]:
        stage = row.get("stages_ms", {})
        storage = row.get("storage_mb_per_100m2")
        of_medians = row.get("ratio_of_medians")  # results before the paired ratio recorded only this, as "ratio"
        lines.append(f"| {row['model']} | {row['base_ms']:.1f} | {row['memory_ms']:.1f} | "
                     + ("– " if of_medians is None else f"{row['ratio']:.3f} ")
                     + f"[{row['ratio_min']:.3f}–{row['ratio_max']:.3f}] | "
                     + f"{row['ratio'] if of_medians is None else of_medians:.3f} | {stage.get('read', 0):.1f} | "
                     f"{stage.get('embeddings', 0):.1f} | {stage.get('write', 0):.1f} | {row['stages_ratio']:.3f} | "
                     + ("–" if storage is None else f"{storage:.2f}") + " |")
    figures = result.get("figures", {})
    lines.append("")
    for key, label in BENCHMARK_FIGURES:
        if key in figures:
            lines.append(f"- {label}: {figures[key]:.3f}")
    for key, value in figures.items():
        if key.startswith("implicit_object_mb_per_100m2_"):
            lines.append(f"- implicit object memory after {key.rsplit('_', 1)[-1]} of path: float32 "
                         f"{value['float32']:.2f} MB per 100 m², float16 {value['float16']:.2f} (|M| relative error "
                         f"{100 * value['float16_relative_error']:.3f} %)")
    return lines + [""]


def _soak_memory_lines(result: Dict, last_column: str, last_key: str) -> List[str]:
    """A soak's table of the resident memory, the memory state's bytes, its cells and ``last_key`` (headed
    ``last_column``) after the warm-up and at the end, then the resident growth beyond the memory state's."""

    def mib(value):
        return "–" if value is None else f"{value / 2 ** 20:.1f}"

    frames = result["frames"]
    lines = [f"| after frame | resident (MiB) | memory state (MiB) | cells | {last_column} |",
             "| --- | --- | --- | --- | --- |"]
    for label, mark in ((f"{frames // 10} (warm-up)", result["after_warmup"]), (f"{frames} (end)", result["end"])):
        lines.append(f"| {label} | {mib(mark['resident_bytes'])} | {mib(mark['memory_bytes'])} | {mark['cells']} | "
                     f"{mark[last_key]} |")
    lines.append("")
    if "growth_beyond_memory_mb" in result:
        lines.append(f"- resident growth after the warm-up: {result['resident_growth_mb']:.1f} MB, of which the memory "
                     f"state's {result['memory_growth_mb']:.1f} MB; beyond it: {result['growth_beyond_memory_mb']:.1f} MB")
    return lines


def _soak_section(result: Dict) -> List[str]:
    """The ``kind: soak`` result of ``tools/benchmark_memory.py --soak N``: memory and time at the warm-up's end and at
    the end of a long run."""
    lines = [f"- command: `python {result.get('command', 'tools/benchmark_memory.py --soak N')}`, commit "
             f"`{result.get('commit', 'unknown')}`, wall time {result.get('seconds', 0):.0f} s; device "
             f"{result.get('device')}, {result.get('threads')} threads, {result.get('image')} frames, "
             f"{result['frames']} frames, a lap of {result.get('period')}", ""]
    lines += _soak_memory_lines(result, "feature rows", "feature_rows")
    lines.append(f"- per-frame time, median of the first tenth {result['first_tenth_ms']:.1f} ms, of the last tenth "
                 f"{result['last_tenth_ms']:.1f} ms: drift {result['time_drift_percent']:+.1f} %")
    return lines + [""]


def _stream_soak_section(result: Dict) -> List[str]:
    """The result of ``tools/benchmark_memory.py --soak-stream N``: a whole run_stream run of N frames, autosaving
    and evicting, its memory, time and autosaves at the warm-up's end and at the end."""
    lines = [f"- command: `python {result['command']}`, commit `{result.get('commit', 'unknown')}`, wall time "
             f"{result.get('seconds', 0):.0f} s; device {result.get('device')}, {result.get('threads')} threads, "
             f"{result.get('image')} frames, {result['frames']} frames (a lap of {result.get('period')}), "
             f"MODEL.MEMORY.MAX_CELLS {result['max_cells']}, an autosave every {result['autosave_every']} frames", ""]
    lines += _soak_memory_lines(result, "cells evicted so far", "cells_evicted")
    lines.append(f"- the map's largest size: {result['most_cells']} cells (the cap {result['max_cells']})")
    lines.append(f"- per-frame time (a step of the run: detection, memory, journal), median of the first tenth "
                 f"{result['first_tenth_ms']:.1f} ms, of the last tenth {result['last_tenth_ms']:.1f} ms: drift "
                 f"{result['time_drift_percent']:+.1f} %")
    first, last = result.get("autosave_first"), result.get("autosave_last")
    if first and last:
        lines.append(f"- {result['autosaves']} autosaves: median {result['autosave_seconds_median_first_tenth']:.3f} s "
                     f"over the first tenth of them, {result['autosave_seconds_median_last_tenth']:.3f} s over the "
                     f"last; the checkpoint {first['checkpoint_bytes'] / 1e6:.1f} MB at frame {first['position']}, "
                     f"{last['checkpoint_bytes'] / 1e6:.1f} MB at frame {last['position']} (largest "
                     f"{result['checkpoint_bytes_largest'] / 1e6:.1f} MB); the journal {last['journal_bytes'] / 1e6:.0f} "
                     "MB at the end, appended, never rewritten")
    lines.append(f"- outputs assembled from the journal at the end in {result['assemble_seconds']:.0f} s: "
                 + ", ".join(f"{name} {size / 1e6:.0f} MB" for name, size in result["outputs_bytes"].items())
                 + f" ({result['detections']} detections)")
    return lines + [""]


def _live_soak_section(result: Dict) -> List[str]:
    """The result of ``tools/benchmark_live.py --soak N``: the live node in its own process fed N frames at a fixed
    rate, its resident memory and the lag of its detections after the warm-up and at the end."""

    def mib(value):
        return "–" if value is None else f"{value / 2 ** 20:.1f}"

    frames = result["frames"]
    lines = [f"- command: `python {result['command']}`, commit `{result.get('commit', 'unknown')}`, wall time "
             f"{result.get('seconds', 0):.0f} s; the node on {result.get('device')}, {result.get('threads')} torch "
             f"thread(s), {result.get('image')} frames at {result['rate']:g} a second, {frames} frames (a lap of "
             f"{result.get('period')}), MODEL.MEMORY.MAX_CELLS {result['max_cells']}, an autosave every "
             f"{result['autosave_every']} frames", "",
             "| after frame | the node's resident memory (MiB) | memory file (MiB) | frames' detections received |",
             "| --- | --- | --- | --- |"]
    for mark in result.get("marks", []):
        label = f"{mark['frame']}" + (" (warm-up)" if mark["frame"] == result["after_warmup"]["frame"] else "") \
            + (" (end)" if mark["frame"] == frames else "")
        lines.append(f"| {label} | {mib(mark['resident_bytes'])} | {mib(mark['memory_file_bytes'])} | "
                     f"{mark['detections_received']} |")
    lines.append("")
    if "resident_growth_mb" in result:
        lines.append(f"- the node's resident growth after the warm-up: {result['resident_growth_mb']:+.1f} MB")
    lines.append(f"- lag (a frame's stamp to its detections at the player): median {result['lag_first_tenth_ms']:.1f} "
                 f"ms over the first tenth, {result['lag_last_tenth_ms']:.1f} ms over the last (drift "
                 f"{result.get('lag_drift_percent', 0):+.1f} %); 95th percentile {result['lag_p95_first_tenth_ms']:.1f} "
                 f"and {result['lag_p95_last_tenth_ms']:.1f} ms; the node's model call {result['model_ms_after_warmup']} "
                 f"ms after the warm-up and {result['model_ms_end']} ms at the end (its median over its last 1000)")
    dropped = ", ".join(f"{reason} {n}" for reason, n in result["dropped"].items() if n) or "none"
    lines.append(f"- {result['processed']} of {frames} frames processed; dropped: {dropped}; the map's largest size "
                 f"seen on /diagnostics: {result['most_cells']} cells (the cap {result['max_cells']}); the node's exit "
                 f"status {result['node_exit_status']}")
    return lines + [""]


_OPS_STAGES = (("read", "read (z_m, W_m z_m)"), ("embeddings", "z_o"), ("write", "write"),
               ("memory", "the memory's stages"), ("rest", "the rest of the memory model's call"),
               ("base", "the base detector's call"))


def _ops_section(result: Dict) -> List[str]:
    """The ``kind: ops`` result of ``tools/benchmark_memory.py --ops``: per frame, the ATen ops of the memory's stages
    and of the base detector, kernel-launching and sync-forcing on CUDA (embodied_bench/op_counts.py)."""
    image = result.get("image", ["?", "?"])
    lines = [f"- command: `python {result.get('command', 'tools/benchmark_memory.py --ops')}` "
             f"(`{result.get('config', '')}`), commit `{result.get('commit', 'unknown')}`; counted on "
             f"{result.get('device', 'cpu')}, {image[0]}x{image[1]} frames", ""]
    if result.get("whole"):
        lines += ["What the memory adds to a frame, whole: an EmbodiedPredictor call less a BasePredictor call with "
                  "the same weights, per frame (goal on the CUDA path: at most 250 kernel-launching ops and 8 "
                  "sync-forcing ops at both sizes):", "",
                  "| frame | config | detections (distinct boxes) | path | kernel-launching ops | sync-forcing ops | "
                  "which | with memory (kernels) | without (kernels) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for row in result["whole"]:
            w = row["whole"]
            on = AUTO_CHOICE_ON.get(row["box_write"], "")
            which = ", ".join(f"`{name}` {n:g}" for name, n in w["syncs_by_name"].items()) or "–"
            lines.append(f"| {row['image'][0]}x{row['image'][1]} | `{os.path.basename(row['config'])}` | "
                         f"{row['detections']:g}"
                         + (f" ({row['distinct_boxes']:g})" if "distinct_boxes" in row else "")
                         + f" | {on} (box write `{row['box_write']}`) | {w['kernels']:g} | "
                         f"{w['syncs']:g} | {which} | {row['embodied']['kernels']:g} | {row['base']['kernels']:g} |")
        lines.append("")
    peaks = result.get("dense_box_write_peaks") or []
    if peaks:
        lines += ["The dense box write's working memory (CUDA's box write; goal: at most 64 MB at 640x480 with 100 "
                  "boxes), alone on a frame of distinct boxes of 20-320 x 20-270 pixels, its boxes in chunks within "
                  f"`MODEL.MEMORY.BOX_WRITE_MAX_MIB` {peaks[0]['max_mib']:g}:", "",
                  "| frame | boxes | chunks sized as on | chunks x boxes | kernel-launching ops | sync-forcing ops | "
                  "peak | peak less kthvalue's CPU copies | measured on, by |", "| --- | --- | --- | --- | --- | --- | "
                  "--- | --- | --- |"]
        for peak in peaks:
            less = peak.get("peak_bytes_without_selection_copies")
            lines.append(f"| {peak['image'][0]}x{peak['image'][1]} | {peak['boxes']} | {peak['chunks_as_on']} | "
                         f"{peak['chunks']} x {peak['boxes_per_chunk']} | {peak['kernels']:g} | {peak['syncs']:g} | "
                         f"{peak['peak_bytes'] / 2 ** 20:.1f} MiB | "
                         + (f"{less / 2 ** 20:.1f} MiB" if less is not None else "–")
                         + f" | {peak['device']}, {peak['measured_by']} |")
        lines.append("")
    lines += ["By stage, the synthetic detector at 160x120:", ""]
    for row in result["rows"]:
        path = f"{row['path']} path"
        if row["path"] == "box" and row.get("box_write"):
            on = AUTO_CHOICE_ON.get(row["box_write"])
            path += f" (box write `{row['box_write']}`" + (f", what {on} runs)" if on else ")")
        lines += [f"{path}, {row.get('detections')} detections a frame, per frame (mean of "
                  f"{row['frames']} frames after {row.get('warmup_frames')} written):", "",
                  "| stage | kernel-launching ops | views | allocations | sync-forcing ops | which |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for key, label in _OPS_STAGES:
            r = row[key]
            which = ", ".join(f"`{name}` {n:g}" for name, n in r["syncs_by_name"].items()) or "–"
            lines.append(f"| {label} | {r['kernels']:g} | {r['views']:g} | {r['allocations']:g} | {r['syncs']:g} | "
                         f"{which} |")
        lines.append("")
    return lines


def _machine_text(info: Dict) -> str:
    return ", ".join(f"{key} {info[key]}" for key in ("cpu", "cpu_capability", "threads", "torch", "cuda_device")
                     if key in info)


def _row_commits(row: Dict) -> List[str]:
    """Every commit of the stages ``row`` used (``unknown`` where a stage did not record it, or the row predates
    stage commits)."""
    stages = row.get("stage_commits")
    if not stages:
        return ["unknown"]
    found = []
    for value in stages.values():
        found += value if isinstance(value, list) else ([] if value is None else [value])
    return sorted(set(found))


def _provenance_lines(result: Dict) -> List[str]:
    """Lines naming the rows whose stages were made at another commit than the result's (cached stages reused from
    older code) and the rows whose stages did not record their commit, or saying that every stage was made at the
    result's commit."""
    commit = result.get("commit", "unknown")
    older, unrecorded = {}, []
    for row in result.get("rows", []):
        label = row["model"] + (f" ({row['variant']})" if row.get("variant") else "")
        commits = _row_commits(row)
        if "unknown" in commits and label not in unrecorded:
            unrecorded.append(label)
        others = [c for c in commits if c not in (commit, "unknown")]
        if others:
            older.setdefault(label, set()).update(others)
    if not older and not unrecorded:
        return [f"Every row's stages (base, memory, fine-tunings, evaluations) were made at commit `{commit}`.", ""]
    lines = []
    if older:
        listed = "; ".join(f"{label}: {', '.join(f'`{c}`' for c in sorted(commits))}"
                           for label, commits in older.items())
        lines += [f"**Stages made at another commit than `{commit}`** (cached stages reused; their numbers are what "
                  f"that code gave): {listed}.", ""]
    if unrecorded:
        rows = result.get("rows", [])
        which = "every row" if len(unrecorded) == len({r["model"] + (f" ({r['variant']})" if r.get("variant")
                                                                      else "") for r in rows}) \
            else ", ".join(unrecorded)
        lines += [f"**Stage commits not recorded** ({which}): these stages were cached before stages recorded the "
                  f"commit that made them; each may come from an earlier commit than `{commit}`.", ""]
    return lines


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
        if result.get("kind") == "benchmark":
            lines += _benchmark_section(result)
            continue
        if result.get("kind") == "soak":
            if "lag_first_tenth_ms" in result:
                lines += _live_soak_section(result)
            elif "autosaves" in result:
                lines += _stream_soak_section(result)
            else:
                lines += _soak_section(result)
            continue
        if result.get("kind") == "ops":
            lines += _ops_section(result)
            continue
        if result.get("cache", name) != name:
            lines += [f"Its arms are the trainings of `{result['cache']}` (the same splits, base and fine-tunings, "
                      "reused), evaluated here.", ""]
        lines += [f"- command: `python tools/run_experiments.py {name}` (`{result.get('config', '')}`), "
                  f"commit `{result.get('commit', 'unknown')}`, wall time {result.get('wall_time_s', 0):.0f} s "
                  "for the stages that were not reused"
                  + (f"; machine: {_machine_text(result['machine'])}" if result.get("machine") else ""),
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
        lines += _tables(result)
        lines += _provenance_lines(result)
        lines += _headroom_section(os.path.join(results_dir, "headroom", f"{name}.json"))
        lines += _visits_section(os.path.join(results_dir, "visits", f"{name}.json"))
        if figures:
            folder = os.path.dirname(output)
            for kind, draw in (("ap50", _figure_ap50), ("stages", _figure_stages), ("noise", _figure_noise),
                               ("base_curve", _figure_curve)):
                path = os.path.join(results_dir, f"{name}_{kind}.png")
                if draw(result, path):
                    lines += [f"![{name} {kind}]({os.path.relpath(path, folder)})", ""]
    text = "\n".join(lines)
    atomic_write(output, lambda f: f.write(text.encode()))
    return text
