#!/usr/bin/env python
r"""What the live ROS 2 node adds to EmbodiedPredictor, a frame (:mod:`embodied_bench.live_cost`), or a soak of the
node in its own process (:mod:`embodied_bench.live_soak`)::

    python tools/benchmark_live.py [--frames 30] [--repeats 5] [--sizes 160x120,640x480]
    python tools/benchmark_live.py --soak 10000 [--soak-rate 10] [--soak-max-cells 2000] \
        [--soak-autosave-every 1000]   # writes docs/results/soak_live.json
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from embodied_bench.live_cost import main  # noqa: E402

if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
