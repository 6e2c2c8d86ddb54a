"""A drop-in for :func:`detectron2.engine.launch` that also runs distributed jobs on CPU.

detectron2 0.6's launcher requires CUDA: its worker asserts ``torch.cuda.is_available()``, joins an NCCL
process group and pins one GPU per process. :func:`launch` here keeps that behaviour whenever CUDA can
serve the request and otherwise starts CPU worker processes joined by a ``gloo`` process group, set up the
same way (global ranks, ``comm._LOCAL_PROCESS_GROUP``, a barrier before ``main_func``), so code written
against :mod:`detectron2.utils.comm` runs unchanged.

:func:`create_ddp_model` replaces :func:`detectron2.engine.create_ddp_model`, which always passes
``device_ids=[local_rank]`` and so cannot wrap a CPU module.
"""
import gc
import logging
import os
import socket
from datetime import timedelta
from typing import Any, Callable, Optional, Sequence

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from detectron2.engine.launch import DEFAULT_TIMEOUT
from detectron2.engine.launch import launch as _detectron2_launch
from detectron2.utils import comm
from torch.nn.parallel import DistributedDataParallel

__all__ = ["DEFAULT_TIMEOUT", "launch", "create_ddp_model", "cpu_threads_per_process"]

logger = logging.getLogger(__name__)

_INIT_METHODS = ("tcp://", "file://", "env://")


def launch(
    main_func: Callable[..., Any],
    num_gpus_per_machine: int,
    num_machines: int = 1,
    machine_rank: int = 0,
    dist_url: Optional[str] = None,
    args: Sequence[Any] = (),
    timeout: timedelta = DEFAULT_TIMEOUT,
) -> None:
    """Run ``main_func(*args)`` in ``num_machines * num_gpus_per_machine`` processes.

    Call it on every machine of the job, as :func:`detectron2.engine.launch`, whose signature and
    semantics it keeps. With a world size of 1, ``main_func(*args)`` runs directly in this process.

    - CUDA is available and this machine has at least ``num_gpus_per_machine`` GPUs: the call goes to
      detectron2's launcher unchanged (one process per GPU, NCCL).
    - Otherwise ``num_gpus_per_machine`` is the number of CPU worker processes per machine
      (``num_processes``): each joins a ``gloo`` process group, and each limits torch's intra-op threads
      to :func:`cpu_threads_per_process` so that the workers share the CPU cores instead of
      oversubscribing them (``OMP_NUM_THREADS``, when set, is left to take effect instead).

    An exception in any worker stops the job and is raised here as a
    :class:`torch.multiprocessing.ProcessRaisedException` that carries the worker's traceback.

    Args:
        main_func: a picklable (module-level) function, called as ``main_func(*args)`` in every process.
        num_gpus_per_machine: GPUs per machine; on CPU, worker processes per machine.
        num_machines: number of machines in the job.
        machine_rank: rank of this machine, in ``[0, num_machines)``.
        dist_url: ``init_method`` of the process group, e.g. ``"tcp://127.0.0.1:8686"`` or ``"file:///tmp/x"``;
            ``"auto"`` picks a free port on localhost (single-machine jobs only); ``None`` means torch's
            default ``env://`` (``MASTER_ADDR`` and ``MASTER_PORT`` from the environment).
        args: arguments for ``main_func``.
        timeout: timeout of the process group's operations.
    """
    if num_gpus_per_machine < 1:
        raise ValueError(f"num_gpus_per_machine must be >= 1, got {num_gpus_per_machine}")
    if num_machines < 1:
        raise ValueError(f"num_machines must be >= 1, got {num_machines}")
    if not 0 <= machine_rank < num_machines:
        raise ValueError(f"machine_rank must be in [0, {num_machines}), got {machine_rank}")
    world_size = num_machines * num_gpus_per_machine
    if world_size == 1:
        main_func(*args)
        return
    if torch.cuda.is_available() and num_gpus_per_machine <= torch.cuda.device_count():
        _detectron2_launch(
            main_func, num_gpus_per_machine, num_machines, machine_rank, dist_url, tuple(args), timeout
        )
        return
    if torch.cuda.is_available():
        logger.warning(
            "%d processes per machine requested but only %d GPU(s) visible: running them on CPU with gloo.",
            num_gpus_per_machine,
            torch.cuda.device_count(),
        )
    dist_url = _resolve_dist_url(dist_url, num_machines)
    mp.start_processes(
        _cpu_worker,
        nprocs=num_gpus_per_machine,
        args=(main_func, world_size, num_gpus_per_machine, machine_rank, dist_url, tuple(args), timeout),
        daemon=False,
        start_method="spawn",
    )


