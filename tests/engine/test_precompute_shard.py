"""Memory precomputation split among workers: 2 CPU worker processes (gloo) write the file one process writes, state
for state and in the same stream order, for the plugin's store and for the benchmark's (with its episode parts); a
failed worker fails the run and writes nothing.

The workers are spawned: they unpickle the job function by reference (module-level here) and register the tiny
datasets again (a spawned process starts with an empty DatasetCatalog).
"""
import json
import os
import subprocess
import sys

import pytest
import torch
import torch.multiprocessing as mp
from detectron2.checkpoint import DetectionCheckpointer
from detectron2.data import DatasetCatalog
from detectron2.utils import comm

import detic_memory  # noqa: F401  (registers the plugin; the workers import this module on their own)
from detic_memory.engine import EmbodiedTrainer, launch, precompute_memory
from detic_memory.engine.precompute import merge_memory_shards, shard_path
from detic_memory.modeling import MemoryStore

from helpers import REPO, TINY, TINY_TRAIN, load_tool, tiny_cfg
from helpers import SYNTHETIC_IMPLICIT_OBJECT as IMPLICIT

# An untrained detector's scores are low: keep every detection, so that memory gets written.
KEEP_ALL = ["MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0",
            "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.PRECOMPUTED_PATH", ""]
EXCLUDE_EPISODE = ["MODEL.MEMORY.PRECOMPUTED_EXCLUDE", "episode"]


def _cfg(output_dir, weights, benchmark=False):
    from embodied_bench.diagnostics import load_config as load_bench_config

    opts = ["MODEL.WEIGHTS", weights, *KEEP_ALL] + (EXCLUDE_EPISODE if benchmark else [])
    return tiny_cfg(IMPLICIT, output_dir, *opts, load=load_bench_config if benchmark else None)


def _model(cfg, benchmark=False):
    from embodied_bench.diagnostics import BenchmarkTrainer

    model = (BenchmarkTrainer if benchmark else EmbodiedTrainer).build_model(cfg)
    DetectionCheckpointer(model).load(cfg.MODEL.WEIGHTS)
    return model


def _precompute(cfg, model, output, benchmark=False, walk_observer=None):
    if benchmark:
        from embodied_bench.diagnostics import precompute_benchmark_memory

        return precompute_benchmark_memory(cfg, model, [TINY_TRAIN], output, progress=False)
    return precompute_memory(cfg, model, [TINY_TRAIN], output, progress=False, walk_observer=walk_observer)


class _FailOnRankOne:
    def __init__(self, store):
        pass

    def before(self, batch):
        if comm.get_rank() == 1:
            raise RuntimeError("worker one fails on purpose")

    def finish(self):
        pass


def _sharded_job(root, weights, output, benchmark, fail):
    """Runs in every worker: the tiny datasets registered again, the model loaded, its scenes precomputed."""
    from detic_memory.data import register_embodied_dataset

    if TINY_TRAIN not in DatasetCatalog.list():
        register_embodied_dataset(TINY_TRAIN, os.path.join(root, "synthetic", "train", "annotations.json"))
    cfg = _cfg(os.path.dirname(output), weights, benchmark)
    stats = _precompute(cfg, _model(cfg, benchmark), output, benchmark, _FailOnRankOne if fail else None)
    with open(f"{output}.stats-{comm.get_rank()}.json", "w") as f:
        json.dump(stats, f)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A random-weight memory model's checkpoint: every process loads the same weights from it."""
    folder = tmp_path_factory.mktemp("weights")
    cfg = _cfg(str(folder), "")
    torch.manual_seed(0)
    model = EmbodiedTrainer.build_model(cfg)
    path = str(folder / "model.pth")
    torch.save({"model": model.state_dict()}, path)
    return path


