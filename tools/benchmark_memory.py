#!/usr/bin/env python
"""What spatial memory costs a user, end to end (:mod:`embodied_bench.cost`; ``--help`` lists the options).

    python tools/benchmark_memory.py [--frames 10] [--device cpu|cuda] [--quick]
    python tools/benchmark_memory.py --soak 10000 [--json docs/results/soak.json]   # a long run's memory and time
    python tools/benchmark_memory.py --batch 4 [--frames 10]   # a batch of 4 streams against 4 single calls
    python tools/benchmark_memory.py --ops [--json docs/results/ops.json]   # kernels and syncs a GPU would see
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from embodied_bench.cost import main  # noqa: E402

if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
