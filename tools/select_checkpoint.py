#!/usr/bin/env python
"""Pick the checkpoint of a training run by the paper's rule and record it in selected_checkpoint.json.

Among the checkpoints evaluated on the validation set, take the best AP50; if an earlier checkpoint is
within --tolerance (0.3) AP50 of the best, prefer the earliest such one. Reads OUTPUT_DIR/metrics.json
(evaluations logged by Detectron2's EvalHook) and needs the matching checkpoints: set
SOLVER.CHECKPOINT_PERIOD equal to TEST.EVAL_PERIOD when training.

Example:

    python tools/select_checkpoint.py --output-dir output/Detic-C2_R50_FPN_MP3D15

Exit status: 0 on success, 2 when the folder has no evaluation records, 1 on any other error.
"""
import argparse
import json
import os
import sys

import yaml

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.engine.checkpoint_selection import checkpoint_path, read_eval_records, select_checkpoint  # noqa: E402
from detic_memory.io import atomic_write  # noqa: E402

RESULT_FILE = "selected_checkpoint.json"


def max_iter_from_config(output_dir):
    """SOLVER.MAX_ITER from the config.yaml Detectron2 saves in the output folder, or None without one."""
    path = os.path.join(output_dir, "config.yaml")
    if not os.path.isfile(path):
        return None
    with open(path, encoding="utf-8") as f:
        cfg = yaml.safe_load(f) or {}
    max_iter = (cfg.get("SOLVER") or {}).get("MAX_ITER")
    if max_iter is None:
        return None
    if not isinstance(max_iter, int):
        raise ValueError(f"{path}: SOLVER.MAX_ITER is not an integer: {max_iter!r}")
    return max_iter


def format_table(records, metric, selection):
    """The evaluated iterations with their metric, marking the best and the selected one."""
    width = max(len(metric), 9)
    lines = [f"{'iteration':>10}  {metric:>{width}}"]
    for iteration, value in records:
        marks = []
        if iteration == selection.iteration:
            marks.append("selected")
        if iteration == selection.best_iteration:
            marks.append("best")
        lines.append(f"{iteration:>10}  {value:>{width}.3f}  {', '.join(marks)}".rstrip())
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output-dir", required=True, help="training output folder (metrics.json, model_*.pth)")
    p.add_argument("--metric", default="bbox/AP50",
                   help='metrics.json key to select on; "<dataset>/bbox/AP50" with several test datasets')
    p.add_argument("--tolerance", type=float, default=0.3,
                   help="prefer the earliest checkpoint at most this far below the best (inclusive)")
    p.add_argument("--max-iter", type=int, default=None,
                   help="SOLVER.MAX_ITER of the run (maps the final evaluation to model_final.pth); "
                        "default: from OUTPUT_DIR/config.yaml when present")
    args = p.parse_args(argv)
    if args.tolerance < 0:
        p.error("--tolerance must be >= 0")

    metrics_path = os.path.join(args.output_dir, "metrics.json")
    try:
        records = read_eval_records(metrics_path, args.metric) if os.path.isfile(metrics_path) else []
        if not records:
            print(f"error: no evaluation records in {metrics_path} (missing file, or no evaluation logged yet; "
                  "enable TEST.EVAL_PERIOD)", file=sys.stderr)
            return 2
        max_iter = args.max_iter if args.max_iter is not None else max_iter_from_config(args.output_dir)
        selection = select_checkpoint(records, args.tolerance)
        path = checkpoint_path(args.output_dir, selection.iteration, max_iter)
    except (OSError, ValueError, yaml.YAMLError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1

    print(format_table(records, args.metric, selection))
    result = {
        "iteration": selection.iteration,
        "value": selection.value,
        "best_iteration": selection.best_iteration,
        "best_value": selection.best_value,
        "metric": args.metric,
        "tolerance": args.tolerance,
        "path": os.path.abspath(path),
    }
    out = os.path.join(args.output_dir, RESULT_FILE)
    atomic_write(out, lambda f: f.write((json.dumps(result, indent=2) + "\n").encode("utf-8")))
    print(f"selected iteration {selection.iteration} ({args.metric} {selection.value:.3f}; best "
          f"{selection.best_value:.3f} at iteration {selection.best_iteration}, tolerance {args.tolerance})")
    print(f"checkpoint: {path}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
