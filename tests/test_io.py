"""detic_memory.io: atomic saves."""
import os
import stat

import pytest

from detic_memory.io import atomic_write


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_write_keeps_the_users_umask(tmp_path, umask, mode):
    previous = os.umask(umask)
    try:
        path = tmp_path / "summary.json"
        atomic_write(str(path), lambda f: f.write(b"{}"))
        # what open() would have made: 0666 less the umask (a bare mkstemp file is 0600 whatever the umask)
        assert stat.S_IMODE(os.stat(path).st_mode) == mode
        with open(tmp_path / "plain", "wb"):
            pass
        assert stat.S_IMODE(os.stat(tmp_path / "plain").st_mode) == mode
    finally:
        os.umask(previous)


def test_atomic_write_failure_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "results.json"
    path.write_bytes(b"old")

    def broken(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(str(path), broken)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["results.json"]


CRASH_WRITER = r"""
import os, signal, sys, time
sys.path.insert(0, {repo!r})
from detic_memory.io import atomic_write

def slow(f):
    f.write(b"half of the new content")
    f.flush()
    sys.stdout.write("writing\n"); sys.stdout.flush()
    time.sleep(60)  # killed here, mid-write

atomic_write({path!r}, slow)
"""


@pytest.mark.slow
def test_a_process_killed_mid_write_leaves_the_previous_file(tmp_path):
    import subprocess
    import sys

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = tmp_path / "results.json"
    path.write_bytes(b'{"old": 1}')
    proc = subprocess.Popen([sys.executable, "-c", CRASH_WRITER.format(repo=repo, path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"  # the temporary file is half written now
    proc.kill()
    proc.wait(timeout=30)
    assert path.read_bytes() == b'{"old": 1}'  # intact and loadable; the orphaned temporary is a dot-file beside it


_START = None  # each writer's multiprocessing.Barrier, set by _wait_for_the_others


def _wait_for_the_others(start):
    global _START
    _START = start


def _write_entries(args):
    path, worker = args
    from detic_memory.evaluation.embodied_ap50 import write_results_json

    _START.wait()  # all writers begin together, once each has imported what it writes with
    for i in range(60):
        write_results_json(path, f"dataset_{worker}_{i}", {"AP50": float(i)}, protocol="scene")


@pytest.mark.slow
def test_processes_writing_results_json_at_once_lose_no_entry(tmp_path):
    import json
    import multiprocessing

    path = str(tmp_path / "results.json")
    context = multiprocessing.get_context("spawn")
    # one writer per pool process: each blocks on the barrier until all 3 wait there, so no process takes 2 tasks;
    # the timeout only turns a writer that never arrives (it died) into a BrokenBarrierError instead of a hang
    start = context.Barrier(3, timeout=600)
    with context.Pool(3, initializer=_wait_for_the_others, initargs=(start,)) as pool:
        pool.map(_write_entries, [(path, w) for w in range(3)], chunksize=1)
    with open(path) as f:
        data = json.load(f)
    assert sorted(data) == sorted(f"dataset_{w}_{i}" for w in range(3) for i in range(60))
    assert data["dataset_2_59"] == {"AP50": 59.0, "protocol": "scene"}


MEMORY_CRASH_WRITER = """
import sys, time
sys.path.insert(0, {repo!r})
import torch
import detic_memory  # noqa: F401
from detic_memory.memory import ImplicitObjectMemory
from detic_memory.modeling.memory_store import MemoryStore

store = MemoryStore(ImplicitObjectMemory(feature_dim=4))
store.load({path!r})
store.state("robot", 0).counts.fill_(7)  # the new content, never to land

def half_then_hang(obj, f, *args, **kwargs):
    f.write(b"PK half of a zip archive")
    f.flush()
    sys.stdout.write("writing\\n"); sys.stdout.flush()
    time.sleep(60)  # killed here, mid-save

torch.save = half_then_hang
store.save({path!r})
"""


@pytest.mark.slow
def test_a_process_killed_mid_save_memory_leaves_the_previous_memory_file(tmp_path):
    import subprocess
    import sys

    import torch

    from detic_memory.geometry import pose_from_xyz_theta
    from detic_memory.memory import ImplicitObjectMemory, ObjectObservations
    from detic_memory.modeling.memory_store import MemoryStore

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = str(tmp_path / "memory.pth")
    memory = ImplicitObjectMemory(feature_dim=4)
    store = MemoryStore(memory)
    state = store.state("robot", 0)
    K = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
    obs = ObjectObservations(features=torch.ones(1, 4), scores=torch.tensor([0.9]),
                             boxes=torch.tensor([[0.0, 0.0, 4.0, 2.0]]))
    memory.write([state], torch.full((1, 2, 4), 2.0), K, pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)[None], [obs])
    store.save(path)
    before = open(path, "rb").read()

    proc = subprocess.Popen([sys.executable, "-c", MEMORY_CRASH_WRITER.format(repo=repo, path=path)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"  # the temporary file is half written now
    proc.kill()
    proc.wait(timeout=30)
    assert open(path, "rb").read() == before
    reloaded = MemoryStore(ImplicitObjectMemory(feature_dim=4))
    reloaded.load(path)  # loadable, and the memory it held
    assert reloaded.get("robot").counts[: reloaded.get("robot").num_cells].tolist() == [1, 1, 1, 1]
