"""``ImplicitObjectMemory``: the paper's implicit object memory (Section IV, Eq. 4-9)."""
from __future__ import annotations

import math
from typing import List, Optional, Sequence

import torch
from torch import Tensor

from . import box_write as box_write_module
from . import defaults
from .base import SpatialMemory
from .box_write import DenseBoxSpans, box_cell_counts
from .grid import CameraConstants, positions_of
from .observations import ObjectObservations, object_pixel_weights, one_per_box_mask
from .state import MemoryState

__all__ = ["ImplicitObjectMemory"]



class ImplicitObjectMemory(SpatialMemory):
    """Ground-plane memory of object features: ``M`` (cells x d2) and view counts ``V`` (cells).

    **Write** (Eq. 4-7), once per frame, for each batch element:

    1. keep detections with ``score > score_thresh`` (tau_s, strict) whose feature and score are finite, each box
       once: a box kept for several classes is written as its best-scoring detection (:func:`one_per_box`), so
       that its pixels do not weigh double in their cells' averages;
    2. each kept object's pixels -- its mask, or for box-only detections the box pixels within
       ``depth_tolerance`` m of the object's median depth -- that have valid depth are back-projected (Eq. 5) and
       dropped into ground cells;
    3. ``F``: per cell, the average over all object pixels landing in it in this frame of their object's feature
       (pixel-weighted: an object covering 3 pixels of a cell weighs 3x one covering 1 pixel); ``M += F``;
    4. ``V += 1`` for every cell hit by at least one valid-depth pixel of the frame, objects or not (and their
       ``last_seen`` set to the frame: :meth:`MemoryState.observe`).

    Writes use the full depth-image resolution. Box-only detections are counted per (object, cell) on CPU without an
    (objects x pixels) pass (:func:`detic_memory.memory.box_write.box_cell_counts`), elsewhere by such passes, a
    chunk of boxes each, with a fixed number of kernels and no host read of their own
    (:class:`~detic_memory.memory.box_write.DenseBoxSpans`); the same counts exactly either way (``box_write``
    chooses: :func:`~detic_memory.memory.box_write.algorithm`).

    **Read** (Eq. 8-9), for each requested feature-map size ``(h, w)``: depth is sampled at the feature pixels
    (nearest image pixel to the feature pixel centre, :func:`detic_memory.geometry.sample_depth_nearest`), the
    intrinsics are scaled to ``(h, w)`` (:func:`detic_memory.geometry.scale_intrinsics`), and each valid pixel
    gets ``|M| = M / V`` of its cell.  Pixels with invalid depth, unseen cells and cells where no object was ever
    written read zeros.  Returns one ``(B, out_dim, h, w)`` tensor per size.

    Args:
        feature_dim: d2, the object-feature size (512 for DETIC).
        score_thresh: tau_s (0.3).
        depth_tolerance: metres, for box-only detections.
        normalize_features: L2-normalise object features before writing (off: the paper writes z_o as is).
        box_write: the box write's algorithm, ``"auto"``, ``"grid"`` or ``"dense"``
            (:func:`~detic_memory.memory.box_write.algorithm`).
        box_write_max_mib: the dense box write's working memory at most, MiB: it takes the boxes in chunks that fit
            (:func:`~detic_memory.memory.box_write.dense_chunk`).
        cell_size, up_axis, max_depth, max_cells, on_full, evict_fraction: see :class:`SpatialMemory`.
    """

    kind = "implicit_object"

    def __init__(
        self,
        feature_dim: int = 512,
        cell_size: float = defaults.CELL_SIZE,
        up_axis: str = defaults.UP_AXIS,
        score_thresh: float = defaults.SCORE_THRESH,
        max_depth: Optional[float] = defaults.MAX_DEPTH,
        max_cells: int = defaults.MAX_CELLS,
        depth_tolerance: float = defaults.DEPTH_TOLERANCE,
        normalize_features: bool = False,
        on_full: str = defaults.ON_FULL,
        evict_fraction: float = defaults.EVICT_FRACTION,
        box_write: str = defaults.BOX_WRITE,
        box_write_max_mib: float = defaults.BOX_WRITE_MAX_MIB,
    ):
        box_write_module.algorithm("cpu", box_write)  # a clear error for an unknown choice, now
        number = isinstance(box_write_max_mib, (int, float)) and not isinstance(box_write_max_mib, bool)
        if not (number and 0 < box_write_max_mib < math.inf):
            raise ValueError(f"box_write_max_mib must be a finite number of MiB > 0 "
                             f"(MODEL.MEMORY.BOX_WRITE_MAX_MIB), got {box_write_max_mib!r}")
        super().__init__(feature_dim, cell_size=cell_size, up_axis=up_axis, max_depth=max_depth, max_cells=max_cells,
                         on_full=on_full, evict_fraction=evict_fraction)
        self.score_thresh = float(score_thresh)
        self.depth_tolerance = float(depth_tolerance)
        self.normalize_features = bool(normalize_features)
        self.box_write = str(box_write)
        self.box_write_max_mib = float(box_write_max_mib)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", score_thresh={self.score_thresh}, depth_tolerance={self.depth_tolerance}"

    # ---------------------------------------------------------------------------------------------- write
    @torch.no_grad()
    def write(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        observations: Sequence[ObjectObservations],
        camera: Optional[CameraConstants] = None,
    ) -> None:
        """Update ``states`` in place with one frame per batch element (Eq. 4-7).  Not differentiable.
        ``camera``: the frames' :meth:`~detic_memory.memory.grid.GroundGrid.camera_constants` at the depth's
        resolution, made on the host (used where they match; ``intrinsics`` and ``pose`` may be on the host
        too)."""
        self._check_batch(states, depth, intrinsics, pose)
        B, H, W = depth.shape
        if len(observations) != B:
            raise ValueError(f"got {len(observations)} ObjectObservations for a batch of {B}")
        pc = self.pixel_cell_coords(depth, intrinsics, pose, camera=camera)  # full image resolution
        for b, st in enumerate(states):
            self._write_one(st, pc, b, depth[b], observations[b])

    def _write_one(self, st: MemoryState, pc, b: int, depth: Tensor, obs: ObjectObservations) -> None:
        feats = obs.features.to(st.device)
        scores = obs.scores.to(st.device)
        # finite scores and features: x - x is 0 exactly for a finite x, NaN for an infinite or NaN one
        finite = (feats - feats).add_((scores - scores)[:, None]).eq_(0).all(dim=1)
        kept = (scores > self.score_thresh) & finite
        kept = one_per_box_mask(obs, kept)
        dense = None  # box-only detections on the dense write: their spans, and the most returns in a box to read
        if obs.masks is None and box_write_module.algorithm(depth.device, self.box_write) == "dense":
            dense = DenseBoxSpans(obs.boxes, pc.valid[b], kept)
        # the sorted unique cells seen and every pixel's slot; with them, on the host, how many detections are kept
        # (the (objects, cells) tables are sized by it) and the dense write's bound on its boxes' medians' ranks
        frame = pc.frame_slots(b, also=(kept.sum(),) if dense is None else (kept.sum(), dense.most))
        cells = frame.keys
        if cells.numel() == 0 or st.skip_frame_over_capacity(cells.numel()):
            return  # nothing seen (no view counted, nothing written), or more cells than the cap (counted)
        rows = st.observe(cells)  # V += 1 and last_seen = this frame for every seen cell (evicting others if full)
        n_keep = frame.also[0]
        if n_keep == 0:
            return
        keep = positions_of(kept, n_keep)
        work = torch.float64 if st.dtype == torch.float64 else torch.float32
        feats = feats.index_select(0, keep).to(work)
        if self.normalize_features:
            feats = feats / feats.norm(dim=1, keepdim=True).clamp(min=1e-12)
        counts = None  # pixels per (object, cell)
        if obs.masks is None:  # box-only detections: no (objects x pixels) table (box_write.py), the same counts
            # each pixel's cell, int32, cells.numel() without a return (a compact table for the per-cell counting)
            index = frame.index(missing=cells.numel(), dtype=torch.int32)
            if dense is not None:  # a fixed number of kernels per chunk of boxes, no host read of its own
                counts = dense.cell_counts(depth, index, cells.numel(), self.depth_tolerance, work,
                                           keep=keep.to(depth.device), most=frame.also[1],
                                           max_mib=self.box_write_max_mib)
            else:
                boxes = obs.boxes.to(device=depth.device, dtype=torch.float32).index_select(0, keep.to(depth.device))
                bounded = self.max_depth is not None and math.isfinite(self.max_depth)
                counts = box_cell_counts(boxes, depth, pc.valid[b], index, cells.numel(), self.depth_tolerance, work,
                                         depth_range=(0.0, self.max_depth) if bounded else None)
        if counts is None:  # masks (or too many distinct boxes): dense over (objects, pixels)
            owned = object_pixel_weights(obs, keep, depth, pc.valid[b], self.depth_tolerance, work)
            # a pixel without a return (index -1) is owned by none and adds 0 to cell 0
            counts = torch.zeros(n_keep, cells.numel(), dtype=work, device=st.device)
            counts.index_add_(1, frame.index().clamp(min=0), owned)  # sums of 0/1: exact, in any order
        counts = counts.to(st.device).t()  # (cells, objects)
        total = counts.sum(dim=1)
        hit = total > 0
        # host read: how many cells get an object feature, and how many of them need a new feature row
        new = st.feature_index.index_select(0, rows).lt(0).logical_and_(hit)
        n_hit, n_new = torch.stack([hit, new]).sum(dim=1).tolist()
        if n_hit == 0:
            return
        hit = positions_of(hit, n_hit)
        F = (counts.index_select(0, hit) @ feats) / total.index_select(0, hit)[:, None]  # per-cell pixel average
        frows = st.ensure_feature_rows(rows.index_select(0, hit), missing=n_new)
        st.features.index_add_(0, frows, F.to(st.dtype))  # M += F (frows unique: deterministic)
        self._after_write(st, frows)

    def _after_write(self, st: MemoryState, frows: Tensor) -> None:
        """Hook for subclasses, given the feature rows this frame wrote (the explicit memory refreshes its cached
        labels)."""

    # ---------------------------------------------------------------------------------------------- read
    _values_fill_out = True

    def _cell_values(self, st: MemoryState, rows: Tensor) -> Tensor:
        """|M| = M / V of the given cell rows (zeros where a cell has no feature row, or :meth:`_readable` says no)."""
        rc = rows.clamp(min=0)
        fi = st.feature_index[rc]
        out = torch.empty(rows.numel(), self.out_dim, dtype=torch.promote_types(st.dtype, torch.float32),
                          device=st.device)  # float16 storage reads in float32
        if st.num_feature_rows == 0:
            return out.zero_()
        if out.dtype == st.features.dtype:
            torch.index_select(st.features, 0, fi.clamp(min=0), out=out)
        else:
            out.copy_(st.features.index_select(0, fi.clamp(min=0)))
        v = st.counts[rc].clamp(min=1).to(out.dtype)
        has = self._readable(st, fi, fi >= 0, v)
        scale = (1.0 / v).mul_(has)  # 1 / V (V >= 1), 0 where not readable
        return out.mul_(scale[:, None])

    def _readable(self, st: MemoryState, feature_rows: Tensor, has: Tensor, views: Tensor) -> Tensor:
        """Hook for subclasses: which of the cells (their feature rows, ``-1`` for none; ``has``: holding a feature row;
        ``views``: V as the read's dtype) read back ``M / V``; the others read zeros. Every cell holding a feature row
        (Eq. 9)."""
        return has

    @torch.no_grad()
    def read(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        camera: Optional[CameraConstants] = None,
    ) -> List[Tensor]:
        """Egocentric memory features z_m (no autograd: the object memories have no parameters)."""
        return super().read(states, depth, intrinsics, pose, sizes, camera=camera)