def cpu_threads_per_process(num_processes: int) -> int:
    """torch intra-op threads for each of ``num_processes`` CPU workers: the cores split evenly, at least 1."""
    return max(1, (os.cpu_count() or 1) // num_processes)


def create_ddp_model(model: torch.nn.Module, *, fp16_compression: bool = False, **kwargs) -> torch.nn.Module:
    """Wrap ``model`` in :class:`DistributedDataParallel` when there is more than one process.

    Same as :func:`detectron2.engine.create_ddp_model`, except that ``device_ids`` defaults to
    ``[local_rank]`` only for a model whose parameters are all on CUDA, and to ``None`` otherwise
    (DDP requires ``None`` for CPU modules). An explicit ``device_ids`` in ``kwargs`` is passed as given.

    Args:
        model: the module to wrap; returned unchanged when the world size is 1.
        fp16_compression: register DDP's fp16 gradient-compression communication hook.
        kwargs: other arguments of :class:`DistributedDataParallel` (e.g. ``broadcast_buffers=False``).
    """
    if comm.get_world_size() == 1:
        return model
    if "device_ids" not in kwargs:
        params = list(model.parameters())
        on_cuda = bool(params) and all(p.device.type == "cuda" for p in params)
        kwargs["device_ids"] = [comm.get_local_rank()] if on_cuda else None
    ddp = DistributedDataParallel(model, **kwargs)
    if fp16_compression:
        from torch.distributed.algorithms.ddp_comm_hooks import default as comm_hooks

        ddp.register_comm_hook(state=None, hook=comm_hooks.fp16_compress_hook)
    return ddp


def _resolve_dist_url(dist_url: Optional[str], num_machines: int) -> Optional[str]:
    """Validate ``dist_url`` and turn ``"auto"`` into a free localhost port."""
    if dist_url == "auto":
        if num_machines != 1:
            raise ValueError(
                f'dist_url="auto" picks a port on this machine, so it works only for single-machine jobs '
                f'(num_machines={num_machines}); pass a URL all machines can reach, e.g. "tcp://HOST:PORT".'
            )
        return f"tcp://127.0.0.1:{_find_free_port()}"
    if dist_url is None:
        return None
    if not dist_url.startswith(_INIT_METHODS):
        raise ValueError(f"dist_url must start with one of {', '.join(_INIT_METHODS)} or be 'auto', got {dist_url!r}")
    if num_machines > 1 and dist_url.startswith("file://"):
        logger.warning("file:// is not a reliable init_method in multi-machine jobs. Prefer tcp://")
    return dist_url


def _find_free_port() -> int:
    """A TCP port on localhost that was free a moment ago (another process may still take it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _cpu_worker(
    local_rank: int,
    main_func: Callable[..., Any],
    world_size: int,
    num_processes: int,
    machine_rank: int,
    dist_url: Optional[str],
    args: tuple,
    timeout: timedelta,
) -> None:
    """Body of one spawned CPU process: join the gloo group, set up the local group, run ``main_func``."""
    if "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(cpu_threads_per_process(num_processes))
    global_rank = machine_rank * num_processes + local_rank
    try:
        dist.init_process_group(
            backend="gloo", init_method=dist_url, world_size=world_size, rank=global_rank, timeout=timeout
        )
    except Exception:
        logger.error("Could not join the gloo process group at %s (rank %d of %d).", dist_url, global_rank, world_size)
        raise
    _set_up_local_group(world_size, num_processes, machine_rank)
    # A barrier right after init avoids a possible timeout of the first collective in main_func.
    comm.synchronize()
    main_func(*args)
    # Only after a success: a failing worker keeps its groups, and so its connections, until it exits, so that its
    # error, not a peer's lost connection, is the first one the launcher sees.
    _destroy_process_groups()


def _set_up_local_group(world_size: int, num_processes: int, machine_rank: int) -> None:
    """One group per machine, created by every process in the same order (``new_group`` is collective), exactly
    as detectron2's launcher does; ``comm.get_local_rank()`` and ``get_local_size()`` read it."""
    if comm._LOCAL_PROCESS_GROUP is not None:
        raise RuntimeError("detectron2.utils.comm._LOCAL_PROCESS_GROUP is already set in a fresh worker")
    for i in range(world_size // num_processes):
        group = dist.new_group(list(range(i * num_processes, (i + 1) * num_processes)))
        if i == machine_rank:
            comm._LOCAL_PROCESS_GROUP = group


def _destroy_process_groups() -> None:
    """Destroy every process group and drop detectron2's references to them while the interpreter is fully alive.

    ``destroy_process_group`` only drops torch's own references. detectron2's ``comm`` keeps two more: the
    local group (``comm._LOCAL_PROCESS_GROUP``) and the group its object collectives use (the cache of
    ``comm._get_global_gloo_group``, the default group itself under gloo). Left there, the groups' gloo
    objects are destroyed only in the interpreter's finalisation, if at all, where a worker that finished its
    work can die of ``terminate called without an active exception`` (SIGABRT) and fail the job.
    """
    if dist.is_initialized():  # main_func may have destroyed it already
        dist.destroy_process_group()
    comm._LOCAL_PROCESS_GROUP = None
    comm._get_global_gloo_group.cache_clear()
    gc.collect()
