"""The pinhole camera of an RGB-D frame, in plain PyTorch (no Detectron2 import): intrinsics, pixels, depth,
back-projection (paper Eq. 5) and projection, and :func:`camera_problem`, the one check of a frame's camera that the
model, the stream readers and the dataset validator share.

Conventions (fixed for the whole project; :mod:`detic_memory.geometry`):

* **Camera frame**: OpenCV -- x right, y down, z forward (along the optical axis).
* **Pose**: a 4x4 *camera-to-world* matrix ``T``: ``X_world = R @ X_cam + t``.  (The paper's Eq. 5 writes
  ``R^-1`` because there ``R`` is the world-to-camera extrinsic rotation; ours is its inverse.)
* **Pixels**: ``u`` = column, ``v`` = row, pixel *centres* at integer coordinates.  Pixel ``(u, v)`` is
  back-projected along ``K^-1 [u, v, 1]^T``; image pixel ``u`` covers ``[u - 0.5, u + 0.5]``, so a W-pixel
  image spans ``[-0.5, W - 0.5]``.
* **Depth**: metres, z-depth along the optical axis (not ray length).  *Invalid* depth -- 0, negative, NaN,
  +-inf, or greater than ``max_depth`` -- is "no return": such pixels write nothing, read nothing and count no
  view.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "RIGID_TOLERANCE",
    "camera_problem",
    "intrinsics_problem",
    "pose_problem",
    "valid_depth_mask",
    "metric_depth",
    "scale_intrinsics",
    "nearest_source_index",
    "intrinsics_from_fov",
    "rescale_intrinsics",
    "pixel_grid",
    "subsample_pixels",
    "backproject_depth",
    "project_points",
    "transform_points",
    "sample_depth_nearest",
]

# One tolerance for every camera check: K's last row within it of 0 0 1; a pose's last row within it of 0 0 0 1,
# its rotation's |R^T R - I| and |det R - 1| at most it.
RIGID_TOLERANCE = 1e-3


def _host_matrix(value) -> np.ndarray:
    """``value`` (a nested list, a NumPy array or a tensor on any device) as a float64 NumPy array."""
    if isinstance(value, Tensor):
        value = value.detach().to("cpu", torch.float64).numpy()
    return np.asarray(value, dtype=np.float64)


def intrinsics_problem(intrinsics) -> Optional[str]:
    """Why ``intrinsics`` is not a pinhole camera matrix (3 x 3, finite, fx and fy > 0, last row 0 0 1 within
    :data:`RIGID_TOLERANCE`), or None when it is one. The reason reads after the word "intrinsics"."""
    K = _host_matrix(intrinsics)
    if K.shape != (3, 3):
        return f"are not 3 x 3 (shape {K.shape})"
    if not np.isfinite(K).all():
        return "have non-finite values"
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        return f"have focal lengths fx {K[0, 0]:g}, fy {K[1, 1]:g}: not positive"
    if np.abs(K[2] - [0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
        return f"have the last row {K[2].tolist()}, not 0 0 1 (a pinhole matrix)"
    return None


def pose_problem(pose) -> Optional[str]:
    """Why ``pose`` is not a rigid camera-to-world transform (4 x 4, finite, last row 0 0 0 1, rotation orthonormal
    with determinant +1, all within :data:`RIGID_TOLERANCE`), or None when it is one. The reason reads after the word
    "pose"."""
    T = _host_matrix(pose)
    if T.shape != (4, 4):
        return f"is not 4 x 4 (shape {T.shape})"
    if not np.isfinite(T).all():
        return "has non-finite values"
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
        return f"is not rigid: its last row is {T[3].tolist()}, not 0 0 0 1"
    rotation = T[:3, :3]
    off = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if off > RIGID_TOLERANCE:
        return f"is not rigid: its rotation is not orthonormal (|R^T R - I| = {off:.3g})"
    det = float(np.linalg.det(rotation))
    if abs(det - 1.0) > RIGID_TOLERANCE:
        return f"is not rigid: its rotation has determinant {det:.3g}, not +1" + (" (a reflection)" if det < 0 else "")
    return None


def camera_problem(intrinsics=None, pose=None, depth_size: Optional[Sequence[int]] = None,
                   image_size: Optional[Sequence[int]] = None) -> Optional[Tuple[str, str]]:
    """The first problem of a frame's camera, as ``(key, reason)`` (``key`` one of ``"intrinsics"``, ``"pose"``,
    ``"depth"``), or None: the intrinsics (:func:`intrinsics_problem`), the pose (:func:`pose_problem`) and, when both
    are given, the depth's size (H, W) against the image's. Each argument left None is not checked."""
    if intrinsics is not None:
        problem = intrinsics_problem(intrinsics)
        if problem is not None:
            return "intrinsics", problem
    if pose is not None:
        problem = pose_problem(pose)
        if problem is not None:
            return "pose", problem
    if depth_size is not None and image_size is not None and tuple(depth_size) != tuple(image_size):
        return "depth", (f"is {tuple(depth_size)[1]} x {tuple(depth_size)[0]} (W x H), the image "
                         f"{tuple(image_size)[1]} x {tuple(image_size)[0]}: depth must be aligned with the image")
    return None


def metric_depth(depth, depth_scale: Optional[float] = None, where: str = "depth"):
    """``depth`` as float32 metres (a NumPy array or a tensor, as given), the one rule wherever depth enters:
    float depth is metres as it is; integer depth (a RealSense's or a TUM folder's 16-bit units) needs its
    ``depth_scale``, the units per metre (1000 for millimetres), and is divided by it; without one it is an error
    naming the dtype and the fix, never silently read as metres. ``where`` names the input in the error."""
    is_tensor = torch.is_tensor(depth)
    if not is_tensor:
        depth = np.asarray(depth)
    dtype = depth.dtype
    floating = dtype.is_floating_point if is_tensor else np.issubdtype(dtype, np.floating)
    if depth_scale is not None:
        scale = float(depth_scale)
        if not math.isfinite(scale) or scale <= 0:
            raise ValueError(f"{where}: depth_scale {depth_scale!r} must be a positive number of units per metre "
                             "(1000 for millimetres)")
    elif not floating:
        raise ValueError(f"{where} is {dtype} (integer units, e.g. a RealSense's millimetres): depth must be float "
                         "metres; pass depth_scale=1000 (its units per metre), or give depth / 1000.0 as float32")
    out = depth.to(torch.float32) if is_tensor else depth.astype(np.float32, copy=False)
    return out if depth_scale is None else out / np.float32(scale)


def valid_depth_mask(depth: Tensor, max_depth: Optional[float] = None) -> Tensor:
    """True where depth is a return: finite, > 0 and (if ``max_depth`` is given) <= ``max_depth``."""
    valid = torch.isfinite(depth) & (depth > 0)
    if max_depth is not None and math.isfinite(max_depth):
        valid &= depth <= max_depth
    return valid


def rescale_intrinsics(intrinsics: Tensor, sx: float, sy: float) -> Tensor:
    """Intrinsics of an image resampled by factors ``(sx, sy)`` over the same field of view.

    With pixel centres at integer coordinates, pixel centre ``u`` lies at ``u + 0.5`` from the image's corner;
    resampling scales that distance, ``u' + 0.5 = sx (u + 0.5)``.  Hence::

        fx' = sx fx,   cx' = sx (cx + 0.5) - 0.5
        fy' = sy fy,   cy' = sy (cy + 0.5) - 0.5     (skew scaled by sx)

    The one rule for every resize: the mappers' (:func:`detic_memory.data.transforms.resize_intrinsics`) and the
    reads' (:func:`scale_intrinsics`).  Works on (3, 3) or (..., 3, 3) tensors; returns a new tensor.
    """
    K = intrinsics.clone()
    K[..., 0, 0] = intrinsics[..., 0, 0] * sx
    K[..., 0, 1] = intrinsics[..., 0, 1] * sx
    K[..., 0, 2] = (intrinsics[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 1] = intrinsics[..., 1, 1] * sy
    K[..., 1, 2] = (intrinsics[..., 1, 2] + 0.5) * sy - 0.5
    return K


def scale_intrinsics(intrinsics: Tensor, image_size: Sequence[int], size: Sequence[int]) -> Tensor:
    """Intrinsics of an image of size ``image_size = (H, W)`` resampled to a map of size ``size = (h, w)``.

    The resampled map covers the same field of view (image extent ``[-0.5, W - 0.5]`` maps onto
    ``[-0.5, w - 0.5]``), so feature pixel ``u'`` is centred at image coordinate ``u = (u' + 0.5) * W / w - 0.5``:
    :func:`rescale_intrinsics` with ``sx = w / W`` and ``sy = h / H``.  Works on (3, 3) or (..., 3, 3) tensors.
    """
    H, W = int(image_size[0]), int(image_size[1])
    h, w = int(size[0]), int(size[1])
    if (h, w) == (H, W):
        return intrinsics
    return rescale_intrinsics(intrinsics, w / W, h / H)


def subsample_pixels(depth: Tensor, intrinsics: Tensor, stride: int) -> Tuple[Tensor, Tensor]:
    """Every ``stride``-th pixel of a depth image, as an image of its own, and its intrinsics.

    Pixel ``(u', v')`` of the result is pixel ``(s u' + o, s v' + o)`` of ``depth`` (``o = s // 2``: the middle
    pixel of each s x s block), so ``u' = (u - o) / s``::

        K' = [[1/s, 0, -o/s], [0, 1/s, -o/s], [0, 0, 1]] @ K

    ``depth`` (..., H, W) gives (..., ceil((H - o) / s), ceil((W - o) / s)); ``intrinsics`` (..., 3, 3). Each kept
    pixel back-projects exactly where it did in the full image. ``stride`` 1 returns the inputs."""
    stride = int(stride)
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    if stride == 1:
        return depth, intrinsics
    o = stride // 2
    S = torch.tensor([[1.0 / stride, 0.0, -o / stride], [0.0, 1.0 / stride, -o / stride], [0.0, 0.0, 1.0]],
                     dtype=torch.float64, device=intrinsics.device)
    K = (S @ intrinsics.to(torch.float64)).to(intrinsics.dtype)
    return depth[..., o::stride, o::stride], K


def intrinsics_from_fov(hfov_deg: float, width: int, height: int, dtype=torch.float32, device=None) -> Tensor:
    """Square-pixel pinhole intrinsics from a horizontal field of view (Habitat's sensor model).

    ``fx = fy = (W / 2) / tan(hfov / 2)``, principal point at the image centre ``((W - 1) / 2, (H - 1) / 2)``
    under the integer-pixel-centre convention.
    """
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return torch.tensor(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device
    )


def pixel_grid(h: int, w: int, device=None, dtype=torch.float32) -> Tuple[Tensor, Tensor]:
    """Pixel-centre coordinates ``(u, v)`` of an ``h x w`` map, each of shape (h, w): u = column, v = row."""
    v, u = torch.meshgrid(
        torch.arange(h, device=device, dtype=dtype), torch.arange(w, device=device, dtype=dtype), indexing="ij"
    )
    return u, v


def _as_batch(t: Tensor, ndim: int) -> Tuple[Tensor, bool]:
    if t.dim() == ndim:
        return t.unsqueeze(0), True
    return t, False


def backproject_depth(depth: Tensor, intrinsics: Tensor, pose: Optional[Tensor] = None) -> Tensor:
    """Eq. 5: 3-D points of every pixel, ``X = R (d K^-1 [u v 1]^T) + t``.

    Args:
        depth: (H, W) or (B, H, W) z-depth in metres.
        intrinsics: (3, 3) or (B, 3, 3) for this (H, W) map.
        pose: (4, 4) or (B, 4, 4) camera-to-world; ``None`` returns camera-frame points.

    Returns (H, W, 3) or (B, H, W, 3) points (world frame if ``pose`` is given).  Invalid depths give
    meaningless points; mask them with :func:`valid_depth_mask`.
    """
    depth_b, squeeze = _as_batch(depth, 2)
    B, H, W = depth_b.shape
    dtype = depth_b.dtype if depth_b.is_floating_point() else torch.float32
    K = intrinsics.to(dtype).expand(B, 3, 3) if intrinsics.dim() == 2 else intrinsics.to(dtype)
    A = torch.linalg.inv(K)  # (B,3,3)
    t = None
    if pose is not None:
        T = pose.to(dtype).expand(B, 4, 4) if pose.dim() == 2 else pose.to(dtype)
        A = T[:, :3, :3] @ A
        t = T[:, :3, 3]
    u, v = pixel_grid(H, W, device=depth_b.device, dtype=dtype)
    rays = (
        A[:, None, None, :, 0] * u[None, :, :, None]
        + A[:, None, None, :, 1] * v[None, :, :, None]
        + A[:, None, None, :, 2]
    )  # (B,H,W,3)
    pts = rays * depth_b.to(dtype)[..., None]
    if t is not None:
        pts = pts + t[:, None, None, :]
    return pts[0] if squeeze else pts


def transform_points(points: Tensor, transform: Tensor) -> Tensor:
    """Apply a 4x4 transform (or a batch (B,4,4) to points (B, ..., 3)) to points (..., 3)."""
    R = transform[..., :3, :3]
    t = transform[..., :3, 3]
    if transform.dim() == 2:
        return points @ R.transpose(0, 1) + t
    B = transform.shape[0]
    flat = points.reshape(B, -1, 3)
    out = flat @ R.transpose(1, 2) + t[:, None, :]
    return out.reshape(points.shape)


def project_points(points: Tensor, intrinsics: Tensor, pose: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Inverse of :func:`backproject_depth`: world points (..., 3) -> pixel coords (..., 2) as (u, v) and z-depth.

    With batched ``intrinsics``/``pose`` (B,3,3)/(B,4,4), ``points`` must be (B, ..., 3).  Points behind the
    camera get a negative depth (and meaningless pixel coordinates).
    """
    dtype = points.dtype
    if pose is not None:
        pose = pose.to(dtype)
        world_to_cam = torch.linalg.inv(pose)
        points = transform_points(points, world_to_cam)
    K = intrinsics.to(dtype)
    if K.dim() == 2:
        pix = points @ K.transpose(0, 1)
    else:
        B = K.shape[0]
        pix = (points.reshape(B, -1, 3) @ K.transpose(1, 2)).reshape(points.shape)
    z = pix[..., 2]
    uv = pix[..., :2] / z[..., None]
    return uv, points[..., 2]


def sample_depth_nearest(depth: Tensor, size: Sequence[int]) -> Tensor:
    """Depth at feature resolution ``size = (h, w)``: the image pixel nearest to each feature pixel's centre.

    Feature pixel ``(u', v')`` has its centre at image coordinates ``u = (u' + 0.5) W / w - 0.5`` (same for v);
    the sampled image pixel is ``clamp(floor(u + 0.5), 0, W - 1)`` (ties round up).  For stride 8 that is image
    pixel ``8 u' + 4``.  Invalid samples stay invalid (the rule does not search for a valid neighbour).
    Works on (H, W) or (B, H, W).
    """
    H, W = depth.shape[-2:]
    h, w = int(size[0]), int(size[1])
    if (h, w) == (H, W):
        return depth
    rows = nearest_source_index(h, H, depth.device)
    cols = nearest_source_index(w, W, depth.device)
    return depth.index_select(-2, rows).index_select(-1, cols)


def nearest_source_index(n_out: int, n_in: int, device=None) -> Tensor:
    """(n_out,) int64: for each pixel of a row (or column) of ``n_out`` resampled pixels spanning the same extent as
    ``n_in`` source pixels, the source pixel holding its centre (integer-centre convention; ties round up). The one
    nearest-neighbour rule of the project: depth sampled at feature pixels and depth resized by the data mappers
    and the predictor (:func:`detic_memory.data.transforms.resize_depth_nearest`)."""
    # floor((i + 0.5) * n_in / n_out - 0.5 + 0.5) = floor((i + 0.5) * n_in / n_out), computed exactly in ints:
    i = torch.arange(n_out, device=device, dtype=torch.int64)
    idx = torch.div((2 * i + 1) * n_in, 2 * n_out, rounding_mode="floor")
    return idx.clamp_(0, n_in - 1)
