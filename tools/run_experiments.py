#!/usr/bin/env python
"""Run an experiment of ``configs/experiments/`` and regenerate ``docs/results.md`` and the README's tables.

    python tools/run_experiments.py main            # configs/experiments/main.yaml -> docs/results/main.json
    python tools/run_experiments.py --report-only   # docs/results.md and README.md from the JSON files as they are

Every stage (splits, the base detector, precomputed memories, each arm's fine-tuning per seed, each evaluation) is
cached under ``output/experiments/<name>/`` and reused while its config is the same, so an interrupted run goes on
where it stopped; a training interrupted mid-way goes on from its last saved state (every ``--resume-every``
iterations) and ends with the weights an uninterrupted one ends with. Logs: ``output/experiments/<name>/log.txt``.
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
from detic_memory.engine.logs import log_to_file  # noqa: E402
from embodied_bench.experiments import load_experiment, run_experiment, update_readme_tables, write_report  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help="experiments (configs/experiments/<name>.yaml, or YAML paths)")
    parser.add_argument("--report-only", action="store_true",
                        help="only regenerate docs/results.md and the README's results tables")
    parser.add_argument("--results-dir", default=os.path.join(REPO, "docs", "results"))
    parser.add_argument("--report", default=os.path.join(REPO, "docs", "results.md"))
    parser.add_argument("--readme", default=os.path.join(REPO, "README.md"),
                        help="the file whose marked results tables are regenerated ('' for none)")
    parser.add_argument("--output-root", default=os.path.join(REPO, "output", "experiments"))
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--resume-every", type=int, default=250, metavar="N",
                        help="save each training's whole state every N iterations, to go on from it exactly when "
                             "interrupted (0: off)")
    args = parser.parse_args(argv)
    if not args.names and not args.report_only:
        parser.error("name an experiment (e.g. main), or --report-only")
    for name in args.names:
        spec = load_experiment(name)
        log_to_file(os.path.join(args.output_root, spec.name, "log.txt"))
        start = time.time()
        run_experiment(spec, results_dir=args.results_dir, output_root=args.output_root,
                       progress=not args.no_progress, resume_every=args.resume_every)
        print(f"[{spec.name}] wrote {os.path.relpath(os.path.join(args.results_dir, spec.name + '.json'), REPO)} "
              f"in {time.time() - start:.0f} s")
    text = write_report(args.results_dir, args.report)
    print(f"wrote {os.path.relpath(args.report, REPO)}")
    if args.readme:
        count = update_readme_tables(args.readme, args.results_dir)
        print(f"regenerated {count} results table(s) of {os.path.relpath(args.readme, REPO)}")
    for name in args.names:
        section = text.split(f"## {load_experiment(name).name}\n", 1)[-1].split("\n## ", 1)[0]
        print(section)
    return 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
