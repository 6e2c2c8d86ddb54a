"""Projective geometry between RGB-D frames and a ground-plane grid (paper Eq. 5), in plain PyTorch.

Conventions (fixed for the whole project):

* **Camera frame**: OpenCV -- x right, y down, z forward (along the optical axis).
* **Pose**: a 4x4 *camera-to-world* matrix ``T``: ``X_world = R @ X_cam + t``.  (The paper's Eq. 5 writes
  ``R^-1`` because there ``R`` is the world-to-camera extrinsic rotation; ours is its inverse.)
* **World frame**: gravity aligned.  The ground plane is the plane normal to the *up axis* (default ``"z"``:
  world z up, ground plane = (x, y)).  Supported up axes: ``"x"``, ``"y"``, ``"z"``, optionally signed
  (``"-y"``, ``"+z"``).  The ground-plane coordinates of a point are its two non-up coordinates in
  increasing axis order (up z -> (x, y), up y -> (x, z), up x -> (y, z)); the sign of the up axis only
  changes the sign of :func:`height`, never which cell a point falls in.
* **Pixels**: ``u`` = column, ``v`` = row, pixel *centres* at integer coordinates.  Pixel ``(u, v)`` is
  back-projected along ``K^-1 [u, v, 1]^T``; image pixel ``u`` covers ``[u - 0.5, u + 0.5]``, so a W-pixel
  image spans ``[-0.5, W - 0.5]``.
* **Depth**: metres, z-depth along the optical axis (not ray length).  *Invalid* depth -- 0, negative, NaN,
  +-inf, or greater than ``max_depth`` -- is "no return": such pixels write nothing, read nothing and count no
  view.  Frames with a non-finite pose or intrinsics, and pixels whose ground position is not finite or out of
  the key range, are treated the same way.
* **Grid**: square cells of side ``cell_size`` metres; a ground-plane point ``(a, b)`` lies in cell
  ``(floor(a / cell_size), floor(b / cell_size))``.  Each cell has a stable int64 *key*
  (see :func:`cell_keys`); keys sort lexicographically by cell coordinates.

Nothing in this module imports Detectron2.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

__all__ = [
    "GroundGrid",
    "PixelCells",
    "FrameCells",
    "parse_up_axis",
    "valid_depth_mask",
    "scale_intrinsics",
    "nearest_source_index",
    "intrinsics_from_fov",
    "rescale_intrinsics",
    "pixel_grid",
    "backproject_depth",
    "project_points",
    "transform_points",
    "sample_depth_nearest",
    "height",
    "cell_keys",
    "decode_cell_keys",
    "KEY_OFFSET",
    "MAX_CELL_COORD",
    "pose_from_xyz_theta",
    "quaternion_xyzw_to_matrix",
    "habitat_to_opencv_pose",
    "rotation_about_axis",
    "perturb_depth_and_pose",
    "HABITAT_WORLD_TO_Z_UP",
    "OPENGL_TO_OPENCV_CAMERA",
]

# Cell coordinates must satisfy |i|, |j| < MAX_CELL_COORD (2^30 cells = 214,748 km at 0.2 m).
KEY_OFFSET = 1 << 30
MAX_CELL_COORD = 1 << 30
_KEY_SHIFT = 1 << 31


def parse_up_axis(up_axis: str) -> Tuple[int, int, Tuple[int, int]]:
    """Parse ``"z"``, ``"-y"``, ``"+x"``... into ``(up_index, sign, (ground_axis_0, ground_axis_1))``."""
    s = str(up_axis).strip().lower()
    sign = 1
    if s[:1] in "+-" and len(s) == 2:
        sign = -1 if s[0] == "-" else 1
        s = s[1:]
    if s not in ("x", "y", "z"):
        raise ValueError(f"up_axis must be one of 'x', 'y', 'z' (optionally signed, e.g. '-y'); got {up_axis!r}")
    up = "xyz".index(s)
    ground = tuple(a for a in range(3) if a != up)
    return up, sign, ground  # type: ignore[return-value]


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


def height(points: Tensor, up_axis: str = "z") -> Tensor:
    """Signed height of points along the (possibly signed) up axis."""
    up, sign, _ = parse_up_axis(up_axis)
    return points[..., up] * sign


def cell_keys(cells: Tensor) -> Tensor:
    """int64 keys of integer cell coordinates (..., 2): ``(i + 2^30) * 2^31 + (j + 2^30)``.

    Keys are non-negative, unique for ``|i|, |j| < 2^30`` and sort in lexicographic (i, j) order.
    """
    c = cells.to(torch.int64)
    return (c[..., 0] + KEY_OFFSET) * _KEY_SHIFT + (c[..., 1] + KEY_OFFSET)


def decode_cell_keys(keys: Tensor) -> Tensor:
    """Inverse of :func:`cell_keys`: keys (...) -> cell coordinates (..., 2) int64."""
    i = torch.div(keys, _KEY_SHIFT, rounding_mode="floor") - KEY_OFFSET
    j = torch.remainder(keys, _KEY_SHIFT) - KEY_OFFSET
    return torch.stack([i, j], dim=-1)


@dataclass(frozen=True)
class GroundGrid:
    """The ground-plane grid: ``cell_size`` metres per cell, ground plane normal to ``up_axis``."""

    cell_size: float = 0.2
    up_axis: str = "z"

    def __post_init__(self):
        if not (self.cell_size > 0 and math.isfinite(self.cell_size)):
            raise ValueError(f"cell_size must be a positive number of metres, got {self.cell_size}")
        parse_up_axis(self.up_axis)

    @property
    def ground_axes(self) -> Tuple[int, int]:
        return parse_up_axis(self.up_axis)[2]

    def ground_coords(self, points: Tensor) -> Tensor:
        """(..., 3) world points -> (..., 2) ground-plane coordinates in metres."""
        a0, a1 = self.ground_axes
        return torch.stack([points[..., a0], points[..., a1]], dim=-1)

    def cells_of(self, points: Tensor) -> Tuple[Tensor, Tensor]:
        """(..., 3) world points -> ((..., 2) int64 cell coordinates, (...) bool finite-and-in-range mask).

        Coordinates of non-finite or out-of-range points are set to 0; use the mask."""
        g = self.ground_coords(points) / self.cell_size
        g = torch.floor(g)
        ok = torch.isfinite(g).all(dim=-1) & (g.abs() < MAX_CELL_COORD).all(dim=-1)
        g = torch.where(ok[..., None], g, torch.zeros_like(g))
        return g.to(torch.int64), ok

    def cell_centers(self, cells: Tensor, dtype=torch.float32) -> Tensor:
        """(..., 2) integer cell coordinates -> (..., 2) ground-plane coordinates of the cell centres."""
        return (cells.to(dtype) + 0.5) * self.cell_size

    def pixel_cells(
        self,
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        size: Optional[Sequence[int]] = None,
        max_depth: Optional[float] = None,
    ) -> Tuple[Tensor, Tensor]:
        """Cell key of every pixel of a (feature) map, and which pixels have a valid return.

        Args:
            depth: (B, H, W) image-resolution depth.
            intrinsics: (B, 3, 3) intrinsics of the H x W image.
            pose: (B, 4, 4) camera-to-world.
            size: ``(h, w)`` feature-map size; depth is sampled with :func:`sample_depth_nearest` and the
                intrinsics are scaled with :func:`scale_intrinsics`.  ``None`` = image resolution.
            max_depth: depths above it are invalid.

        Returns ``keys`` (B, h, w) int64 (0 where invalid) and ``valid`` (B, h, w) bool.
        """
        pc = self.pixel_cell_coords(depth, intrinsics, pose, size=size, max_depth=max_depth)
        return pc.keys(), pc.valid

    def pixel_cell_coords(
        self,
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        size: Optional[Sequence[int]] = None,
        max_depth: Optional[float] = None,
    ) -> "PixelCells":
        """Like :meth:`pixel_cells` but returns a :class:`PixelCells` (float cell coordinates + validity), from
        which keys and per-frame cell sets are derived without recomputing the geometry.

        Only the two ground-plane coordinates are computed, in float32 (float64 when ``depth`` is float64):
        ``floor((t + d * (R K^-1 [u v 1])) / cell_size)``.  float32 resolves cells exactly up to 2^24 cells
        (3,355 km at 0.2 m) from the world origin; coordinates are clamped to the key range (+-2^30 cells).
        """
        if depth.dim() == 2:
            depth, intrinsics, pose = depth[None], intrinsics[None], pose[None]
        H, W = depth.shape[-2:]
        h, w = (H, W) if size is None else (int(size[0]), int(size[1]))
        frame = self._frame(depth, intrinsics, pose, max_depth)
        d = sample_depth_nearest(depth, (h, w)).to(frame.dtype)
        rays, ok = self._rays(frame, (H, W), (h, w))
        return self._cell_coords(frame, d, self._ray_maps(rays, h, w, frame.dtype), rays, ok, (w, h))

    def feature_cell_coords(
        self,
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        max_depth: Optional[float] = None,
    ) -> "PixelCells":
        """The pixels of several maps of one image (the levels of a feature pyramid) as one :class:`PixelCells` of
        shape (B, 1, sum h w): each map's pixels row-major, the maps in the order of ``sizes``.

        Every pixel's cell and validity are those :meth:`pixel_cell_coords` gives it at its map's size (the same
        operations, element by element); the maps share one pass over their pixels and one frame window."""
        B, H, W = depth.shape
        frame = self._frame(depth, intrinsics, pose, max_depth)
        sizes = tuple((int(h), int(w)) for h, w in sizes)
        level, u, v, source = _map_pixels((H, W), sizes, depth.device)
        d = depth.reshape(B, -1).index_select(1, source).to(frame.dtype)[:, None, :]  # sample_depth_nearest's pixels
        # every map's rays at once (and the image's own, last, which bounds the window): rescale_intrinsics's
        # (K + shift) * scale - shift, element by element, with its constants per map
        shift, scale = _rescaling((H, W), sizes, depth.device)
        K = ((frame.K + shift) * scale).sub_(shift)  # (maps + 1, B, 3, 3)
        inverse, info = torch.linalg.inv_ex(K)  # no error check: that would read `info` on the host
        rays = (frame.pose[:, :3, :3] @ inverse).index_select(-2, _ground_index(self.ground_axes, depth.device))
        rays = rays / self.cell_size
        # as _ray_maps, pixel by pixel: (a u).to(dtype) + (b v + c).to(dtype), a, b, c of its map; both axes at once
        per_pixel = rays[:-1].permute(1, 2, 3, 0).index_select(3, level)  # (B, 2, 3, P)
        ray_maps = ((per_pixel[:, :, 1] * v).add_(per_pixel[:, :, 2]).to(frame.dtype)
                    + (per_pixel[:, :, 0] * u).to(frame.dtype))  # (B, 2, P)
        # the window: every map's pixel centres lie in the image's extent [-0.5, W - 0.5] x [-0.5, H - 0.5]
        return self._cell_coords(frame, d, ray_maps[:, :, None, :], rays[-1], (info == 0).all(dim=0), (W, H),
                                 first=-0.5)

    # ---------------------------------------------------------------------------------------------- pieces
    def _frame(self, depth: Tensor, intrinsics: Tensor, pose: Tensor, max_depth: Optional[float]) -> "_Frame":
        """The frame's intrinsics and pose in float64 (identity where not finite) and its depth limit."""
        dtype = torch.float64 if depth.dtype == torch.float64 else torch.float32
        K, pose = intrinsics.to(torch.float64), pose.to(torch.float64)
        # a frame whose pose or intrinsics are not finite has no usable return at all: its depth limit is below 0
        frame_ok = torch.isfinite(pose).flatten(1).all(dim=1) & torch.isfinite(K).flatten(1).all(dim=1)
        bounded = max_depth is not None and math.isfinite(max_depth)
        limit = torch.where(frame_ok, float(max_depth) if bounded else math.inf, -1.0).to(dtype)[:, None, None]
        eye = torch.eye(4, dtype=torch.float64, device=pose.device)
        pose = torch.where(frame_ok[:, None, None], pose, eye)
        K = torch.where(frame_ok[:, None, None], K, eye[:3, :3])
        return _Frame(dtype, K, pose, limit, bounded, max_depth)

    def _rays(self, frame: "_Frame", image_size, size) -> Tuple[Tensor, Tensor]:
        """(B, 2, 3): the ground-plane cell offsets per metre of depth of ``[u v 1]`` at a map of ``size``; and (B,)
        bool, where the intrinsics are invertible."""
        K = scale_intrinsics(frame.K, image_size, size)
        inverse, info = torch.linalg.inv_ex(K)  # no error check: that would read `info` on the host
        rays = (frame.pose[:, :3, :3] @ inverse).index_select(1, _ground_index(self.ground_axes, K.device))
        return rays / self.cell_size, info == 0

    @staticmethod
    def _ray_maps(rays: Tensor, h: int, w: int, dtype) -> Tensor:
        """The two ray components ``a u + b v + c``, (B, 2, h, w), each an outer sum of a row and a column term."""
        u, v = _pixel_ranges(h, w, rays.device)
        col = (rays[:, :, 0, None] * u).to(dtype)  # (B, 2, w)
        row = (rays[:, :, 1, None] * v).add_(rays[:, :, 2, None]).to(dtype)  # (B, 2, h)
        return row[..., None] + col[..., None, :]

    def _cell_coords(self, frame: "_Frame", d: Tensor, ray_maps: Tensor, rays: Tensor, ok: Tensor, extent,
                     first: float = 0.0):
        """:class:`PixelCells` of depths ``d`` (B, h, w) along ``ray_maps`` (B, 2, h, w; consumed: the coordinates
        are computed in it). ``rays`` at pixels ``first .. extent - 1 - first`` bound the frame window; ``ok`` (B,):
        the frames whose intrinsics are invertible (the others have no return)."""
        # 0 < d <= max_depth (or d < inf when unbounded): also rejects NaN and +-inf
        valid = (d > 0) & ((d <= frame.limit) if frame.bounded else (d < frame.limit))
        valid &= ok[:, None, None]
        origin = frame.pose[:, list(self.ground_axes), 3] / self.cell_size  # (B,2) camera position in cells
        # in place: no second buffer
        x = torch.addcmul(origin[:, :, None, None].to(frame.dtype), ray_maps, d[:, None], out=ray_maps)
        x.floor_().clamp_(-MAX_CELL_COORD, MAX_CELL_COORD - 1)
        return PixelCells(x[:, 0], x[:, 1], valid, rays, origin, frame.max_depth, d, self,
                          corners=(first, extent[0] - 1.0 - first, first, extent[1] - 1.0 - first))

    def seen_cells(
        self, depth: Tensor, intrinsics: Tensor, pose: Tensor, size=None, max_depth: Optional[float] = None
    ) -> list:
        """The set of cells seen in each frame: a list (one per batch element) of sorted unique (k, 2) int64
        cell coordinates of all valid-depth pixels."""
        pc = self.pixel_cell_coords(depth, intrinsics, pose, size=size, max_depth=max_depth)
        return [decode_cell_keys(pc.frame_cells(b)[0]) for b in range(pc.shape[0])]


