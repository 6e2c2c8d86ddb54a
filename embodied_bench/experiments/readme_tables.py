"""The README's results tables, regenerated from ``docs/results/*.json`` as ``docs/results.md`` is.

A table is the text between a start marker, which names the result, the protocol and the splits::

    <!-- results table: table2, protocol scene, splits test ood -->
    <!-- end of results table -->

and the end marker. Everything between them is replaced: a row per model of that protocol (in the result's order),
its median AP50 per split and its gain over its control (the control fine-tuned as long from the same base), marked
*apart* where the two arms' seed ranges do not overlap. The prose around the markers is the README's own.
"""
import os
import re
from typing import Dict, List

from detic_memory.io import atomic_write

from .report import controls_of, load_result, ranges_apart, summarize

__all__ = ["update_readme_tables"]

START = re.compile(r"^<!-- results table: (?P<name>[\w.-]+), protocol (?P<protocol>\w+), "
                   r"splits (?P<splits>[\w ]+?) -->$")
END = "<!-- end of results table -->"


def _table(result: Dict, protocol: str, splits: List[str], where: str) -> List[str]:
    rows = [r for r in result["rows"] if r["protocol"] == protocol and not r.get("variant")]
    by_key = {(r["model"], r["split"]): summarize(r["ap50"]) for r in rows}
    models = list(dict.fromkeys(r["model"] for r in rows if r["split"] in splits))
    missing = [s for s in splits if not any(r["split"] == s for r in rows)]
    if missing:
        raise ValueError(f"{where}: {result['experiment']} has no rows of protocol {protocol!r} on {missing}")
    control_of = controls_of(result, rows)
    lines = ["| model | " + " | ".join(splits) + " | " + " | ".join(f"{s} gain" for s in splits) + " |",
             "|" + " --- |" * (1 + 2 * len(splits))]
    for model in models:
        cells = [model]
        for s in splits:
            mine = by_key.get((model, s))
            cells.append(f"{mine['median']:.2f}" if mine else "–")
        for s in splits:
            mine, control = by_key.get((model, s)), by_key.get((control_of[model], s))
            if mine is None or control is None:
                cells.append("")
                continue
            apart = " (apart)" if ranges_apart(mine, control) else ""
            cells.append(f"{mine['median'] - control['median']:+.2f}{apart}")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def update_readme_tables(readme: str, results_dir: str) -> int:
    """Regenerate every marked table of ``readme`` from ``results_dir``; returns how many. The file is rewritten
    atomically, and only when a table changed; a marker that names a missing result, protocol or split, or has no
    end marker, raises ValueError naming the file, its line and what is missing, and the file is left as it was."""
    with open(readme) as f:
        lines = f.read().split("\n")
    out, count, i, results = [], 0, 0, {}  # results: each JSON read once, however many tables name it
    while i < len(lines):
        line = lines[i]
        out.append(line)
        match = START.match(line.strip())
        i += 1
        if not match:
            continue
        where = f"{readme}:{i}"
        end = next((j for j in range(i, len(lines)) if lines[j].strip() == END), None)
        if end is None:
            raise ValueError(f"{where}: no {END!r} after the marker")
        path = os.path.join(results_dir, match["name"] + ".json")
        if not os.path.isfile(path):
            raise ValueError(f"{where}: the marker names {path}, which does not exist")
        if path not in results:
            results[path] = load_result(path)
        out += _table(results[path], match["protocol"], match["splits"].split(), where)
        out.append(lines[end])
        count += 1
        i = end + 1
    text = "\n".join(out)
    if text != "\n".join(lines):
        atomic_write(readme, lambda f: f.write(text.encode()))
    return count
