"""Spatial memories over a growable ground-plane grid, in plain PyTorch (no Detectron2 import).

* :class:`ImplicitObjectMemory` -- the paper's implicit object memory (Eq. 4-9);
* :class:`ExplicitObjectMemory` -- explicit semantic-map baseline (Eq. 10-12);
* :class:`ImplicitPixelMemory` -- GRU pixel-memory baseline (Eq. 13), an ``nn.Module`` trained end to end;
* :class:`MambaMemory` -- the MAMBA video-detection baseline's feature banks and attention (no geometry);
* :class:`MemoryState` -- the per-stream state (reset / clone / to / state_dict / load_state_dict), bounded by
  ``max_cells``: full, it evicts the cells seen least recently (or raises, ``on_full="error"``);
* :class:`ObjectObservations` -- one frame's detections for the object memories.

Geometry conventions are in :mod:`detic_memory.geometry`.
"""
from . import defaults
from .base import SpatialMemory
from .explicit_object import ExplicitObjectMemory
from .implicit_object import ImplicitObjectMemory
from .implicit_pixel import ImplicitPixelMemory
from .mamba import MambaMemory, MambaState
from .observations import ObjectObservations, object_pixels
from .state import MemoryCapacityError, MemoryState

__all__ = [
    "defaults",
    "SpatialMemory",
    "ImplicitObjectMemory",
    "ExplicitObjectMemory",
    "ImplicitPixelMemory",
    "MambaMemory",
    "MambaState",
    "MemoryState",
    "MemoryCapacityError",
    "ObjectObservations",
    "object_pixels",
]
