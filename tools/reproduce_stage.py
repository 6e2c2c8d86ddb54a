#!/usr/bin/env python
"""Retrain a cached training stage of the experiment runner at the code checked out now and say whether its final
weights are the cached ones, bit for bit: the check that a stage made at another commit is what this commit's code
gives. Run it on the machine (and thread count) that made the stage: another CPU sums in another order and trains
to other weights.

    python tools/reproduce_stage.py output/experiments/main/control/seed0
    python tools/reproduce_stage.py output/experiments/main/implicit_object/seed0 --output /tmp/reproduced

The stage folder is read, never written; the retraining goes to --output (default: a new temporary folder, removed
afterwards unless --keep). Exit status 0 when every tensor of the model is identical, 1 when any differs, 2 when
the stage cannot be retrained as it was (a missing file, starting weights modified since, an unregistered dataset).
"""
import argparse
import os
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import detic_memory  # noqa: E402,F401  (registers the plugin)
from embodied_bench.experiments.reproduce import reproduce_stage  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stage", help="a finished stage folder: config.yaml, stamp.json, model_final.pth")
    ap.add_argument("--output", default="", help="where the retraining writes (default: a temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    ap.add_argument("--datasets", default=os.getenv("DETIC_MEMORY_DATASETS", "datasets"),
                    help="the datasets root the stage's splits are under")
    args = ap.parse_args(argv)
    output = args.output or tempfile.mkdtemp(prefix="reproduce_stage_")
    try:
        result = reproduce_stage(args.stage, output, args.datasets)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if not args.output and not args.keep:
            shutil.rmtree(output, ignore_errors=True)
    stage, now = result["stage"], result["retrained"]
    print(f"stage:     commit {stage['commit']}, {stage['machine']}, {stage['seconds']} s")
    print(f"retrained: commit {now['commit']}, {now['machine']}, {now['seconds']} s")
    for name in result["differing"][:20]:
        print("differs:", name)
    for name in result["only_cached"][:20]:
        print("only in the stage:", name)
    for name in result["only_retrained"][:20]:
        print("only in the retraining:", name)
    if result["identical"]:
        print(f"bit for bit: yes ({result['tensors']} tensors)")
        return 0
    print(f"bit for bit: NO ({len(result['differing'])} of {result['tensors']} tensors differ, largest difference "
          f"{result['max_abs_difference']:.3g}; {len(result['only_cached']) + len(result['only_retrained'])} "
          f"names on one side only)")
    return 1


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