@functools.lru_cache(maxsize=32)
def _map_pixels(image_size: Tuple[int, int], sizes: Tuple[Tuple[int, int], ...], device) -> Tuple[Tensor, ...]:
    """The pixels of the maps ``sizes`` of an ``image_size`` image, concatenated (each map row-major): each pixel's
    map (int64), column u and row v (float64), and the image pixel :func:`sample_depth_nearest` samples for it."""
    H, W = image_size
    level, u, v, source = [], [], [], []
    for l, (h, w) in enumerate(sizes):
        vv, uu = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
        level.append(torch.full((h * w,), l, dtype=torch.int64, device=device))
        u.append(uu.reshape(-1).to(torch.float64))
        v.append(vv.reshape(-1).to(torch.float64))
        rows, cols = nearest_source_index(h, H, device), nearest_source_index(w, W, device)
        source.append((rows[:, None] * W + cols[None, :]).reshape(-1))
    return tuple(torch.cat(x) for x in (level, u, v, source))


@functools.lru_cache(maxsize=32)
def _rescaling(image_size: Tuple[int, int], sizes: Tuple[Tuple[int, int], ...], device) -> Tuple[Tensor, Tensor]:
    """:func:`rescale_intrinsics`'s arithmetic as ``(K + shift) * scale - shift`` for the maps ``sizes`` of an
    ``image_size`` image and the image itself (last): ``shift`` (3, 3) 0.5 at the principal point's entries, ``scale``
    (maps + 1, 1, 3, 3) float64, ``sx`` on the first row, ``sy`` on the second's last two entries, else 1."""
    H, W = image_size
    shift = torch.zeros(3, 3, dtype=torch.float64)
    shift[0, 2] = shift[1, 2] = 0.5
    scale = torch.ones(len(sizes) + 1, 1, 3, 3, dtype=torch.float64)
    for l, (h, w) in enumerate(sizes):
        scale[l, 0, 0, :] = w / W
        scale[l, 0, 1, 1:] = h / H
    return shift.to(device), scale.to(device)


