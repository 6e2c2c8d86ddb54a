#!/usr/bin/env python
"""What the live ROS 2 node adds to EmbodiedPredictor, a frame (:mod:`embodied_bench.live_cost`)::

    python tools/benchmark_live.py [--frames 30] [--repeats 5] [--sizes 160x120,640x480]
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from embodied_bench.live_cost import main  # noqa: E402

if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
