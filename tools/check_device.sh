#!/usr/bin/env bash
# The device check, on a machine with CUDA: the tests marked cuda (tests/bench/test_cuda.py: the memories, the geometry and
# an EmbodiedPredictor's frames on CUDA against CPU), the cost benchmark's headline comparison on CUDA, written to
# docs/results/cost_cuda.json, and the dense box write's peak memory on CUDA. Exits non-zero, saying why, where torch
# sees no CUDA device.
#   bash tools/check_device.sh [extra pytest arguments]
# PY: the Python to use (default $VENV/bin/python, VENV default .venv, as the Makefile).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-${VENV:-.venv}/bin/python}"
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "check_device.sh: no CUDA device: torch $("$PY" -c 'import torch; print(torch.__version__, "built for CUDA", torch.version.cuda)') sees none (CUDA_VISIBLE_DEVICES=${CUDA_VISIBLE_DEVICES-unset}); run it on a machine with a GPU" >&2
    exit 1
fi
"$PY" -c "import torch; print('device check on', torch.cuda.get_device_name(), '| torch', torch.__version__, '| CUDA', torch.version.cuda)"
echo "== tests marked cuda (CUDA against CPU)"
"$PY" -m pytest -q -m cuda tests "$@"
echo "== cost benchmark on CUDA (headline comparison) -> docs/results/cost_cuda.json"
"$PY" tools/benchmark_memory.py --device cuda --quick --json docs/results/cost_cuda.json
echo "== the dense box write's peak memory on CUDA (640x480, 100 boxes; torch.cuda.max_memory_allocated)"
"$PY" -c "import sys; sys.path.insert(0, '.'); import detic_memory; from embodied_bench.cost.ops import dense_box_write_peak, peak_text; p = dense_box_write_peak(device='cuda'); print(peak_text(p)); sys.exit(0 if p['peak_bytes'] <= p['max_mib'] * 2 ** 20 else 'the dense box write held more than MODEL.MEMORY.BOX_WRITE_MAX_MIB')"
