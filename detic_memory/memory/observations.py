"""``ObjectObservations``: the detections of one frame, and which pixels belong to each kept object."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch
from torch import Tensor

from .grid import counts_of

__all__ = ["ObjectObservations", "object_pixel_mask", "object_pixel_weights", "object_pixels", "one_per_box",
           "one_per_box_mask",
           "box_spans", "box_median_depths", "kth_smallest_per_group", "lower_median_per_group"]


@dataclass
class ObjectObservations:
    """Detections of ONE frame, as written to an object memory.

    Attributes:
        features: (N, d2) object features z_o.
        scores: (N,) class-specific likelihood scores s (Eq. 3); objects with ``s > score_thresh`` are written.
        masks: (N, H, W) bool (or float > 0.5) instance masks at the depth image's resolution, or ``None``.
        boxes: (N, 4) boxes ``x0, y0, x1, y1`` in image pixels, or ``None``.  Boxes use Detectron2's continuous
            coordinates (pixel column u spans [u, u + 1)), so pixel (u, v) is inside when
            ``x0 <= u + 0.5 <= x1`` and ``y0 <= v + 0.5 <= y1``.  Used only when ``masks`` is ``None``.

    At least one of ``masks``/``boxes`` must be given unless N = 0.
    """

    features: Tensor
    scores: Tensor
    masks: Optional[Tensor] = None
    boxes: Optional[Tensor] = None

    def __post_init__(self):
        if self.features.dim() != 2:
            raise ValueError(f"features must be (N, d2), got shape {tuple(self.features.shape)}")
        n = self.features.shape[0]
        if self.scores.shape != (n,):
            raise ValueError(f"scores must be ({n},), got shape {tuple(self.scores.shape)}")
        if self.masks is not None and (self.masks.dim() != 3 or self.masks.shape[0] != n):
            raise ValueError(f"masks must be ({n}, H, W), got shape {tuple(self.masks.shape)}")
        if self.boxes is not None and self.boxes.shape != (n, 4):
            raise ValueError(f"boxes must be ({n}, 4), got shape {tuple(self.boxes.shape)}")
        if n > 0 and self.masks is None and self.boxes is None:
            raise ValueError("ObjectObservations needs masks or boxes (or both)")

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def subsample(self, stride: int) -> "ObjectObservations":
        """The same detections on the image of every ``stride``-th pixel
        (:func:`detic_memory.geometry.subsample_pixels`: pixel ``u'`` is pixel ``s u' + s // 2``): masks sampled at
        those pixels, boxes moved so that a kept pixel is inside exactly when it was in the full image
        (``x' = (x - s // 2 - 0.5) / s + 0.5``)."""
        stride = int(stride)
        if stride == 1:
            return self
        o = stride // 2
        masks = None if self.masks is None else self.masks[:, o::stride, o::stride]
        boxes = None if self.boxes is None else (self.boxes.to(torch.float32) - (o + 0.5)) / stride + 0.5
        return ObjectObservations(self.features, self.scores, masks=masks, boxes=boxes)

    @classmethod
    def empty(cls, feature_dim: int, device=None, dtype=torch.float32) -> "ObjectObservations":
        """No detections in this frame (the frame still counts views)."""
        return cls(
            features=torch.zeros(0, feature_dim, device=device, dtype=dtype),
            scores=torch.zeros(0, device=device, dtype=dtype),
        )


def one_per_box(obs: ObjectObservations, keep: Tensor) -> Tensor:
    """The kept detections with each box once: of detections with the same box (a box scored above tau_s for several
    classes: detectors with class-agnostic boxes, such as CenterNet2's cascade, output it once per class, with one
    object feature) only the highest-scoring one stays (the lowest index on a tie). Without boxes, ``keep``."""
    if obs.boxes is None or keep.numel() < 2:
        return keep
    boxes = obs.boxes.index_select(0, keep.to(obs.boxes.device)).to(keep.device)
    _, group = torch.unique(boxes, dim=0, return_inverse=True)
    if int(group.max()) + 1 == keep.numel():
        return keep  # all boxes differ
    scores = obs.scores.index_select(0, keep.to(obs.scores.device)).to(keep.device)
    order = torch.sort(scores, descending=True, stable=True).indices  # best first; ties keep index order
    order = order[torch.sort(group[order], stable=True).indices]  # grouped by box, best first within a group
    g = group[order]
    first = torch.ones_like(g, dtype=torch.bool)
    first[1:] = g[1:] != g[:-1]
    return torch.sort(keep[order[first]]).values


def one_per_box_mask(obs: ObjectObservations, kept: Tensor) -> Tensor:
    """:func:`one_per_box` as a mask: of the detections ``kept`` (N,) bool, those that stay, (N,) bool. Without a host
    read: a detection goes when another kept one has the same box and a higher score (or the same score and a lower
    index), a pairwise (N, N) comparison."""
    n = kept.shape[0]
    if obs.boxes is None or n < 2:
        return kept
    boxes = obs.boxes.to(kept.device)
    scores = obs.scores.to(kept.device)
    same = (boxes[:, None, :] == boxes[None, :, :]).all(dim=2) & kept[None, :]  # (i, j): j kept, the same box
    # j is better than i: a higher score, or the same score and j < i (the strict lower triangle)
    earlier = torch.ones(n, n, dtype=torch.bool, device=kept.device).tril_(-1)
    better = torch.where(earlier, scores[None, :] >= scores[:, None], scores[None, :] > scores[:, None])
    return kept > (same & better).any(dim=1)  # kept and not beaten (bools: a > b is a and not b)


def box_spans(boxes: Tensor, H: int, W: int) -> Tuple[Tensor, Tensor]:
    """Which columns (K, W) and rows (K, H) each box holds, bool: pixel (u, v) is inside when ``x0 <= u + 0.5 <= x1``
    and ``y0 <= v + 0.5 <= y1`` (Detectron2's continuous box coordinates, float32)."""
    boxes = boxes.to(torch.float32)
    uc = torch.arange(0.5, W, device=boxes.device, dtype=torch.float32)  # pixel centres u + 0.5 (exact)
    vc = torch.arange(0.5, H, device=boxes.device, dtype=torch.float32)
    in_u = (uc[None, :] >= boxes[:, 0:1]) & (uc[None, :] <= boxes[:, 2:3])
    in_v = (vc[None, :] >= boxes[:, 1:2]) & (vc[None, :] <= boxes[:, 3:4])
    return in_u, in_v


def object_pixel_weights(
    obs: ObjectObservations,
    keep: Tensor,
    depth: Tensor,
    valid: Tensor,
    depth_tolerance: float,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Which kept objects own each pixel, as (K, H * W) 1 / 0 of ``dtype``: 1 where pixel ``v * W + u`` belongs to
    object ``keep[k]`` (objects first: scatter-adds over the pixels then run along contiguous rows, several times
    faster on CPU than the transposed layout; and in the dtype the write sums them in, so that no (K, H * W) copy
    converts them). Pixels without a return belong to no object.

    Args:
        obs: the frame's detections.
        keep: (K,) int64 indices of the kept detections.
        depth: (H, W) depth of the frame.
        valid: (H, W) bool, pixels with a return.
        depth_tolerance: metres, for box-only detections.
        dtype: of the result.

    Masks are used as given (float masks thresholded at 0.5).  For box-only detections, the pixels inside the box
    (see :class:`ObjectObservations`) whose depth is within ``depth_tolerance`` metres of the object's median depth
    -- the lower median of the valid depths inside the box (:func:`box_median_depths`) -- are the object's; a box
    without valid depth owns nothing.  Dense over (objects, pixels): no pixel-object pairs are listed, no loop over
    detections.
    """
    H, W = depth.shape
    dev = depth.device
    K = int(keep.numel())
    if obs.masks is not None:
        m = obs.masks.to(dev).index_select(0, keep)
        if m.shape[-2:] != (H, W):
            raise ValueError(f"masks are {tuple(m.shape[-2:])} but depth is {(H, W)}; give masks at image resolution")
        if m.dtype != torch.bool:
            m = m > 0.5
        return (m & valid[None]).reshape(K, -1).to(dtype)
    boxes = obs.boxes.to(device=dev, dtype=torch.float32).index_select(0, keep)
    in_u, in_v = box_spans(boxes, H, W)
    in_u, in_v = in_u.to(dtype), in_v.to(dtype)  # (K, W), (K, H)
    # 1 inside the box, returns or not: a pixel without a return has depth +inf below, so that the median skips it
    # (its candidates) and the depth band excludes it, with no (K, H * W) pass for the validity
    inside = (in_v[:, :, None] * in_u[:, None, :]).reshape(K, -1)  # (K, H * W)
    inf = torch.full((), float("inf"), dtype=torch.float32, device=dev)
    d = torch.where(valid, depth.to(torch.float32), inf).reshape(-1)
    med = box_median_depths(d, inside, valid.reshape(-1))
    # past the largest float32 it would be +inf in float32, where |inf - m| <= inf owns the pixels without a return
    depth_tolerance = min(depth_tolerance, torch.finfo(torch.float32).max)  # min(nan, x) is nan
    if dtype == torch.bool:
        return inside.logical_and_((d[None, :] - med[:, None]).abs_() <= depth_tolerance)
    # |d - median| <= tolerance as 1 / 0 in place (0 where d is +inf), times inside: float passes only, each
    # several times cheaper on CPU than a bool one and its conversion
    band = (d[None, :] - med[:, None]).abs_().le_(depth_tolerance)
    return band.mul_(inside) if band.dtype == dtype else inside.mul_(band.to(dtype))


def object_pixel_mask(
    obs: ObjectObservations,
    keep: Tensor,
    depth: Tensor,
    valid: Tensor,
    depth_tolerance: float,
) -> Tensor:
    """:func:`object_pixel_weights` as a (K, H * W) bool mask."""
    return object_pixel_weights(obs, keep, depth, valid, depth_tolerance, dtype=torch.bool)


def object_pixels(
    obs: ObjectObservations,
    keep: Tensor,
    depth: Tensor,
    valid: Tensor,
    depth_tolerance: float,
) -> Tuple[Tensor, Tensor]:
    """The valid-depth pixels of each kept object (:func:`object_pixel_mask`), as pairs ``(obj, pix)``: ``obj`` (Q,)
    in ``[0, K)`` (position in ``keep``) and ``pix`` (Q,) flat pixel indices ``v * W + u``, ordered by object, then
    pixel."""
    return object_pixel_mask(obs, keep, depth, valid, depth_tolerance).nonzero(as_tuple=True)


def _bin_holding(counts: Tensor, rank: Tensor) -> Tuple[Tensor, Tensor]:
    """For per-group histograms ``counts`` (G, bins) and ranks (G,): the bin holding each group's ``rank``-th
    smallest value (the first bin whose cumulative count exceeds the rank) and the number of values in the bins
    before it."""
    cum = torch.cumsum(counts, dim=1)
    target = (cum <= rank[:, None]).sum(dim=1).clamp(max=counts.shape[1] - 1)
    before = torch.where(target > 0, cum.gather(1, (target - 1).clamp(min=0)[:, None])[:, 0], torch.zeros_like(rank))
    return target, before


def _held(rows: Tensor) -> Tensor:
    """Bool rows as they are; 0 / 1 float rows as the bool mask of their ones."""
    return rows if rows.dtype == torch.bool else rows != 0


def box_median_depths(depth: Tensor, inside: Tensor, candidates: Optional[Tensor] = None, bins: int = 256) -> Tensor:
    """The lower median of ``depth`` (P,) over the entries of each row of ``inside`` (K, P; bool, or floats 1 / 0)
    that are ``candidates`` (P,) bool, exactly; 0 for an empty row. Without ``candidates``, every entry a row holds
    counts. Non-candidates may hold any depth (+inf included).

    The depths are binned once for all boxes (``bins`` bins between the minimum and maximum of the candidates); each
    box's histogram over its pixels gives the bin holding its median rank, and only that bin's (pixel, box) pairs are
    listed, then :func:`kth_smallest_per_group` finds the rank within it. Binning is monotone in depth, so the result
    equals a full sort's."""
    K, P = inside.shape
    dev = depth.device
    if P == 0 or K == 0:
        return torch.zeros(K, dtype=depth.dtype, device=dev)
    included = _held(inside).any(dim=0) if candidates is None else candidates
    big = torch.full((), float("inf"), dtype=depth.dtype, device=dev)
    lo = torch.where(included, depth, big).min()
    hi = torch.where(included, depth, -big).max()
    span = hi - lo
    span = torch.where(torch.isfinite(span) & (span > 0), span, torch.ones_like(span))
    b = ((depth - lo) / span * bins).floor().clamp(min=0, max=bins - 1).to(torch.int64)  # monotone on included
    b = torch.where(included, b, torch.full_like(b, bins))  # the others in a bin of their own, not counted
    # float sums of 0/1 are exact below 2^24 pixels, and float scatter-adds are the fast ones on CPU
    weights = inside if inside.is_floating_point() else inside.to(torch.float32)
    hist = torch.zeros(K, bins + 1, dtype=weights.dtype, device=dev).index_add_(1, b, weights)
    hist = hist[:, :bins].to(torch.int64)
    n = hist.sum(dim=1)
    rank = torch.div(n - 1, 2, rounding_mode="floor").clamp(min=0)
    med_bin, before = _bin_holding(hist, rank)
    # the (box, pixel) pairs of each box's median bin: first the pixels in any box's median bin (few: one bin of
    # `bins` per box), then the boxes they are inside -- a listing over those pixels only, not over (K, P)
    in_a_median_bin = torch.zeros(bins + 1, dtype=torch.bool, device=dev).index_fill_(0, med_bin, True)[b]
    pixels = in_a_median_bin.nonzero().squeeze(1)
    k, j = (_held(inside.index_select(1, pixels)) & (b.index_select(0, pixels)[None, :] == med_bin[:, None])).nonzero(
        as_tuple=True)
    return kth_smallest_per_group(depth.index_select(0, pixels)[j], k, K, (rank - before).to(torch.int64))


def lower_median_per_group(values: Tensor, group: Tensor, n_groups: int, **kwargs) -> Tensor:
    """The lower median of each group's values (the ((n - 1) // 2)-th smallest of its n values), exactly; 0 for an
    empty group (:func:`kth_smallest_per_group`)."""
    n = counts_of(group, n_groups)
    return kth_smallest_per_group(values, group, n_groups, torch.div(n - 1, 2, rounding_mode="floor").clamp(min=0),
                                  **kwargs)


def kth_smallest_per_group(values: Tensor, group: Tensor, n_groups: int, rank: Tensor, bins: int = 256,
                           exact_below: int = 1024) -> Tensor:
    """The ``rank[g]``-th smallest (from 0) of each group's values, exactly; 0 for an empty group.

    ``values`` (Q,) finite floats, ``group`` (Q,) in ``[0, n_groups)``, ``rank`` (n_groups,) int64 below each group's
    size. Returns (n_groups,).

    A selection, not a sort of all Q values: each group's values are binned between its own minimum and maximum
    (``bins`` bins); the bin holding the rank is found from the per-group histogram, and only that bin's values go
    on, with the rank within the bin. Binning is monotone in the value, so the k-th smallest of a group is the
    rank-within-bin smallest of that bin: the result equals a full sort's. A group whose remaining values are all
    equal takes that value. Repeated until at most ``exact_below`` values remain, which are then sorted.
    """
    dev = values.device
    n = counts_of(group, n_groups)
    rank = rank.to(torch.int64).clamp(min=0)
    out = torch.zeros(n_groups, dtype=values.dtype, device=dev)
    v, g = values, group
    for _ in range(8):  # each level divides the values by about `bins`; a few levels reach exact_below
        if v.numel() <= exact_below:
            break
        lo = torch.full((n_groups,), float("inf"), dtype=v.dtype, device=dev).scatter_reduce_(0, g, v, "amin")
        hi = torch.full((n_groups,), float("-inf"), dtype=v.dtype, device=dev).scatter_reduce_(0, g, v, "amax")
        flat = (hi == lo) & (n > 0)  # a group whose remaining values are all equal: its value is that value
        out = torch.where(flat, lo, out)
        n = torch.where(flat, torch.zeros_like(n), n)
        keep = n[g] > 0
        v, g = v[keep], g[keep]
        if v.numel() == 0:
            return out
        span = (hi - lo)[g]  # > 0: flat groups are done
        b = ((v - lo[g]) / span * bins).floor().clamp(max=bins - 1).to(torch.int64)  # (v - lo) / span in [0, 1]
        counts = counts_of(g * bins + b, n_groups * bins).view(n_groups, bins)
        target, before = _bin_holding(counts, rank)
        rank = rank - before
        sel = b == target[g]
        v, g = v[sel], g[sel]
        n = counts_of(g, n_groups)
    # sort what is left by (group, value): two stable sorts
    o1 = torch.sort(v, stable=True).indices
    o2 = torch.sort(g[o1], stable=True).indices
    v_sorted = v[o1][o2]
    start = torch.cumsum(n, 0) - n
    if v_sorted.numel():
        idx = (start + rank).clamp(max=v_sorted.numel() - 1)
        out = torch.where(n > 0, v_sorted[idx], out)
    return out