@functools.lru_cache(maxsize=32)
def _ground_index(axes: Tuple[int, int], device) -> Tensor:
    return torch.tensor(axes, dtype=torch.int64).to(device)


@functools.lru_cache(maxsize=32)
def _pixel_ranges(h: int, w: int, device) -> Tuple[Tensor, Tensor]:
    """Pixel columns (w,) and rows (h,) as float64."""
    return (torch.arange(w, dtype=torch.float64).to(device), torch.arange(h, dtype=torch.float64).to(device))


class _Frame(NamedTuple):
    dtype: torch.dtype
    K: Tensor  # (B, 3, 3) float64
    pose: Tensor  # (B, 4, 4) float64
    limit: Tensor  # (B, 1, 1): the depth limit, -1 for a frame without a finite pose and intrinsics
    bounded: bool
    max_depth: Optional[float]


_WINDOW_LIMIT = 1 << 21  # largest dense per-frame cell window (bins) before falling back to torch.unique


class PixelCells:
    """Per-pixel cell coordinates of a batch of (feature) maps, as produced by :meth:`GroundGrid.pixel_cell_coords`.

    Attributes: ``ci``, ``cj`` (B, h, w) floored cell coordinates along the two ground axes (float; meaningless
    where not valid) and ``valid`` (B, h, w) bool.
    """

    def __init__(self, ci, cj, valid, rays, origin, max_depth, depth, grid, corners=None):
        self.ci, self.cj, self.valid = ci, cj, valid
        self._rays, self._origin, self._max_depth, self._depth, self.grid = rays, origin, max_depth, depth, grid
        h, w = valid.shape[-2:]
        self._corners = (0.0, w - 1.0, 0.0, h - 1.0) if corners is None else corners  # u0, u1, v0, v1 of `rays`
        self._bounds = None

    @property
    def shape(self):
        return self.valid.shape

    def keys(self, missing: int = 0) -> Tensor:
        """(B, h, w) int64 cell keys, ``missing`` where invalid (:func:`cell_keys`' integers, summed in another
        order: the same). An invalid pixel's coordinates may be anything (NaN too): its key is replaced."""
        keys = self.ci.to(torch.int64).mul_(_KEY_SHIFT).add_(self.cj.to(torch.int64)).add_(
            KEY_OFFSET * _KEY_SHIFT + KEY_OFFSET)
        return torch.where(self.valid, keys, missing)

    def _window_bounds(self) -> Tensor:
        """(B, 2, 2) int64 on CPU: inclusive [lo, hi] cell range per ground axis containing every valid pixel.

        Analytic: a pixel's cell coordinate is ``origin + d * ray(u, v)`` with ``0 < d <= max_depth`` and ``ray``
        linear in (u, v), so its extremes are at the image corners (one small device->host copy, no reduction
        over pixels unless ``max_depth`` is unbounded)."""
        if self._bounds is None:
            B = self.valid.shape[0]
            if self._max_depth is not None and math.isfinite(self._max_depth):
                dmax = torch.full((B,), float(self._max_depth), dtype=torch.float64)
            else:
                dmax = torch.where(self.valid, self._depth, torch.zeros_like(self._depth)).flatten(1).amax(1)
                dmax = dmax.to(torch.float64).cpu()
            # one device-to-host copy for the frame's rays and camera position
            B = self._rays.shape[0]
            host = torch.cat([self._rays.reshape(B, -1), self._origin.to(self._rays.dtype)], dim=1).cpu()
            rays, origin = host[:, :6].reshape(B, 2, 3), host[:, 6:]
            u0, u1, v0, v1 = self._corners
            cu = torch.tensor([u0, u1, u0, u1], dtype=torch.float64)
            cv = torch.tensor([v0, v0, v1, v1], dtype=torch.float64)
            corner = rays[..., 0:1] * cu + rays[..., 1:2] * cv + rays[..., 2:3]  # (B,2,4)
            lo = origin + dmax[:, None] * corner.amin(-1).clamp(max=0)
            hi = origin + dmax[:, None] * corner.amax(-1).clamp(min=0)
            lim = float(MAX_CELL_COORD)
            lo = torch.floor(lo).clamp(-lim, lim - 1) - 1
            hi = torch.floor(hi).clamp(-lim, lim - 1) + 1
            self._bounds = torch.stack([lo, hi], dim=-1).to(torch.int64)
        return self._bounds

    def frame_cells(self, b: int) -> Tuple[Tensor, Tensor]:
        """Cells seen by batch element ``b``: ``(keys, inverse)`` -- the sorted unique int64 keys (Nc,) of the
        cells of its valid pixels, and for every pixel (h*w,) its index into ``keys`` (-1 where invalid)."""
        fc = self.frame_slots(b)
        return fc.keys, fc.index()

    def frame_slots(self, b: int, also: Sequence[Tensor] = ()) -> "FrameCells":
        """Cells seen by batch element ``b`` as a :class:`FrameCells`: the sorted unique keys and every pixel's slot.

        Bins pixels into a dense window of cells bounded by the depth range (O(pixels), no sort): a pixel's slot is
        its cell's position in the window. Falls back to :func:`torch.unique` when that window would be huge
        (unbounded depth); the slots are then the cells' indices. ``also``: device scalars (integers) read on the
        host with the number of cells, in one copy; their values are the result's ``also``."""
        valid = self.valid[b].reshape(-1)
        dev = valid.device
        (lo_i, hi_i), (lo_j, hi_j) = self._window_bounds()[b].tolist()
        span_i, span_j = hi_i - lo_i + 1, hi_j - lo_j + 1
        window = span_i * span_j
        if window > _WINDOW_LIMIT:
            keys = self.keys()[b].reshape(-1)
            uniq, inv = torch.unique(keys[valid], sorted=True, return_inverse=True)
            slot = torch.full_like(keys, uniq.numel(), dtype=torch.int32)
            slot[valid] = inv.to(torch.int32)
            out = FrameCells(uniq, slot, torch.arange(uniq.numel(), device=dev))
            out.also = [int(x) for x in torch.stack(list(also)).tolist()] if also else []
            return out
        ci, cj = self.ci[b].reshape(-1), self.cj[b].reshape(-1)
        # slot (i - lo_i) * span_j + (j - lo_j): the cell coordinates are integral floats, so the products and sums
        # are exact while they stay below 2^24 (float32); far from the world origin the offsets go first
        reach = max(abs(lo_i), abs(hi_i)) * span_j + max(abs(lo_j), abs(hi_j))
        exact = 2 ** (53 if ci.dtype == torch.float64 else 24)
        if reach < exact:
            slot = torch.add(cj, ci, alpha=span_j).to(torch.int32)
            offset = lo_i * span_j + lo_j
        else:
            slot = torch.add(cj - lo_j, ci - lo_i, alpha=span_j).to(torch.int32)
            offset = 0
        # pixels without a return (any value so far) -> slot `window`: (slot - offset - window) * valid + window
        slot.sub_(offset + window).mul_(valid).add_(window)
        present = counts_of(slot, window + 1)[:window] > 0
        # the frame's cells in slot order: the number of cells read on the host (it sizes the cell tables), then
        # each present slot's rank by a cumulative sum
        counts = torch.stack([present.sum(), *also]).tolist()  # one copy: the cells and `also`
        n_cells = int(counts[0])
        ids = positions_of(present, n_cells)
        i = torch.div(ids, span_j, rounding_mode="floor") + lo_i
        j = ids - (i - lo_i) * span_j + lo_j
        out = FrameCells((i + KEY_OFFSET) * _KEY_SHIFT + (j + KEY_OFFSET), slot, ids, window)
        out.also = [int(x) for x in counts[1:]]
        return out


