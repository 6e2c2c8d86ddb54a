"""The device type that the device-dependent choices of the memories and the detector follow: the box pooling again
without host reads (:func:`detic_memory.modeling.object_embeddings.pool_again`) and the dense box write's chunk sizes
(:func:`detic_memory.memory.box_write.selection_bytes`). Each choice reads :func:`device_type`; inside
:func:`runs_as_on` every one of them is made as on the device type named, whatever the tensors' device: what a
benchmark that counts a GPU's ops on the CPU needs."""
from __future__ import annotations

import contextlib
from typing import Optional

import torch

__all__ = ["device_type", "runs_as_on"]

_as_on: Optional[str] = None


def device_type(device) -> str:
    """``device``'s type (``"cpu"``, ``"cuda"``, ...), or the type :func:`runs_as_on` names inside its block."""
    return _as_on or torch.device(device).type


@contextlib.contextmanager
def runs_as_on(device_type_name: str):
    """Inside the block, the device-dependent choices are made as on ``device_type_name`` (``"cuda"``, ``"cpu"``)."""
    global _as_on
    kept = _as_on
    _as_on = device_type_name
    try:
        yield
    finally:
        _as_on = kept
