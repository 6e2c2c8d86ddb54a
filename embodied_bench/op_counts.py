"""Counting what a forward pass would launch on a GPU, on CPU: ATen ops by name, the kernel-launching ones among them,
and the ops that force a host-device synchronisation (``tools/benchmark_memory.py --ops``).

On a GPU what an embodied detector's memory costs is mostly the number of kernels it launches and the number of
times the host waits for the device. Both can be counted without a GPU: every ATen op a PyTorch program runs passes
through the dispatcher, where a :class:`~torch.utils._python_dispatch.TorchDispatchMode` sees it, whatever the
device. :class:`OpCounter` records each op under the stage in progress (:meth:`OpCounter.stage`) and classifies it:

* **views** (``func.is_view``: ``view``, ``select``, ``slice``, ``t``, ``expand``, ``detach``, ...) and
  **allocations** (``empty*``, ``lift_fresh``) and shape queries launch no kernel, nor does a Python number wrapped
  as a tensor for an op (``scalar_tensor``: ``x[i] = 0.5``, ``torch.where(m, x, 0.0)``), which goes with the op
  as its argument;
* **host ops**: ops whose tensors all live on the host even when the model runs on a GPU (made by a factory without
  a ``device``, or copied there by ``.cpu()`` / ``.to("cpu")``: :class:`_HostTracker` follows them); they are
  counted apart and neither launch a kernel nor synchronise;
* every other op is **kernel-launching** (one or a few kernels on CUDA);
* **sync-forcing** ops, where CUDA's host waits for the device (the list below). Each is counted once where it
  happens; ``bincount`` counts once although CUDA's waits twice (its input's minimum and maximum).

Sync-forcing ops, after PyTorch's CUDA sync debug mode (``torch.cuda.set_sync_debug_mode("warn")`` warns at every
synchronising ``cudaMemcpy``/``cudaStreamSynchronize`` of ATen: ``c10/cuda/CUDAFunctions.h``,
``warn_or_error_on_sync``) and the ops' CUDA kernels in ``aten/src/ATen/native/cuda``:

* ``_local_scalar_dense``: ``Tensor.item()``, ``bool(t)``, ``int(t)``, ``float(t)``, ``is_nonzero`` and the
  composite ops built on them (``allclose``, ``any()`` used as a condition) -- a device-to-host copy of one value;
* ``nonzero`` (``torch.where(mask)``, ``argwhere``), ``masked_select``, ``index.Tensor`` / ``index_put_`` with a
  bool or uint8 index (``t[mask]``, ``t[mask] = v``: a ``nonzero`` inside) -- their output size is a count on the
  device (``Nonzero.cu``; ``IndexKernel.cpp``'s bool indices);
* ``unique`` / ``unique_consecutive`` / ``unique_dim`` (``Unique.cu``: the number of distinct values);
* ``bincount`` (``SummaryOps.cu``: ``self.min()`` and ``self.max()`` copied to the host, whatever ``minlength``)
  and ``histc`` (its range when none is given);
* ``repeat_interleave`` without ``output_size`` (``Repeat.cu``: the sum of the repeats);
* ``equal`` (``cuda_equal``: a reduction read back), ``is_nonzero``;
* ``_linalg_check_errors`` (``torch.linalg.inv`` and the other checked linear algebra: the error codes read back;
  ``inv_ex`` does not check);
* device-to-host copies: ``Tensor.cpu()``, ``.to("cpu")``, ``.tolist()``, ``.numpy()`` of a device tensor
  (``Copy.cu``: a blocking copy synchronises the stream), counted by a
  :class:`~torch.overrides.TorchFunctionMode` because on CPU they reach no kernel;
* host-to-device copies of host data (``torch.tensor(data, device=d)``, ``host_tensor.to(d)``): a blocking copy
  from pageable memory also synchronises the stream (``Copy.cu``'s ``stream_synchronize``).

What runs on the host stays exact: a CPU run counts the same ops a CUDA run dispatches, as long as the program's
control flow does not depend on the device (this project's does not: its device checks compare devices, no branch
takes another path on CUDA).
"""
from __future__ import annotations

import contextlib
import weakref
from collections import Counter, defaultdict
from typing import Dict, Iterator, Optional

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

__all__ = ["OpCounter", "SYNC_OPS", "NO_KERNEL_OPS", "summarise"]

#: ATen ops (by overload packet name, without ``aten::``) that force a host-device synchronisation on CUDA
SYNC_OPS = frozenset({
    "_local_scalar_dense", "nonzero", "masked_select", "_unique", "_unique2", "unique_dim", "unique_consecutive",
    "unique_dim_consecutive", "bincount", "histc", "equal", "is_nonzero", "_linalg_check_errors",
})
#: ATen ops that launch no kernel beyond the views (``func.is_view``): allocations and metadata
NO_KERNEL_OPS = frozenset({
    "empty", "empty_like", "empty_strided", "new_empty", "new_empty_strided", "lift_fresh", "lift_fresh_copy_",
    "sym_size", "sym_stride", "sym_numel", "sym_storage_offset", "is_same_size", "_has_compatible_shallow_copy_type",
    "set_", "resize_", "_local_scalar_dense", "promote_types", "result_type", "_linalg_check_errors",
    "scalar_tensor",
})
#: ATen ops that wrap a Python number as a 0-dim tensor for the op that takes it (an argument, on a GPU too)
_SCALAR_WRAPS = frozenset({"scalar_tensor"})
# a `_local_scalar_dense` is a copy (counted as a sync), not a kernel; `lift_fresh` is torch.tensor's wrapping