def positions_of(mask: Tensor, count: int) -> Tensor:
    """The indices of the ``count`` True entries of ``mask`` (1-D bool), in order: ``mask.nonzero()`` without a host
    read (``count`` is known): each True entry's rank + 1 by a cumulative sum, each False entry 0, scattered (slot 0,
    the False entries' dump, dropped)."""
    slot = torch.cumsum(mask, 0).mul_(mask)
    every = torch.arange(mask.shape[0], device=mask.device)
    return every.new_empty(count + 1).index_copy_(0, slot, every)[1:]


def counts_of(index: Tensor, size: int, weights: Optional[Tensor] = None) -> Tensor:
    """``torch.bincount(index, minlength=size)`` for ``index`` (1-D, int32 or int64) in ``[0, size)``, with the size
    known on the host: int64 sums by ``index_add_`` (CUDA's bincount reads its input's extremes on the host). With
    ``weights`` (bool or integer, like ``index``), their sums."""
    if weights is None:
        weights = torch.ones((), dtype=torch.int64, device=index.device).expand(index.shape[0])
    return torch.zeros(size, dtype=torch.int64, device=index.device).index_add_(0, index, weights.to(torch.int64))


class FrameCells:
    """The cells one frame sees (:meth:`PixelCells.frame_slots`).

    Attributes:
        keys: (Nc,) int64 sorted unique cell keys of the frame's valid pixels.
        slot: (h*w,) int32 each pixel's slot in ``[0, n_slots)``, ``n_slots`` for a pixel without a return.
        cell_slot: (Nc,) int64 increasing, the slot of each cell of ``keys`` (slots without a cell hold no pixel).
        n_slots: number of slots (``Nc`` when the slots are the cells' indices).
    """

    def __init__(self, keys: Tensor, slot: Tensor, cell_slot: Tensor, n_slots: Optional[int] = None):
        self.keys, self.slot, self.cell_slot = keys, slot, cell_slot
        self.also: list = []  # the values of frame_slots' `also`
        self.n_slots = int(keys.numel()) if n_slots is None else int(n_slots)

    def index(self, missing: int = -1, dtype: torch.dtype = torch.int64) -> Tensor:
        """(h*w,) each pixel's index into ``keys``, ``missing`` for a pixel without a return."""
        lut = torch.full((self.n_slots + 1,), missing, dtype=dtype, device=self.keys.device)
        lut[self.cell_slot] = torch.arange(self.keys.numel(), dtype=dtype, device=self.keys.device)
        return lut.index_select(0, self.slot)  # index_select: several times faster on CPU than lut[slot]