def assert_same(a, b, where="file"):
    """``a`` and ``b`` equal: dicts with the same keys in the same order, tensors of one dtype equal bit for bit."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} != {list(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), f"{where}: tensors differ"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.mark.slow
@pytest.mark.parametrize("benchmark", [False, True], ids=["plugin", "benchmark_episode_parts"])
def test_two_workers_write_the_single_process_file(tiny_datasets, weights, tmp_path, benchmark):
    single = str(tmp_path / "single" / "memory.pth")
    cfg = _cfg(str(tmp_path / "single"), weights, benchmark)
    one = _precompute(cfg, _model(cfg, benchmark), single, benchmark)

    merged = str(tmp_path / "sharded" / "memory.pth")
    os.makedirs(os.path.dirname(merged))
    launch(_sharded_job, 2, dist_url=(tmp_path / "rendezvous").as_uri(),
           args=(str(tiny_datasets), weights, merged, benchmark, False))

    a, b = load(single), load(merged)
    assert list(a["streams"]) == ["synth_train_0000", "synth_train_0001"]
    assert all(int(s["state"]["keys"].numel()) > 0 for s in a["streams"].values())  # memory was written
    if benchmark:
        assert list(a["episode_parts"]) == list(a["streams"])
    assert_same(a, b)
    assert sorted(os.listdir(tmp_path / "sharded")) == ["memory.pth", "memory.pth.stats-0.json",
                                                        "memory.pth.stats-1.json"]  # the shards are gone
    stats = [json.loads((tmp_path / "sharded" / f"memory.pth.stats-{r}.json").read_text()) for r in (0, 1)]
    for s in stats:  # every worker returns the job's totals
        assert s["workers"] == 2
        assert {k: s[k] for k in ("streams", "frames", "cells")} == {k: one[k] for k in ("streams", "frames", "cells")}
    assert one["workers"] == 1 and one["frames"] == 12


@pytest.mark.slow
def test_a_failed_worker_fails_the_run_and_writes_no_file(tiny_datasets, weights, tmp_path):
    merged = str(tmp_path / "memory.pth")
    with pytest.raises(mp.ProcessRaisedException, match="worker one fails on purpose"):
        launch(_sharded_job, 2, dist_url=(tmp_path / "rendezvous").as_uri(),
               args=(str(tiny_datasets), weights, merged, False, True))
    assert not os.path.exists(merged)


def test_merge_refuses_a_stream_in_two_shards_and_a_missing_shard(tmp_path):
    from detic_memory.memory import ImplicitObjectMemory

    memory = ImplicitObjectMemory(feature_dim=4)
    shards = []
    for r, streams in enumerate([["a", "b"], ["b"]]):
        store = MemoryStore(memory)
        for sid in streams:
            store.state(sid)
        shards.append(shard_path(str(tmp_path / "m.pth"), r, 2))
        store.save(shards[-1])
    with pytest.raises(ValueError, match="stream 'b' is in two memory shards"):
        merge_memory_shards(MemoryStore(memory), shards, str(tmp_path / "m.pth"))
    with pytest.raises(FileNotFoundError, match="every machine sees"):
        merge_memory_shards(MemoryStore(memory), [shards[0], str(tmp_path / "missing")], str(tmp_path / "m.pth"))
    assert merge_memory_shards(MemoryStore(memory), shards[:1], str(tmp_path / "m.pth"), ["b", "a"]) == ["b", "a"]
    assert list(load(tmp_path / "m.pth")["streams"]) == ["b", "a"]
    with pytest.raises(ValueError, match="does not list"):
        merge_memory_shards(MemoryStore(memory), shards[:1], str(tmp_path / "n.pth"), ["a"])
    assert not os.path.exists(tmp_path / "n.pth")


@pytest.mark.slow
def test_tool_with_two_workers_and_its_failure_message(tiny_datasets, weights, tmp_path):
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets), OMP_NUM_THREADS="1")
    tool = [sys.executable, os.path.join(REPO, "tools", "precompute_memory.py"), "--no-progress", "--config-file",
            IMPLICIT, "--num-gpus", "2", "--dist-url", (tmp_path / "rendezvous").as_uri()]
    output = tmp_path / "memory.pth"
    opts = [*TINY, "MODEL.WEIGHTS", weights, *KEEP_ALL, "OUTPUT_DIR", str(tmp_path)]
    proc = subprocess.run(tool + ["--datasets", "embodied_synthetic_train", "--output", str(output), *opts],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    assert stats["streams"] == 2 and stats["frames"] == 12 and stats["workers"] == 2

    cfg = _cfg(str(tmp_path / "single"), weights)
    _precompute(cfg, _model(cfg), str(tmp_path / "single.pth"))  # tiny_train: the same scenes and frames
    assert_same(load(tmp_path / "single.pth"), load(output))

    # the validation split has one scene: two workers cannot share it, and the run says so
    tool[-1] = (tmp_path / "rendezvous_val").as_uri()
    failed = subprocess.run(tool + ["--datasets", "embodied_synthetic_val", "--output", str(tmp_path / "val.pth"),
                                    *opts], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert failed.returncode == 1, failed.stdout[-3000:] + failed.stderr[-3000:]
    assert "failed; " in failed.stderr and "was not written" in failed.stderr
    assert "1 scenes cannot be shared by 2 workers" in failed.stderr
    assert not os.path.exists(tmp_path / "val.pth")
    assert not any(name.startswith("val.pth.shard") for name in os.listdir(tmp_path))

    # several machines need a rendezvous they all reach
    auto = subprocess.run(tool[:-2] + ["--num-machines", "2", "--output", str(tmp_path / "x.pth"), *opts], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=600)
    assert auto.returncode == 2 and "with several machines give a URL they all reach" in auto.stderr, auto.stderr


@pytest.mark.parametrize("written", [True, False])
def test_tool_says_whether_the_file_was_written_when_a_worker_fails(tmp_path, monkeypatch, capsys, written):
    """A worker that dies after rank 0 merged the shards (e.g. in its exit) fails the run, and the message says the
    file was written; one that dies before leaves the earlier file as it was, and the message says so."""
    tool = load_tool("precompute_memory")
    output = tmp_path / "memory.pth"
    output.write_bytes(b"the earlier memory")
    os.utime(output, ns=(10**18, 10**18))  # an old file: its rewrite changes the modification time
    shard = shard_path(str(output), 1, 2)

    def fake_launch(main_func, num_gpus, **kwargs):
        with open(shard, "wb") as f:  # a worker's shard, left behind
            f.write(b"shard")
        if written:
            output.write_bytes(b"the merged memory")
        raise mp.ProcessExitedException("process 1 terminated with signal SIGABRT", error_index=1, error_pid=4321,
                                        exit_code=-6, signal_name="SIGABRT")

    monkeypatch.setattr(tool, "launch", fake_launch)
    status = tool.main(["--config-file", IMPLICIT, "--output", str(output), "--num-gpus", "2",
                        "MODEL.WEIGHTS", str(tmp_path / "base.pth")])
    err = capsys.readouterr().err
    assert status == 1
    assert "worker 1 of 2 on this machine failed" in err and "terminated with signal SIGABRT" in err
    assert not os.path.exists(shard)
    if written:
        assert f"{output} was written, every worker's scenes merged, before the worker failed" in err
        assert output.read_bytes() == b"the merged memory"
    else:
        assert f"{output} was not written (left as it was)" in err
        assert output.read_bytes() == b"the earlier memory"
