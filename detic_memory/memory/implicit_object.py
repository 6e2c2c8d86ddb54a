"""``ImplicitObjectMemory``: the paper's implicit object memory (Section IV, Eq. 4-9)."""
from __future__ import annotations

import math
from typing import List, Optional, Sequence

import torch
from torch import Tensor

from .base import DEFAULT_MAX_CELLS, SpatialMemory
from .box_write import box_cell_counts
from .observations import ObjectObservations, object_pixel_weights, one_per_box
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
    4. ``V += 1`` for every cell hit by at least one valid-depth pixel of the frame, objects or not.

    Writes use the full depth-image resolution. Box-only detections are counted per (object, cell) without an
    (objects x pixels) pass (:func:`detic_memory.memory.box_write.box_cell_counts`; the same counts exactly).

    **Read** (Eq. 8-9), for each requested feature-map size ``(h, w)``: depth is sampled at the feature pixels
    (nearest image pixel to the feature pixel centre, :func:`detic_memory.geometry.sample_depth_nearest`), the
    intrinsics are scaled to ``(h, w)`` (:func:`detic_memory.geometry.scale_intrinsics`), and each valid pixel
    gets ``|M| = M / V`` of its cell.  Pixels with invalid depth, unseen cells and cells where no object was ever
    written read zeros.  Returns one ``(B, out_dim, h, w)`` tensor per size.

    **Occupancy gate** (beyond the paper; ``min_occupancy`` > 0): each cell also counts ``W``, the views in which an
    object was written there, and reads zeros unless ``W / V >= min_occupancy``: a cell read back must have held an
    object in that fraction of its views. A detection that fires in few of the views of the place it marks (a
    false positive of one viewpoint) is then not read back, however confident; an object detected in most views is
    read as before (``M / V``, unchanged). The explicit memory's tau_o (Eq. 11) is this fraction, measured there on
    normalised features.

    Args:
        feature_dim: d2, the object-feature size (512 for DETIC).
        score_thresh: tau_s (0.3).
        depth_tolerance: metres, for box-only detections.
        normalize_features: L2-normalise object features before writing (off: the paper writes z_o as is).
        min_occupancy: the occupancy gate's fraction (0: off, the paper's read).
        cell_size, up_axis, max_depth, max_cells: see :class:`SpatialMemory`.
    """

    kind = "implicit_object"

    def __init__(
        self,
        feature_dim: int = 512,
        cell_size: float = 0.2,
        up_axis: str = "z",
        score_thresh: float = 0.3,
        max_depth: Optional[float] = 10.0,
        max_cells: int = DEFAULT_MAX_CELLS,
        depth_tolerance: float = 0.5,
        normalize_features: bool = False,
        min_occupancy: float = 0.0,
    ):
        super().__init__(feature_dim, cell_size=cell_size, up_axis=up_axis, max_depth=max_depth, max_cells=max_cells)
        self.score_thresh = float(score_thresh)
        self.depth_tolerance = float(depth_tolerance)
        self.normalize_features = bool(normalize_features)
        self.min_occupancy = float(min_occupancy)
        if not 0.0 <= self.min_occupancy <= 1.0:
            raise ValueError(f"min_occupancy must be in [0, 1], got {min_occupancy!r}")
        if self.min_occupancy > 0:  # W per feature row; scaled with M by decay, so that W / V is kept
            self.aux_fields = {"object_views": torch.float32}
            self.scaled_aux_fields = ("object_views",)

    def extra_repr(self) -> str:
        gate = f", min_occupancy={self.min_occupancy}" if self.min_occupancy > 0 else ""
        return (super().extra_repr() + f", score_thresh={self.score_thresh}, depth_tolerance={self.depth_tolerance}"
                + gate)

    # ---------------------------------------------------------------------------------------------- write
    @torch.no_grad()
    def write(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        observations: Sequence[ObjectObservations],
    ) -> None:
        """Update ``states`` in place with one frame per batch element (Eq. 4-7).  Not differentiable."""
        self._check_batch(states, depth, intrinsics, pose)
        B, H, W = depth.shape
        if len(observations) != B:
            raise ValueError(f"got {len(observations)} ObjectObservations for a batch of {B}")
        pc = self.pixel_cell_coords(depth, intrinsics, pose)  # full image resolution
        for b, st in enumerate(states):
            self._write_one(st, pc, b, depth[b], observations[b])

    def _write_one(self, st: MemoryState, pc, b: int, depth: Tensor, obs: ObjectObservations) -> None:
        frame = pc.frame_slots(b)  # the sorted unique cells seen, and every pixel's slot
        cells = frame.keys
        if cells.numel() == 0:
            return  # nothing seen: no view counted, nothing written
        rows = st.insert(cells)
        st.counts.index_add_(0, rows, torch.ones_like(rows))  # rows unique: V += 1 for every seen cell

        if len(obs) == 0:
            return
        feats = obs.features.to(st.device)
        scores = obs.scores.to(st.device)
        keep = ((scores > self.score_thresh) & torch.isfinite(scores) & torch.isfinite(feats).all(dim=1)).nonzero()
        keep = one_per_box(obs, keep.squeeze(1))
        n_keep = int(keep.numel())
        if n_keep == 0:
            return
        work = torch.float64 if st.dtype == torch.float64 else torch.float32
        feats = feats.index_select(0, keep).to(work)
        if self.normalize_features:
            feats = feats / feats.norm(dim=1, keepdim=True).clamp(min=1e-12)
        counts = None  # pixels per (object, cell)
        if obs.masks is None:  # box-only detections: no (objects x pixels) pass (box_write.py), the same counts
            boxes = obs.boxes.to(device=depth.device, dtype=torch.float32).index_select(0, keep.to(depth.device))
            bounded = self.max_depth is not None and math.isfinite(self.max_depth)
            # each pixel's cell, int32, cells.numel() without a return (a compact table for the per-cell counting)
            index = frame.index(missing=cells.numel(), dtype=torch.int32)
            counts = box_cell_counts(boxes, depth, pc.valid[b], index, cells.numel(), self.depth_tolerance, work,
                                     depth_range=(0.0, self.max_depth) if bounded else None)
        if counts is None:  # masks (or too many distinct boxes): dense over (objects, pixels)
            owned = object_pixel_weights(obs, keep, depth, pc.valid[b], self.depth_tolerance, work)
            # a pixel without a return (index -1) is owned by none and adds 0 to cell 0
            counts = torch.zeros(n_keep, cells.numel(), dtype=work, device=st.device)
            counts.index_add_(1, frame.index().clamp(min=0), owned)  # sums of 0/1: exact, in any order
        counts = counts.to(st.device).t()  # (cells, objects)
        total = counts.sum(dim=1)
        hit = (total > 0).nonzero().squeeze(1)
        if hit.numel() == 0:
            return
        F = (counts.index_select(0, hit) @ feats) / total.index_select(0, hit)[:, None]  # per-cell pixel average
        frows = st.ensure_feature_rows(rows.index_select(0, hit))
        st.features.index_add_(0, frows, F.to(st.dtype))  # M += F (frows unique: deterministic)
        if self.min_occupancy > 0:
            st.aux["object_views"][frows] += 1.0  # W += 1 where an object was written in this view
        self._after_write(st, frows)

    def _after_write(self, st: MemoryState, frows: Tensor) -> None:
        """Hook for subclasses (the explicit memory refreshes its cached labels)."""

    # ---------------------------------------------------------------------------------------------- read
    _values_fill_out = True

    def _cell_values(self, st: MemoryState, rows: Tensor, found: Tensor, out: Optional[Tensor] = None) -> Tensor:
        """|M| = M / V of the given cell rows (zeros where not found or without a feature row)."""
        rc = rows.clamp(min=0)
        fi = st.feature_index[rc]
        has = found & (fi >= 0)
        if out is None:  # float16 storage reads in float32
            out = torch.empty(rows.numel(), self.out_dim, dtype=torch.promote_types(st.dtype, torch.float32),
                              device=st.device)
        if st.num_feature_rows == 0:
            return out.zero_()
        if out.dtype == st.features.dtype:
            torch.index_select(st.features, 0, fi.clamp(min=0), out=out)
        else:
            out.copy_(st.features.index_select(0, fi.clamp(min=0)))
        v = st.counts[rc].clamp(min=1).to(out.dtype)
        if self.min_occupancy > 0:  # the gate: W / V >= min_occupancy (a relative tolerance for W / V's rounding)
            w = st.aux["object_views"][fi.clamp(min=0)].to(out.dtype)
            has = has & (w >= (self.min_occupancy - 1e-6) * v)
        scale = torch.where(has, 1.0 / v, torch.zeros_like(v))
        return out.mul_(scale[:, None])

    @torch.no_grad()
    def read(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
    ) -> List[Tensor]:
        """Egocentric memory features z_m (no autograd: the object memories have no parameters)."""
        return super().read(states, depth, intrinsics, pose, sizes)