# ----------------------------------------------------------------------------------------------------------------
# Pose conventions
# ----------------------------------------------------------------------------------------------------------------

Number = Union[float, Tensor]


def pose_from_xyz_theta(x: Number, y: Number, z: Number, theta: Number, dtype=torch.float32, device=None) -> Tensor:
    """The paper's robot pose ``Q = {x, y, z, theta}`` -> 4x4 camera-to-world (z-up world, OpenCV camera).

    The camera sits at ``(x, y, z)`` and looks horizontally along heading ``theta`` (radians, counter-clockwise
    from world +x about world +z): optical axis ``(cos t, sin t, 0)``, image down = world ``-z``, image right =
    ``(sin t, -cos t, 0)``.  Scalars give (4, 4); tensors of shape (B,) give (B, 4, 4).
    """
    vals = [torch.as_tensor(a, dtype=dtype, device=device) for a in (x, y, z, theta)]
    x, y, z, theta = torch.broadcast_tensors(*vals)
    c, s = torch.cos(theta), torch.sin(theta)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    # columns: camera x (right), camera y (down), camera z (forward), expressed in the world frame
    R = torch.stack(
        [
            torch.stack([s, zero, c], dim=-1),
            torch.stack([-c, zero, s], dim=-1),
            torch.stack([zero, -one, zero], dim=-1),
        ],
        dim=-2,
    )
    T = torch.zeros(c.shape + (4, 4), dtype=dtype, device=device)
    T[..., :3, :3] = R
    T[..., 0, 3] = x
    T[..., 1, 3] = y
    T[..., 2, 3] = z
    T[..., 3, 3] = 1.0
    return T


