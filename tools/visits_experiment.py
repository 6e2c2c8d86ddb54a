#!/usr/bin/env python
"""Memory across visits: three visits of synthetic places with objects moved between them; the object-recall task
and AP50 per visit for the base, memory reset per visit, memory kept, and memory kept with forgetting.

    python tools/visits_experiment.py main      # the fine-tuned arms of configs/experiments/main.yaml

Writes docs/results/visits/<experiment>.json and regenerates docs/results.md. Renders and runs are kept under
output/experiments/<experiment>/visits/ (see embodied_bench/experiments/visits.py).
"""
import argparse
import os
import sys
import time
import warnings

warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.* is deprecated")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import detic_memory  # noqa: E402,F401  (registers the plugin)
from detic_memory.io import atomic_write_json  # noqa: E402
from embodied_bench.experiments import load_experiment, write_report  # noqa: E402
from embodied_bench.experiments.visits import run_visits  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", help="configs/experiments/<name>.yaml: its fine-tuned arms are the detectors")
    p.add_argument("--control", default="control_1000", help="the arm without memory (the base)")
    p.add_argument("--memory", default="implicit_object_normalized_1000", help="the memory arm")
    p.add_argument("--decay", type=float, default=0.25, help="MODEL.MEMORY.DECAY of the kept_decay arm (not tuned)")
    p.add_argument("--places", type=int, default=3)
    p.add_argument("--swaps", type=int, default=2, help="pairs of objects swapped before each visit after the first")
    p.add_argument("--frames", type=int, default=200, help="frames per visit (the object-recall task: 100 an episode)")
    p.add_argument("--substeps", type=int, default=4, help="frames per step of the path (a smooth, overlapping stream)")
    p.add_argument("--output", default=None, help="default: docs/results/visits/<experiment>.json")
    p.add_argument("--output-root", default=os.path.join(REPO, "output", "experiments"))
    args = p.parse_args(argv)
    spec = load_experiment(args.experiment)
    start = time.time()
    result = run_visits(spec, args.control, args.memory, decay=args.decay, places=args.places, swaps=args.swaps,
                        frames=args.frames, substeps=args.substeps, output_root=args.output_root)
    result["command"] = " ".join(["tools/visits_experiment.py"] + (argv if argv is not None else sys.argv[1:]))
    path = args.output or os.path.join(REPO, "docs", "results", "visits", f"{spec.name}.json")
    atomic_write_json(path, result)
    print(f"[visits] wrote {os.path.relpath(path, REPO)} in {time.time() - start:.0f} s")
    text = write_report(os.path.join(REPO, "docs", "results"), os.path.join(REPO, "docs", "results.md"))
    section = text.split("Memory across visits", 1)
    print("Memory across visits" + section[1].split("\n## ", 1)[0] if len(section) > 1 else "")
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
