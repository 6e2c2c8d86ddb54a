#!/usr/bin/env python
"""How much a memory of the detector's own detections can at most recover, on an experiment's walks.

    python tools/memory_headroom.py main --models control implicit_object_normalized --splits val --seeds 0 1 2

For each model, seed and split: the fine-tuned model of ``tools/run_experiments.py`` (trained first if it is not
cached) walks the split under the protocol, and every ground-truth object of every frame is counted as found (seen
before, or first time), recoverable (missed now, found earlier in the walk) or never seen
(:mod:`embodied_bench.headroom`). Writes ``docs/results/headroom/<experiment>.json`` (docs/results.md shows it) and prints a table of
medians [min-max] over seeds.
"""
import argparse
import json
import os
import sys
import warnings

warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.* is deprecated")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import detic_memory  # noqa: E402,F401  (registers the plugin)
from detic_memory.io import atomic_write  # noqa: E402
from embodied_bench.diagnostics import BenchmarkTrainer  # noqa: E402
from embodied_bench.experiments import load_experiment  # noqa: E402
from embodied_bench.experiments.report import summarize  # noqa: E402
from embodied_bench.experiments.runner import ExperimentRunner  # noqa: E402
from embodied_bench.headroom import HEADROOM_KEYS, HeadroomEvaluator  # noqa: E402
from embodied_bench.provenance import git_commit  # noqa: E402


def _cell(values):
    s = summarize([100.0 * v if v is not None else None for v in values])
    return "-" if s is None else f"{s['median']:.1f} [{s['min']:.1f}-{s['max']:.1f}]"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("experiment", help="configs/experiments/<name>.yaml")
    parser.add_argument("--models", nargs="+", required=True)
    parser.add_argument("--splits", nargs="+", default=["val"])
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default: the experiment's seeds")
    parser.add_argument("--protocol", default="scene", choices=["scene", "episode"])
    parser.add_argument("--score-thresh", type=float, default=None,
                        help="default: each model's MODEL.MEMORY.SCORE_THRESH (0.3 without memory)")
    parser.add_argument("--output", default=None, help="default: docs/results/headroom/<experiment>.json")
    args = parser.parse_args(argv)

    spec = load_experiment(args.experiment)
    runner = ExperimentRunner(spec, progress=False)
    known = [a.model for a in spec.arms]
    unknown = [m for m in args.models if m not in known]
    if unknown:
        parser.error(f"models {unknown} are not arms of {spec.path} ({known})")
    unknown = [s for s in args.splits if s not in spec.splits]
    if unknown:
        parser.error(f"splits {unknown} are not splits of {spec.path} ({list(spec.splits)})")
    seeds = args.seeds if args.seeds is not None else spec.seeds
    output = args.output or os.path.join(REPO, "docs", "results", "headroom", f"{spec.name}.json")
    command = " ".join(["tools/memory_headroom.py"] + (argv if argv is not None else sys.argv[1:]))
    rows = []

    def save():  # after every row, atomically: a run that is stopped keeps the rows it finished
        data = {"experiment": spec.name, "commit": git_commit(), "command": command, "rows": rows}
        os.makedirs(os.path.dirname(output), exist_ok=True)
        atomic_write(output, lambda f: f.write(json.dumps(data, indent=1, sort_keys=True).encode()))

    for model_name in args.models:
        arm = spec.arm(model_name)
        for split in args.splits:
            per_seed = []
            for seed in seeds:
                cfg, model = runner.evaluation_model(arm, seed, split, args.protocol)
                thresh = args.score_thresh
                if thresh is None:
                    thresh = cfg.MODEL.MEMORY.SCORE_THRESH if "MEMORY" in cfg.MODEL else 0.3
                evaluator = HeadroomEvaluator(cfg.DATASETS.TEST[0], args.protocol, score_thresh=thresh)
                BenchmarkTrainer.test(cfg, model, evaluators=[evaluator])
                per_seed.append(evaluator.result)
                del model
            rows.append({"model": model_name, "split": split, "protocol": args.protocol, "seeds": seeds,
                         "headroom": per_seed})
            save()
            print(f"{model_name} {split}: " + ", ".join(
                f"{k} {_cell([h['fractions'][k] for h in per_seed])}" for k in HEADROOM_KEYS), flush=True)

    print("\n| model | split | " + " | ".join(HEADROOM_KEYS) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in HEADROOM_KEYS) + " |")
    for r in rows:
        print(f"| {r['model']} | {r['split']} | " + " | ".join(
            _cell([h["fractions"][k] for h in r["headroom"]]) for k in HEADROOM_KEYS) + " |")
    print(f"\n(percent of ground-truth objects over all frames, median [min-max] over seeds {seeds}); wrote {output}")


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
