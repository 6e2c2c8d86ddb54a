"""The memory's index of the ground-plane grid, in plain PyTorch (no Detectron2 import): the cells' int64 keys, the
grid (:class:`GroundGrid`), the cells of every pixel of a batch of maps (:class:`PixelCells`) and of one frame
(:class:`FrameCells`), and counters that know their sizes on the host.

* **Grid**: square cells of side ``cell_size`` metres; a ground-plane point ``(a, b)`` lies in cell
  ``(floor(a / cell_size), floor(b / cell_size))``.  Each cell has a stable int64 *key*
  (see :func:`cell_keys`); keys sort lexicographically by cell coordinates.  Frames with a non-finite pose or
  intrinsics, and pixels whose ground position is not finite or out of the key range, have no return.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional, Sequence, Tuple

import torch
from torch import Tensor

from ..geometry import nearest_source_index, parse_up_axis, sample_depth_nearest, scale_intrinsics
from . import defaults

__all__ = [
    "GroundGrid",
    "PixelCells",
    "FrameCells",
    "cell_keys",
    "decode_cell_keys",
    "positions_of",
    "counts_of",
    "CameraConstants",
    "coordinate_dtype",
    "to_device_together",
    "KEY_OFFSET",
    "MAX_CELL_COORD",
]

# Cell coordinates must satisfy |i|, |j| < MAX_CELL_COORD (2^30 cells = 214,748 km at 0.2 m).
KEY_OFFSET = 1 << 30
MAX_CELL_COORD = 1 << 30
_KEY_SHIFT = 1 << 31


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

    cell_size: float = defaults.CELL_SIZE
    up_axis: str = defaults.UP_AXIS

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
        camera: Optional["CameraConstants"] = None,
    ) -> "PixelCells":
        """Like :meth:`pixel_cells` but returns a :class:`PixelCells` (float cell coordinates + validity), from
        which keys and per-frame cell sets are derived without recomputing the geometry.

        Only the two ground-plane coordinates are computed, in float32 (float64 when ``depth`` is float64):
        ``floor((t + d * (R K^-1 [u v 1])) / cell_size)``.  float32 resolves cells exactly up to 2^24 cells
        (3,355 km at 0.2 m) from the world origin; coordinates are clamped to the key range (+-2^30 cells).

        ``intrinsics`` and ``pose`` may be on the host while ``depth`` is on a GPU: what is derived from them is
        computed there and copied to the depth's device at once. ``camera``: those constants already made for this
        map (:meth:`camera_constants`); used where they match, else made here.
        """
        if depth.dim() == 2:
            depth, intrinsics, pose = depth[None], intrinsics[None], pose[None]
        H, W = depth.shape[-2:]
        h, w = (H, W) if size is None else (int(size[0]), int(size[1]))
        dtype = coordinate_dtype(depth)
        camera = self._camera_for(camera, intrinsics, pose, (H, W), max_depth, dtype, depth.device,
                                  size=(h, w)).to(depth.device)
        d = sample_depth_nearest(depth, (h, w)).to(dtype)
        ray_maps = camera.row[..., None] + camera.col[..., None, :]  # (B, 2, h, w): a u + b v + c, an outer sum
        return self._cell_coords(camera, d, ray_maps, (w, h))

    def feature_cell_coords(
        self,
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        max_depth: Optional[float] = None,
        camera: Optional["CameraConstants"] = None,
    ) -> "PixelCells":
        """The pixels of several maps of one image (the levels of a feature pyramid) as one :class:`PixelCells` of
        shape (B, 1, sum h w): each map's pixels row-major, the maps in the order of ``sizes``.

        Every pixel's cell and validity are those :meth:`pixel_cell_coords` gives it at its map's size (the same
        operations, element by element); the maps share one pass over their pixels and one frame window.
        ``intrinsics``, ``pose`` and ``camera`` as :meth:`pixel_cell_coords` takes them."""
        B, H, W = depth.shape
        sizes = tuple((int(h), int(w)) for h, w in sizes)
        dtype = coordinate_dtype(depth)
        camera = self._camera_for(camera, intrinsics, pose, (H, W), max_depth, dtype, depth.device,
                                  sizes=sizes).to(depth.device)
        level, u, v, source = _map_pixels((H, W), sizes, depth.device)
        d = depth.reshape(B, -1).index_select(1, source).to(dtype)[:, None, :]  # sample_depth_nearest's pixels
        # as the single map's rays, pixel by pixel: (a u).to(dtype) + (b v + c).to(dtype), a, b, c of its map; both
        # axes at once
        per_pixel = camera.map_rays.permute(1, 2, 3, 0).index_select(3, level)  # (B, 2, 3, P)
        ray_maps = ((per_pixel[:, :, 1] * v).add_(per_pixel[:, :, 2]).to(dtype)
                    + (per_pixel[:, :, 0] * u).to(dtype))  # (B, 2, P)
        # the window: every map's pixel centres lie in the image's extent [-0.5, W - 0.5] x [-0.5, H - 0.5]
        return self._cell_coords(camera, d, ray_maps[:, :, None, :], (W, H), first=-0.5)

    # ---------------------------------------------------------------------------------------------- constants
    def camera_constants(
        self,
        intrinsics: Tensor,
        pose: Tensor,
        image_size: Sequence[int],
        max_depth: Optional[float] = None,
        dtype: torch.dtype = torch.float32,
        size: Optional[Sequence[int]] = None,
        sizes: Optional[Sequence[Sequence[int]]] = None,
    ) -> "CameraConstants":
        """What the pixel-to-cell maps of a batch of frames take from its ``intrinsics`` (B, 3, 3) and ``pose``
        (B, 4, 4) for a depth image of ``image_size`` (H, W): one map of ``size`` (:meth:`pixel_cell_coords`) or
        the maps ``sizes`` (:meth:`feature_cell_coords`); ``dtype``: the coordinates' (the depth's float32, or
        float64). Computed on the device of ``intrinsics`` and ``pose``: the host, where a camera's numbers
        arrive, costs a GPU nothing but their copy."""
        H, W = int(image_size[0]), int(image_size[1])
        frame = self._frame(dtype, intrinsics, pose, max_depth)
        axes = _ground_index(self.ground_axes, frame.pose.device)
        origin = frame.pose[:, :, 3].index_select(1, axes) / self.cell_size  # (B, 2) camera position in cells
        common = dict(image_size=(H, W), dtype=dtype, bounded=frame.bounded, max_depth=frame.max_depth,
                      limit=frame.limit, origin=origin, origin_cast=origin.to(dtype))
        if sizes is None:
            h, w = (H, W) if size is None else (int(size[0]), int(size[1]))
            rays, ok = self._rays(frame, (H, W), (h, w))
            u, v = _pixel_ranges(h, w, rays.device)
            col = (rays[:, :, 0, None] * u).to(dtype)  # (B, 2, w)
            row = (rays[:, :, 1, None] * v).add_(rays[:, :, 2, None]).to(dtype)  # (B, 2, h)
            return CameraConstants(size=(h, w), sizes=None, ok=ok, row=row, col=col, map_rays=None, rays=rays,
                                   **common)
        sizes = tuple((int(h), int(w)) for h, w in sizes)
        # every map's rays at once (and the image's own, last, which bounds the window): rescale_intrinsics's
        # (K + shift) * scale - shift, element by element, with its constants per map
        shift, scale = _rescaling((H, W), sizes, frame.K.device)
        K = ((frame.K + shift) * scale).sub_(shift)  # (maps + 1, B, 3, 3)
        inverse, info = torch.linalg.inv_ex(K)  # no error check: that would read `info` on the host
        rays = (frame.pose[:, :3, :3] @ inverse).index_select(-2, _ground_index(self.ground_axes, K.device))
        rays = rays / self.cell_size
        return CameraConstants(size=None, sizes=sizes, ok=(info == 0).all(dim=0), row=None, col=None,
                               map_rays=rays[:-1], rays=rays[-1], **common)

    def _camera_for(self, camera, intrinsics, pose, image_size, max_depth, dtype, device, size=None, sizes=None):
        """``camera`` where it was made for this map, else :meth:`camera_constants` made now, on the device of
        ``intrinsics`` and ``pose``: placed when that is ``device`` (the depth's), else to be copied there."""
        if camera is not None and camera.matches(image_size, max_depth, dtype, size=size, sizes=sizes):
            return camera
        made = self.camera_constants(intrinsics, pose, image_size, max_depth, dtype, size=size, sizes=sizes)
        made.placed = intrinsics.device == device and pose.device == device
        return made

    # ---------------------------------------------------------------------------------------------- pieces
    def _frame(self, dtype: torch.dtype, intrinsics: Tensor, pose: Tensor, max_depth: Optional[float]) -> "_Frame":
        """The frame's intrinsics and pose in float64 (identity where not finite) and its depth limit (``dtype``)."""
        K, pose = intrinsics.to(torch.float64), pose.to(torch.float64)
        # a frame whose pose or intrinsics are not finite has no usable return at all: its depth limit is below 0
        frame_ok = torch.isfinite(pose).flatten(1).all(dim=1) & torch.isfinite(K).flatten(1).all(dim=1)
        bounded = max_depth is not None and math.isfinite(max_depth)
        limit = torch.where(frame_ok, float(max_depth) if bounded else math.inf, -1.0).to(dtype)[:, None, None]
        eye = torch.zeros_like(pose[0]).fill_diagonal_(1.0)  # made from the pose: where it is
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

    def _cell_coords(self, camera: "CameraConstants", d: Tensor, ray_maps: Tensor, extent, first: float = 0.0):
        """:class:`PixelCells` of depths ``d`` (B, h, w) along ``ray_maps`` (B, 2, h, w; consumed: the coordinates
        are computed in it). ``camera``'s rays at pixels ``first .. extent - 1 - first`` bound the frame window; the
        frames whose intrinsics are not invertible (``camera.ok`` false) have no return."""
        # 0 < d <= max_depth (or d < inf when unbounded): also rejects NaN and +-inf
        valid = (d > 0) & ((d <= camera.limit) if camera.bounded else (d < camera.limit))
        valid &= camera.ok[:, None, None]
        # in place: no second buffer
        x = torch.addcmul(camera.origin_cast[:, :, None, None], ray_maps, d[:, None], out=ray_maps)
        x.floor_().clamp_(-MAX_CELL_COORD, MAX_CELL_COORD - 1)
        return PixelCells(x[:, 0], x[:, 1], valid, camera.rays, camera.origin, camera.max_depth, d, self,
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


def _per_device(build):
    """``build(*args)`` (host tensors, a few numbers) for a device: made afresh on the host (a copy there would
    cost more than making them), and made once and kept on a GPU."""
    @functools.lru_cache(maxsize=32)
    def cached(args, device):
        out = build(*args)
        return tuple(t.to(device) for t in out) if isinstance(out, tuple) else out.to(device)

    @functools.wraps(build)
    def made(*args):
        *args, device = args
        device = torch.device(device)
        return build(*args) if device.type == "cpu" else cached(tuple(args), device)

    return made


@_per_device
def _rescaling(image_size: Tuple[int, int], sizes: Tuple[Tuple[int, int], ...]) -> Tuple[Tensor, Tensor]:
    """:func:`rescale_intrinsics`'s arithmetic as ``(K + shift) * scale - shift`` for the maps ``sizes`` of an
    ``image_size`` image and the image itself (last): ``shift`` (3, 3) 0.5 at the principal point's entries, ``scale``
    (maps + 1, 1, 3, 3) float64, ``sx`` on the first row, ``sy`` on the second's last two entries, else 1."""
    H, W = image_size
    shift = torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]], dtype=torch.float64)
    rows = [[[w / W] * 3, [1.0, h / H, h / H], [1.0] * 3] for h, w in sizes] + [[[1.0] * 3] * 3]
    return shift, torch.tensor(rows, dtype=torch.float64)[:, None]


