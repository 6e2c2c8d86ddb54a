#!/usr/bin/env python
"""How long a command of the project takes to start, and what it prints before its work: each command in a fresh
process, the commands taken in turn ``--repeats`` times (so the machine's noise falls on all alike), the median and
range of their wall-clock seconds and the warning lines on their stderr.

    python tools/benchmark_startup.py --repeats 5
    # this checkout against another (e.g. a worktree of an earlier commit), their commands taken in turn
    python tools/benchmark_startup.py --repo . --repo ../other_checkout --json startup.json

The commands: the interpreter alone, ``import torch``, ``import detectron2.modeling``, ``import detic_memory``,
``--help`` of run_stream, export_map and query_memory, and a run_stream whose ``--input`` does not exist (start-up
to its error line).
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join("configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")


def commands(repo: str, scratch: str) -> dict:
    py, tool = sys.executable, (lambda name: os.path.join(repo, "tools", f"{name}.py"))
    return {
        "python -c pass": [py, "-c", "pass"],
        "import torch": [py, "-c", "import torch"],
        "import detectron2.modeling": [py, "-c", "import detectron2.modeling"],
        "import detic_memory": [py, "-c", "import detic_memory"],
        "run_stream.py --help": [py, tool("run_stream"), "--help"],
        "export_map.py --help": [py, tool("export_map"), "--help"],
        "query_memory.py --help": [py, tool("query_memory"), "--help"],
        "run_stream.py, a missing --input": [py, tool("run_stream"), "--config-file", os.path.join(repo, CONFIG),
                                             "--input", os.path.join(scratch, "nowhere"), "--output",
                                             os.path.join(scratch, "out"), "MODEL.WEIGHTS", ""],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--repo", action="append", default=None,
                    help="a checkout whose tools and package are started (again for several: their commands are "
                         "taken in turn; default: this one)")
    ap.add_argument("--json", default="", help="also write the figures here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    repos = [os.path.abspath(r) for r in (args.repo or [HERE])]
    result = {"repeats": args.repeats, "python": sys.version.split()[0], "repos": {}}
    with tempfile.TemporaryDirectory() as scratch:
        todo = {repo: commands(repo, scratch) for repo in repos}
        seconds = {repo: {name: [] for name in cmds} for repo, cmds in todo.items()}
        warnings, last_line = {repo: {} for repo in repos}, {repo: {} for repo in repos}
        for _ in range(args.repeats):
            for name in todo[repos[0]]:
                for repo in repos:
                    env = dict(os.environ, PYTHONPATH=repo)
                    env.pop("DETIC_MEMORY_DEBUG", None)
                    start = time.perf_counter()
                    done = subprocess.run(todo[repo][name], cwd=repo, env=env, capture_output=True, text=True)
                    seconds[repo][name].append(time.perf_counter() - start)
                    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
                    warnings[repo][name] = [ln for ln in lines if "Warning" in ln]
                    last_line[repo][name] = lines[-1] if lines else ""
    for repo in repos:
        print(f"\n{repo}\n{'command':36s} {'median s':>9s} {'range s':>13s}  warning lines")
        figures = result["repos"][repo] = {}
        for name, values in seconds[repo].items():
            figures[name] = {"median_s": round(statistics.median(values), 3), "min_s": round(min(values), 3),
                             "max_s": round(max(values), 3), "warning_lines": warnings[repo][name],
                             "last_stderr_line": last_line[repo][name]}
            print(f"{name:36s} {statistics.median(values):9.2f} {min(values):6.2f}-{max(values):5.2f}  "
                  f"{len(warnings[repo][name])}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
