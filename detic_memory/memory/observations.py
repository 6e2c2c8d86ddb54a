"""``ObjectObservations``: the detections of one frame, and which pixels belong to each kept object."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch
from torch import Tensor

__all__ = ["ObjectObservations", "object_pixels", "one_per_box"]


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


def object_pixels(
    obs: ObjectObservations,
    keep: Tensor,
    depth: Tensor,
    valid: Tensor,
    depth_tolerance: float,
) -> Tuple[Tensor, Tensor]:
    """The valid-depth pixels of each kept object, as pairs ``(obj, pix)``.

    Args:
        obs: the frame's detections.
        keep: (K,) int64 indices of the kept detections.
        depth: (H, W) depth of the frame.
        valid: (H, W) bool, pixels with a return.
        depth_tolerance: metres, for box-only detections.

    Returns ``obj`` (Q,) in ``[0, K)`` (position in ``keep``) and ``pix`` (Q,) flat pixel indices ``v * W + u``.

    Masks are used as given (float masks thresholded at 0.5).  For box-only detections, the pixels inside the box
    (see :class:`ObjectObservations`) whose depth is within ``depth_tolerance`` metres of the object's median
    depth -- the lower median of the valid depths inside the box -- are kept; a box without valid depth keeps
    nothing.  Vectorised over objects (no loop over detections).
    """
    H, W = depth.shape
    dev = depth.device
    K = int(keep.numel())
    valid_flat = valid.reshape(-1)
    empty = torch.zeros(0, dtype=torch.int64, device=dev)
    if K == 0:
        return empty, empty
    if obs.masks is not None:
        m = obs.masks.to(dev).index_select(0, keep)
        if m.shape[-2:] != (H, W):
            raise ValueError(f"masks are {tuple(m.shape[-2:])} but depth is {(H, W)}; give masks at image resolution")
        if m.dtype != torch.bool:
            m = m > 0.5
        obj, pix = m.reshape(K, -1).nonzero(as_tuple=True)
        ok = valid_flat[pix]
        return obj[ok], pix[ok]
    boxes = obs.boxes.to(device=dev, dtype=torch.float32).index_select(0, keep)
    uc = torch.arange(W, device=dev, dtype=torch.float32) + 0.5
    vc = torch.arange(H, device=dev, dtype=torch.float32) + 0.5
    in_u = (uc[None, :] >= boxes[:, 0:1]) & (uc[None, :] <= boxes[:, 2:3])  # (K, W)
    in_v = (vc[None, :] >= boxes[:, 1:2]) & (vc[None, :] <= boxes[:, 3:4])  # (K, H)
    inside = (in_v[:, :, None] & in_u[:, None, :] & valid[None]).reshape(K, -1)
    obj, pix = inside.nonzero(as_tuple=True)
    if obj.numel() == 0:
        return obj, pix
    d = depth.reshape(-1)[pix].to(torch.float32)
    # per-object lower median of d: lexicographic sort by (obj, d) with two stable sorts
    o1 = torch.sort(d, stable=True).indices
    o2 = torch.sort(obj[o1], stable=True).indices
    d_sorted = d[o1][o2]
    n = torch.bincount(obj, minlength=K)
    start = torch.cumsum(n, 0) - n
    med_idx = (start + torch.div(n - 1, 2, rounding_mode="floor")).clamp(min=0, max=d_sorted.numel() - 1)
    med = d_sorted[med_idx]  # objects without pixels never index it below
    ok = (d - med[obj]).abs() <= depth_tolerance
    return obj[ok], pix[ok]