@_per_device
def _ground_index(axes: Tuple[int, int]) -> Tensor:
    return torch.tensor(axes, dtype=torch.int64)


@_per_device
def _pixel_ranges(h: int, w: int) -> Tuple[Tensor, Tensor]:
    """Pixel columns (w,) and rows (h,) as float64."""
    return torch.arange(w, dtype=torch.float64), torch.arange(h, dtype=torch.float64)


def coordinate_dtype(depth: Tensor) -> torch.dtype:
    """The cell coordinates' dtype for ``depth``: float64 for float64 depth, else float32."""
    return torch.float64 if depth.dtype == torch.float64 else torch.float32


class CameraConstants:
    """What the pixel-to-cell maps of one batch of frames take from its intrinsics and poses (a few numbers a
    frame), for one depth image size and one map (``size``) or set of maps (``sizes``):
    :meth:`GroundGrid.camera_constants` makes them.

    On the device the pixels are computed on: ``limit`` (B, 1, 1) the depth limit (below 0 for a frame without a
    finite pose and intrinsics), ``ok`` (B,) the frames whose intrinsics are invertible, ``origin_cast`` (B, 2)
    the camera's position in cells in the coordinates' dtype, and the rays: ``row`` (B, 2, h) and ``col``
    (B, 2, w), whose outer sum is a map's ``a u + b v + c`` (one map), or ``map_rays`` (maps, B, 2, 3) float64
    (several). Where they were made (the host): ``rays`` (B, 2, 3) of the whole image and ``origin`` (B, 2)
    float64, which bound the frame's window of cells (:class:`PixelCells`) without reading the device."""

    _ON_DEVICE = ("limit", "ok", "origin_cast", "row", "col", "map_rays")

    def __init__(self, image_size, size, sizes, dtype, bounded, max_depth, limit, ok, origin, origin_cast, row, col,
                 map_rays, rays):
        self.image_size, self.size, self.sizes = tuple(image_size), size, sizes
        self.dtype, self.bounded, self.max_depth = dtype, bounded, max_depth
        self.limit, self.ok, self.origin_cast, self.row, self.col, self.map_rays = (limit, ok, origin_cast, row,
                                                                                      col, map_rays)
        self.rays, self.origin = rays, origin
        # on the device the pixels are computed on: made there, or moved there (:meth:`to`); made constants are the
        # host's, to be copied, until their maker says otherwise
        self.placed = False

    def matches(self, image_size, max_depth, dtype, size=None, sizes=None) -> bool:
        """Whether these constants are the ones of that map (or maps) of an ``image_size`` depth image."""
        return (self.image_size == tuple(int(x) for x in image_size) and self.dtype == dtype
                and self.max_depth == max_depth and self.sizes == (None if sizes is None else tuple(sizes))
                and self.size == (None if size is None else tuple(size)))

    def device_tensors(self) -> list:
        """The tensors the pixels' computation takes, in :attr:`_ON_DEVICE` order (absent ones left out)."""
        return [t for t in (getattr(self, name) for name in self._ON_DEVICE) if t is not None]

    def with_device_tensors(self, tensors: Sequence[Tensor]) -> "CameraConstants":
        """A copy whose :meth:`device_tensors` are ``tensors`` (the same, moved to the device the pixels are
        computed on: the copy is placed there), the host's part shared."""
        out = CameraConstants.__new__(CameraConstants)
        out.__dict__.update(self.__dict__)
        values = iter(tensors)
        for name in self._ON_DEVICE:
            if getattr(self, name) is not None:
                setattr(out, name, next(values))
        out.placed = True
        return out

    def to(self, device) -> "CameraConstants":
        """On ``device``: itself where it is placed there already (made there, or moved), else a copy moved in one
        copy (:func:`to_device_together`)."""
        tensors = self.device_tensors()
        if self.placed and all(t.device == torch.device(device) for t in tensors):
            return self
        return self.with_device_tensors(to_device_together(tensors, device))


def to_device_together(tensors: Sequence[Tensor], device) -> list:
    """``[t.to(device) for t in tensors]`` in one host-to-device copy: their bytes packed into one buffer (each at a
    multiple of 8 bytes), the buffer copied, and each tensor a view of the copy, contiguous, with its dtype and
    shape. Tensors already on a GPU ``device`` stay as they are; host tensors are packed and copied also when
    ``device`` is the CPU (one memory copy there, the upload a GPU would make)."""
    device = torch.device(device)
    moving = [i for i, t in enumerate(tensors) if t.device != device or t.device.type == "cpu"]
    out = list(tensors)
    if not moving:
        return out
    spans, total = [], 0
    for i in moving:
        n = tensors[i].numel() * tensors[i].element_size()
        spans.append((total, n))
        total += -(-n // 8) * 8
    buffer = torch.empty(total, dtype=torch.uint8)
    for i, (start, n) in zip(moving, spans):
        buffer[start:start + n] = tensors[i].contiguous().reshape(-1).view(torch.uint8)
    copied = buffer.to(device)
    for i, (start, n) in zip(moving, spans):
        t = tensors[i]
        out[i] = copied[start:start + n].view(t.dtype).view(t.shape)
    return out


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