def rotation_about_axis(axis: int, angle: Tensor) -> Tensor:
    """(..., 3, 3) rotations by ``angle`` (radians, counter-clockwise looking down the axis) about world axis
    ``axis`` (0, 1, 2 = x, y, z)."""
    c, s = torch.cos(angle), torch.sin(angle)
    R = torch.zeros(angle.shape + (3, 3), dtype=angle.dtype, device=angle.device)
    i, j = [a for a in range(3) if a != axis]
    if axis == 1:  # right-handed order of the other two axes: (z, x) about y
        i, j = j, i
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    R[..., j, j] = c
    return R


def perturb_depth_and_pose(
    depth: Tensor,
    pose: Tensor,
    depth_std: float = 0.0,
    position_std: float = 0.0,
    heading_std: float = 0.0,
    up_axis: str = "z",
    generator: Optional[torch.Generator] = None,
) -> Tuple[Tensor, Tensor]:
    """The sensor noise of the paper's robustness experiment (Section V, Fig. "noise"): Gaussian noise on the depth
    and on the position and heading used for the geometric projection.

    * depth (B, H, W): ``depth_std`` m of independent noise per pixel with a return (depth > 0, finite); a pixel
      without a return keeps none, and one the noise makes <= 0 loses its return (0);
    * pose (B, 4, 4), camera-to-world: per frame, ``position_std`` m of noise on each of the two ground-plane axes
      of the camera position (the robot's position; its height is the mounting's), and the camera turned by
      ``heading_std`` rad of noise about the world up axis through its own centre (the robot's heading).

    The paper's sigma: 0.1 m, 0.1 m, 0.01 rad. Noise is drawn on the CPU from ``generator`` (reproducible under its
    seed) and moved to the inputs' device. Returns new tensors; the inputs are not changed.
    """
    if depth.dim() != 3 or pose.dim() != 3 or pose.shape[-2:] != (4, 4) or pose.shape[0] != depth.shape[0]:
        raise ValueError(f"expected depth (B, H, W) and pose (B, 4, 4), got {tuple(depth.shape)} and "
                         f"{tuple(pose.shape)}")
    for name, value in (("depth_std", depth_std), ("position_std", position_std), ("heading_std", heading_std)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    B = depth.shape[0]
    if depth_std > 0:
        noise = torch.randn(depth.shape, generator=generator, dtype=torch.float32).to(depth)
        has_return = torch.isfinite(depth) & (depth > 0)
        noisy = depth + depth_std * noise
        depth = torch.where(has_return, noisy.clamp(min=0.0), depth)
    if position_std > 0 or heading_std > 0:
        up, _, ground = parse_up_axis(up_axis)
        shift = torch.randn(B, 2, generator=generator, dtype=torch.float64) * position_std
        turn = torch.randn(B, generator=generator, dtype=torch.float64) * heading_std
        pose = pose.clone()
        R = rotation_about_axis(up, turn).to(pose)
        pose[:, :3, :3] = R @ pose[:, :3, :3]
        pose[:, ground[0], 3] += shift[:, 0].to(pose)
        pose[:, ground[1], 3] += shift[:, 1].to(pose)
    return depth, pose


def quaternion_xyzw_to_matrix(q: Tensor) -> Tensor:
    """Unit quaternion(s) (..., 4) in (x, y, z, w) order -> rotation matrices (..., 3, 3) (normalised first)."""
    q = torch.as_tensor(q)
    if not q.is_floating_point():
        q = q.to(torch.float32)
    q = q / q.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], dim=-1),
            torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], dim=-1),
            torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], dim=-1),
        ],
        dim=-2,
    )


