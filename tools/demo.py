#!/usr/bin/env python
"""``make demo``: the base detector and the same detector with implicit object memory, side by side, on the
embedded synthetic benchmark (the pipeline is :mod:`embodied_bench.demo`; ``--help`` lists its options)."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from embodied_bench.demo import main  # noqa: E402

if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
