"""Mixed precision (autocast) around the spatial memories.

Under ``torch.autocast`` (Detectron2's ``AMPTrainer`` with ``SOLVER.AMP.ENABLED``, or inference with
``TEST.AMP.ENABLED``) the detector computes in float16 or bfloat16; the memories do not:

- every memory read and write runs with autocast off (:func:`full_precision`), so the states keep their dtype
  (float32, or ``MODEL.MEMORY.STORAGE_DTYPE``) and every sum over pixels, views and cells is taken in float32 (a
  float16 sum of a cell's pixel features overflows at 65 504);
- what a read gives the network is cast to the dtype of the features it enhances (``MemoryBackbone``);
- what a write takes from the network (z_o, pixel features, box-head features) is cast to float32 by the memory.

MAMBA's attention layers are part of the network: they run under autocast, their banks cast to the features' dtype.
"""
import contextlib
from typing import Optional

import torch

__all__ = ["autocast_enabled", "full_precision", "autocast_dtype", "inference_autocast", "AMP_DTYPES"]

#: the values of ``TEST.AMP.DTYPE``: "" is the device's autocast default (float16 on CUDA, bfloat16 on CPU)
AMP_DTYPES = ("", "float16", "bfloat16")


def _device_type(device) -> str:
    return torch.device(device).type if not isinstance(device, torch.device) else device.type


def autocast_enabled(device) -> bool:
    """Whether autocast is on for ``device``'s type here."""
    device_type = _device_type(device)
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # PyTorch < 2.4: one query per device type
        if device_type == "cpu":
            return torch.is_autocast_cpu_enabled()
        return device_type == "cuda" and torch.is_autocast_enabled()


def full_precision(device):
    """A context with autocast off for ``device``'s type when it is on (else a no-op context)."""
    if not autocast_enabled(device):
        return contextlib.nullcontext()
    return torch.autocast(device_type=_device_type(device), enabled=False)


def autocast_dtype(cfg) -> Optional[torch.dtype]:
    """The dtype inference autocasts to under ``cfg.TEST.AMP`` (None: ``TEST.AMP.ENABLED`` is off, or the config has
    no ``TEST.AMP``)."""
    amp = cfg.TEST.get("AMP")
    if amp is None:
        return None
    name = str(amp.DTYPE)
    if name not in AMP_DTYPES:
        raise ValueError(f"TEST.AMP.DTYPE={name!r}: expected one of {AMP_DTYPES} ('' = the device's default)")
    if not amp.ENABLED:
        return None
    if name:
        return getattr(torch, name)
    device_type = _device_type(cfg.MODEL.DEVICE)
    get_default = getattr(torch, "get_autocast_dtype", None)
    if get_default is not None:
        return get_default(device_type)
    return torch.float16 if device_type == "cuda" else torch.bfloat16


def inference_autocast(device, dtype: Optional[torch.dtype]):
    """``torch.autocast`` for ``device``'s type and ``dtype`` (a no-op context for ``dtype`` None)."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=_device_type(device), dtype=dtype)