_FACTORIES = {
    torch.tensor, torch.as_tensor, torch.zeros, torch.ones, torch.full, torch.empty, torch.arange, torch.eye,
    torch.linspace, torch.randn, torch.rand, torch.randint, torch.from_numpy,
}
_HOST_READS = {torch.Tensor.tolist: "tolist", torch.Tensor.numpy: "numpy"}


class _HostTracker(TorchFunctionMode):
    """Marks the tensors that would be on the host in a GPU run (:class:`OpCounter`'s host ops) and counts the
    Python-level copies between host and device, which a CPU run dispatches to no kernel.

    On CPU the frame's device is ``cpu`` too, so the host is told apart by how the program names it: a factory
    without ``device`` (or with the string ``"cpu"``), ``.cpu()``, ``.to("cpu")``, ``torch.from_numpy`` make host
    tensors; a ``torch.device`` is taken for the frame's device."""

    def __init__(self, counter: "OpCounter"):
        super().__init__()
        self.counter = counter

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        c = self.counter
        if not c.enabled:
            return func(*args, **kwargs)
        this = args[0] if args and isinstance(args[0], torch.Tensor) else None
        host_factory = func in _FACTORIES and (func is torch.from_numpy or _names_host(kwargs.get("device")))
        if func in (torch.tensor, torch.as_tensor) and not host_factory and not isinstance(this, torch.Tensor):
            c.record_copy("copy host->device (torch.tensor)")
        c.host_depth += host_factory
        try:
            out = func(*args, **kwargs)
        finally:
            c.host_depth -= host_factory
        if host_factory:
            c.mark_host(out)
        elif func is torch.Tensor.cpu or (func is torch.Tensor.to and _to_host(args, kwargs)):
            if this is not None and not c.is_host(this):
                c.record_copy("copy device->host (.cpu())")
            if out is this:  # on CPU the "copy" is the tensor itself: an alias stands for the host copy
                out = c.alias(this)
            c.mark_host(out)
        elif func is torch.Tensor.to and this is not None and c.is_host(this):
            if _to_device(args, kwargs):
                c.record_copy("copy host->device (.to)")
                if out is this:  # on CPU the "copy" is the tensor itself: an alias stands for the device copy
                    out = c.alias(this)
            else:
                c.mark_host(out)  # a dtype conversion on the host
        elif func in _HOST_READS and this is not None and not c.is_host(this):
            c.record_copy(f"copy device->host (.{_HOST_READS[func]}())")
        return out


def _names_host(device) -> bool:
    return device is None or (isinstance(device, str) and device.split(":")[0] == "cpu")


def _to_host(args, kwargs) -> bool:
    """``t.to("cpu")``: the host named by its string."""
    targets = list(args[1:]) + [kwargs.get("device")]
    return any(isinstance(t, str) and t.split(":")[0] == "cpu" for t in targets)


def _to_device(args, kwargs) -> bool:
    """``t.to(device)`` naming a device (a ``torch.device`` is taken for the frame's), not only a dtype."""
    targets = list(args[1:]) + [kwargs.get("device")]
    return any(isinstance(t, (str, torch.device)) for t in targets) and not _to_host(args, kwargs)


