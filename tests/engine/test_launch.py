"""The CPU-capable launcher: a real 2-process gloo job, plus the single-process and argument checks.

Spawned workers unpickle ``main_func`` by reference, so the worker functions are module-level here and the
child processes import this module (pytest's rootdir setup puts tests/ on the sys.path they inherit).
"""
import atexit
import json
import os

import pytest
import torch
import torch.multiprocessing as mp
from detectron2.utils import comm

import detic_memory  # noqa: F401  (registers the plugin; the workers import this module on their own)
from detic_memory.engine.launch import _resolve_dist_url, cpu_threads_per_process, create_ddp_model, launch

# Two processes on CPU, even where GPUs are visible: more processes than GPUs takes the gloo path
# (and without CUDA it always does).
NUM_PROCESSES = max(2, torch.cuda.device_count() + 1) if torch.cuda.is_available() else 2


def rendezvous(tmp_path):
    """A file:// init method: the workers meet in a file of ``tmp_path``, so no TCP port is picked (and raced for)."""
    return (tmp_path / "rendezvous").as_uri()


def _report_teardown(path):
    """At the worker's exit: are the process groups gone (none is left for the interpreter's finalisation)?"""
    with open(path, "w") as f:
        json.dump({"initialized": torch.distributed.is_initialized(),
                   "local_group": comm._LOCAL_PROCESS_GROUP is not None,
                   "cached_groups": comm._get_global_gloo_group.cache_info().currsize}, f)


def _two_process_job(out_dir):
    """Runs in every worker: report ranks, an all_reduce and DDP gradients to ``out_dir/rank<r>.json``, and at the
    worker's exit the process groups' state to ``out_dir/exit<r>.json``."""
    rank = comm.get_rank()
    atexit.register(_report_teardown, os.path.join(out_dir, f"exit{rank}.json"))
    total = torch.tensor([float(rank + 1)])
    torch.distributed.all_reduce(total)
    gathered = comm.all_gather(rank)  # an object collective: detectron2 caches the group it runs on

    torch.manual_seed(0)  # same initial weights everywhere (DDP also broadcasts rank 0's)
    linear = torch.nn.Linear(2, 1)
    model = create_ddp_model(linear)
    x = torch.tensor([[float(rank + 1), 2.0 * (rank + 1)]])  # different data per rank
    model(x).sum().backward()

    result = {
        "world_size": comm.get_world_size(),
        "rank": rank,
        "local_rank": comm.get_local_rank(),
        "local_size": comm.get_local_size(),
        "all_reduce": total.item(),
        "all_gather": gathered,
        "is_ddp": isinstance(model, torch.nn.parallel.DistributedDataParallel),
        "weight_grad": linear.weight.grad.tolist(),
        "bias_grad": linear.bias.grad.tolist(),
        "threads": torch.get_num_threads(),
    }
    with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
        json.dump(result, f)


def _failing_job():
    if comm.get_rank() == 1:
        raise RuntimeError("worker one fails on purpose")


@pytest.mark.slow
def test_two_cpu_processes_ranks_all_reduce_and_ddp_gradients(tmp_path, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)  # let the launcher pick the thread count
    launch(_two_process_job, NUM_PROCESSES, dist_url=rendezvous(tmp_path), args=(str(tmp_path),))

    results = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(NUM_PROCESSES)]
    n = NUM_PROCESSES
    for r, res in enumerate(results):
        assert res["world_size"] == n
        assert res["rank"] == r
        assert res["local_rank"] == r  # one machine: local rank == global rank
        assert res["local_size"] == n
        assert res["all_reduce"] == n * (n + 1) / 2  # sum of rank + 1
        assert res["all_gather"] == list(range(n))
        assert res["is_ddp"]
        assert res["threads"] == cpu_threads_per_process(n)
        # loss = w.x + b on x_r = (r+1, 2(r+1)): d/dw = x_r, d/db = 1; DDP averages them over ranks.
        mean = (n + 1) / 2  # mean of r + 1 over r = 0..n-1
        assert res["weight_grad"][0] == pytest.approx([mean, 2 * mean])
        assert res["bias_grad"] == pytest.approx([1.0])
        # every group destroyed and detectron2's references to them dropped before the exit: no gloo object is
        # left for the interpreter's finalisation (where it can abort a worker that finished its work)
        assert json.loads((tmp_path / f"exit{r}.json").read_text()) == {"initialized": False, "local_group": False,
                                                                         "cached_groups": 0}


@pytest.mark.slow
def test_worker_error_propagates_with_its_message(tmp_path):
    with pytest.raises(mp.ProcessRaisedException, match="worker one fails on purpose"):
        launch(_failing_job, NUM_PROCESSES, dist_url=rendezvous(tmp_path))


def test_auto_dist_url_is_a_localhost_tcp_port():
    # what "auto" gives the workers (the spawning tests above meet in a file instead: no port to race for)
    scheme, host, port = _resolve_dist_url("auto", 1).split(":")
    assert (scheme, host) == ("tcp", "//127.0.0.1") and 0 < int(port) < 65536


def test_world_size_one_calls_main_func_in_this_process():
    calls = []
    launch(lambda *a: calls.append((a, os.getpid(), comm.get_world_size())), 1, args=(1, "x"))
    assert calls == [((1, "x"), os.getpid(), 1)]


def test_create_ddp_model_without_distributed_returns_the_model():
    model = torch.nn.Linear(2, 1)
    assert create_ddp_model(model) is model


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_machines": 2, "dist_url": "auto"}, "single-machine"),
        ({"dist_url": "127.0.0.1:1234"}, "must start with"),
        ({"num_machines": 2, "machine_rank": 2, "dist_url": "tcp://127.0.0.1:1234"}, "machine_rank"),
        ({"num_machines": 0}, "num_machines"),
    ],
)
def test_invalid_arguments_raise_before_spawning(kwargs, message):
    with pytest.raises(ValueError, match=message):
        launch(_failing_job, 2, **kwargs)


def test_zero_processes_is_an_error():
    with pytest.raises(ValueError, match="num_gpus_per_machine"):
        launch(_failing_job, 0)


def test_threads_split_the_cores():
    cores = os.cpu_count() or 1
    assert cpu_threads_per_process(1) == cores
    assert cpu_threads_per_process(cores * 4) == 1
