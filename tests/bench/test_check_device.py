"""Where CUDA is hidden: tools/check_device.sh refuses with a clear message, and the tests marked cuda are deselected
(not skipped). ``CUDA_VISIBLE_DEVICES=""`` hides every GPU, so these hold on any machine."""
import os
import subprocess
import sys

import pytest

from helpers import REPO

NO_CUDA = dict(os.environ, CUDA_VISIBLE_DEVICES="", OMP_NUM_THREADS="1")


@pytest.mark.slow
def test_check_device_without_cuda_exits_non_zero_and_says_why():
    proc = subprocess.run(["bash", os.path.join(REPO, "tools", "check_device.sh")], cwd=REPO,
                          env=dict(NO_CUDA, PY=sys.executable), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "check_device.sh: no CUDA device" in proc.stderr and "run it on a machine with a GPU" in proc.stderr
    assert "passed" not in proc.stdout  # no test ran


@pytest.mark.slow
def test_cuda_tests_are_deselected_without_cuda():
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/bench/test_cuda.py"],
                          cwd=REPO, env=NO_CUDA, capture_output=True, text=True, timeout=300)
    summary = proc.stdout.strip().splitlines()[-1]
    assert proc.returncode == 5, proc.stdout[-3000:] + proc.stderr[-3000:]  # 5: no test ran
    assert "deselected" in summary and "skipped" not in summary, summary