# Habitat world (y up) -> our world (z up): (x, y, z)_hab -> (x, -z, y).  A proper rotation (det = +1).
HABITAT_WORLD_TO_Z_UP = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# OpenCV camera axes -> OpenGL / Habitat camera axes (x right, y up, looks along -z): flip y and z (its own inverse).
OPENGL_TO_OPENCV_CAMERA = torch.diag(torch.tensor([1.0, -1.0, -1.0]))


def habitat_to_opencv_pose(position: Tensor, rotation_xyzw: Tensor, z_up: bool = True) -> Tensor:
    """Habitat sensor state -> our 4x4 camera-to-world pose.

    Habitat: the camera looks along its -z axis with +y up and +x right; the world is y-up; ``position`` (..., 3)
    and ``rotation_xyzw`` (..., 4) give the camera-to-world transform of that camera.  We return
    ``C @ T_habitat @ diag(1, -1, -1, 1)``: the right factor turns our OpenCV camera axes into Habitat's, and
    ``C`` (:data:`HABITAT_WORLD_TO_Z_UP`, applied when ``z_up``) maps the y-up world to a z-up world
    ``(x, y, z) -> (x, -z, y)``.  With ``z_up=False`` the Habitat (y-up) world is kept; use ``up_axis="y"`` then.
    """
    position = torch.as_tensor(position)
    if not position.is_floating_point():
        position = position.to(torch.float32)
    dtype = position.dtype
    R = quaternion_xyzw_to_matrix(torch.as_tensor(rotation_xyzw, dtype=dtype, device=position.device))
    flip = OPENGL_TO_OPENCV_CAMERA.to(dtype=dtype, device=position.device)
    R = R @ flip
    p = position
    if z_up:
        C = HABITAT_WORLD_TO_Z_UP.to(dtype=dtype, device=position.device)
        R = C @ R
        p = p @ C.transpose(0, 1)
    T = torch.zeros(R.shape[:-2] + (4, 4), dtype=dtype, device=position.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T
