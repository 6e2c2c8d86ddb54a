"""Geometry-consistent augmentation: what Detectron2 transforms do to depth maps and camera intrinsics.

Only transforms that keep a pinhole camera with a rigid pose are allowed: resizing (intrinsics rescaled about
pixel corners, depth resampled by nearest neighbour so no depth is blended across object edges) and cropping
(principal point shifted).  Flips are refused: a mirrored image is not the view of any camera with a rigid
camera-to-world pose, so memory geometry would be wrong (it would need fx < 0 or a reflection pose).
"""
import numpy as np
import torch
from detectron2.data import transforms as T

from ..geometry import nearest_source_index, rescale_intrinsics

__all__ = ["GeometryTransformError", "transform_intrinsics", "transform_depth", "resize_intrinsics"]


class GeometryTransformError(ValueError):
    """An augmentation that cannot keep depth, intrinsics and pose consistent."""


def resize_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (NumPy, float64) of an image resized by (sx, sy), pixel centres at integer coordinates:
    fx' = sx fx, cx' = sx (cx + 0.5) - 0.5 (:func:`detic_memory.geometry.rescale_intrinsics`, the one rule)."""
    return rescale_intrinsics(torch.as_tensor(np.array(K, dtype=np.float64)), sx, sy).numpy()


def _flatten(transforms):
    if isinstance(transforms, T.TransformList):
        out = []
        for t in transforms.transforms:
            out += _flatten(t)
        return out
    return [transforms]


def transform_intrinsics(K: np.ndarray, transforms) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    for t in _flatten(transforms):
        if isinstance(t, T.NoOpTransform):
            continue
        if isinstance(t, T.ResizeTransform):
            K = resize_intrinsics(K, t.new_w / t.w, t.new_h / t.h)
        elif isinstance(t, T.CropTransform):
            K = K.copy()
            K[0, 2] -= t.x0
            K[1, 2] -= t.y0
        else:
            raise GeometryTransformError(
                f"{type(t).__name__} cannot keep depth, intrinsics and pose consistent; the embodied mapper only "
                "allows resizing and cropping (set INPUT.RANDOM_FLIP 'none', no rotation augmentations)")
    return K


def resize_depth_nearest(depth: np.ndarray, new_h: int, new_w: int) -> np.ndarray:
    """Depth resized to ``new_h x new_w`` by nearest neighbour under the integer-centre convention of
    :func:`resize_intrinsics`: output pixel ``i`` takes input pixel ``floor((i + 0.5) n_in / n_out)`` (computed
    exactly in integers), the input pixel whose extent holds the output pixel's centre. No depth is blended across
    object edges. The training mapper, the test mapper and :class:`~detic_memory.EmbodiedPredictor` all use it."""
    h, w = depth.shape
    ys = nearest_source_index(new_h, h).numpy()
    xs = nearest_source_index(new_w, w).numpy()
    return depth[ys[:, None], xs[None, :]]


def transform_depth(depth: np.ndarray, transforms) -> np.ndarray:
    for t in _flatten(transforms):
        if isinstance(t, T.NoOpTransform):
            continue
        if isinstance(t, T.ResizeTransform):
            depth = resize_depth_nearest(depth, t.new_h, t.new_w)
        elif isinstance(t, T.CropTransform):
            depth = depth[t.y0:t.y0 + t.h, t.x0:t.x0 + t.w]
        else:
            raise GeometryTransformError(f"{type(t).__name__} is not allowed on depth (see transform_intrinsics)")
    return np.ascontiguousarray(depth, dtype=np.float32)