class OpCounter(TorchDispatchMode):
    """Counts ATen ops per stage while active (``with OpCounter() as c: ...``).

    ``counts[stage][name]``: how many times op ``name`` (``aten`` overload name, e.g. ``add.Tensor``) ran in the
    stage; :meth:`summary` classifies them (module docstring). Stages nest: :meth:`stage` names the innermost."""

    def __init__(self):
        super().__init__()
        self.counts: Dict[str, Counter] = defaultdict(Counter)
        self.syncs: Dict[str, Counter] = defaultdict(Counter)
        self.host: Dict[str, Counter] = defaultdict(Counter)
        self._stages = ["other"]
        self._host = _TensorSet()  # the host tensors
        self._scalars = _TensorSet()  # the wrapped Python numbers
        self._tracker = _HostTracker(self)
        self.enabled = True
        self.host_depth = 0  # > 0 inside a host factory

    # ------------------------------------------------------------------------------------------ host tensors
    def mark_host(self, out) -> None:
        self._host.add(out)

    def is_host(self, t: torch.Tensor) -> bool:
        return t in self._host

    def mark_scalar(self, out) -> None:
        self._scalars.add(out)

    def is_scalar(self, t: torch.Tensor) -> bool:
        """A Python number wrapped as a tensor for an op (``x[i] = 0.5``, ``torch.where(m, x, 0.0)``): it goes with
        the op as an argument and makes no operand of its own."""
        return t in self._scalars

    def alias(self, t: torch.Tensor) -> torch.Tensor:
        """A view of ``t``, uncounted: on CPU, where a copy between host and device is the tensor itself, it stands
        for the copy."""
        self.enabled = False
        try:
            return t.view_as(t)
        finally:
            self.enabled = True

    def record_copy(self, name: str) -> None:
        self.syncs[self._stages[-1]][name] += 1

    # ------------------------------------------------------------------------------------------ stages
    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        self._stages.append(name)
        try:
            yield
        finally:
            self._stages.pop()

    def wrap(self, name: str, fn):
        """``fn`` counted under stage ``name``."""
        def counted(*args, **kwargs):
            with self.stage(name):
                return fn(*args, **kwargs)
        return counted

    def __enter__(self):
        self._tracker.__enter__()
        return super().__enter__()

    def __exit__(self, *exc):
        try:
            return super().__exit__(*exc)
        finally:
            self._tracker.__exit__(*exc)

    # ------------------------------------------------------------------------------------------ dispatch
    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if not self.enabled:
            return out
        stage = self._stages[-1]
        name = func.name().split("::", 1)[-1]
        packet = name.split(".", 1)[0]
        inputs = list(_tensors(args)) + list(_tensors(kwargs))
        if not inputs and packet in _SCALAR_WRAPS:  # a Python number wrapped for an op: no kernel, either side
            self.counts[stage][name] += 1
            self.mark_scalar(out)
            return out
        # a 0-dim tensor beside host tensors is a number the op takes (a wrapped Python number, or a 0-dim tensor,
        # which may go with tensors of any device): the op is the host's when its other operands are
        operands = [t for t in inputs if not (self.is_scalar(t) or (t.dim() == 0 and not self.is_host(t)))]
        if self.host_depth or (operands and all(self.is_host(t) for t in operands)):
            self.host[stage][name] += 1
            self.mark_host(out)
            return out
        self.counts[stage][name] += 1
        if packet in SYNC_OPS or _bool_indexed(packet, args) or (
                packet == "repeat_interleave" and kwargs.get("output_size") is None and len(args) < 3):
            self.syncs[stage][name] += 1
        return out

    # ------------------------------------------------------------------------------------------ results
    def summary(self, stage: str) -> Dict:
        """One stage's counts: ``ops`` (every op), ``kernels`` (kernel-launching), ``views``, ``allocations``,
        ``syncs`` (sync-forcing, copies included), ``host_ops``, and per-name tables of the kernels and syncs."""
        return summarise(self.counts.get(stage, Counter()), self.syncs.get(stage, Counter()),
                         self.host.get(stage, Counter()))

    def reset(self) -> None:
        self.counts.clear()
        self.syncs.clear()
        self.host.clear()


class _TensorSet:
    """Tensors by identity, held weakly (a tensor freed leaves the set; its id may be reused)."""

    def __init__(self):
        self._refs: Dict[int, "weakref.ref"] = {}

    def add(self, obj) -> None:
        for t in _tensors(obj):
            self._refs[id(t)] = weakref.ref(t)
        if len(self._refs) > 4096:
            self._refs = {k: r for k, r in self._refs.items() if r() is not None}

    def __contains__(self, t) -> bool:
        ref = self._refs.get(id(t))
        return ref is not None and ref() is t


def _tensors(obj) -> Iterator[torch.Tensor]:
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, (list, tuple)):
        for x in obj:
            yield from _tensors(x)
    elif isinstance(obj, dict):
        for x in obj.values():
            yield from _tensors(x)


def _bool_indexed(packet: str, args) -> bool:
    """``index`` / ``index_put`` with a bool or uint8 index (a ``nonzero`` inside on CUDA)."""
    if packet not in ("index", "index_put", "index_put_", "_index_put_impl", "_index_put_impl_"):
        return False
    indices = args[1] if len(args) > 1 else ()
    return any(isinstance(t, torch.Tensor) and t.dtype in (torch.bool, torch.uint8) for t in (indices or ()))


def _is_view(name: str) -> bool:
    packet, _, overload = name.partition(".")
    op = getattr(torch.ops.aten, packet, None)
    if op is None:
        return False
    try:
        return bool(getattr(op, overload or "default").is_view)
    except AttributeError:
        return False


def summarise(counts: Counter, syncs: Counter, host: Optional[Counter] = None) -> Dict:
    """Classify a Counter of op names (see :class:`OpCounter`)."""
    views = sum(n for name, n in counts.items() if _is_view(name))
    allocs = sum(n for name, n in counts.items() if not _is_view(name) and name.split(".")[0] in NO_KERNEL_OPS
                 and name.split(".")[0] != "_local_scalar_dense")
    kernels = Counter({name: n for name, n in counts.items()
                       if not _is_view(name) and name.split(".")[0] not in NO_KERNEL_OPS})
    return {"ops": sum(counts.values()), "kernels": sum(kernels.values()), "views": views, "allocations": allocs,
            "syncs": sum(syncs.values()), "host_ops": sum((host or Counter()).values()),
            "kernels_by_name": dict(kernels.most_common()), "syncs_by_name": dict(syncs.most_common())}
