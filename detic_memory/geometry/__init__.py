"""Projective geometry between RGB-D frames and the world (paper Eq. 5), in plain PyTorch (no Detectron2 import).

* :mod:`.camera` -- the pinhole camera: intrinsics, pixels, depth, back-projection and projection, and
  :func:`camera_problem`, the one check of a frame's camera (finite, pinhole K, rigid pose, sizes);
* :mod:`.world` -- the world frame (gravity aligned, its up axis) and poses in it: the paper's robot pose,
  quaternions, Habitat's conventions, the sensor noise of the robustness experiment.

The ground-plane grid the memory indexes is the memory's own (:mod:`detic_memory.memory.grid`).
"""
from .camera import *  # noqa: F401,F403
from .camera import __all__ as _camera_names
from .world import *  # noqa: F401,F403
from .world import __all__ as _world_names

__all__ = list(_camera_names) + list(_world_names)
