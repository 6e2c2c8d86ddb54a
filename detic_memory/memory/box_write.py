"""The box-only write without a dense (objects x pixels) pass: per-(object, cell) pixel counts of box detections.

A box-only detection owns the pixels inside its box whose depth lies within ``depth_tolerance`` of the lower median
of the valid depths in the box (:func:`detic_memory.memory.observations.object_pixel_weights`, Eq. 5-6's object
pixels). The write needs, per object and ground cell, how many of its pixels land in the cell. Computed densely that
is a pass over (objects x pixels) per step; here every step is a pass over the pixels alone:

* the boxes' column and row intervals cut the image into a grid of at most (2K + 1)^2 rectangles, and every box is a
  union of whole rectangles: a box's depth histogram is the sum of its rectangles' (one ``bincount`` over the
  pixels for all rectangles and bins, then one small matmul), which locates each box's median bin; the median's
  rank within that bin comes from the few pixels in some box's median bin
  (:func:`~detic_memory.memory.observations.kth_smallest_per_group`): the exact lower median;
* a pixel is in object k's depth band when ``|d - m_k| <= tolerance`` in float32, which (rounding being monotone)
  holds on an interval of floats ``[L_k, U_k]``, found exactly; the 2K limits cut the depth axis into segments;
* a pixel's rectangle and depth segment decide which objects own it (its *signature*); the pixels are counted per
  (signature, cell) by one ``bincount``, and a matmul of the signatures (K x S, 0 / 1) with those counts gives the
  (K, cells) counts.

Every count is an integer sum (the matmuls in float64, exact on any device): the result equals the dense
computation's exactly. When the grid or the signature table would be too large for this to pay (many distinct boxes),
:func:`box_cell_counts` returns ``None`` and the caller writes densely.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor

from .observations import _bin_holding, box_spans, kth_smallest_per_group

__all__ = ["box_median_depths_on_grid", "band_limits", "box_cell_counts"]

_TABLE_LIMIT = 1 << 22  # most bins of a (rectangle x depth bin) or (signature x cell) table before writing densely


def _segments(held: Tensor) -> Tuple[Tensor, Tensor]:
    """Runs of consecutive positions that every row of ``held`` (K, L) holds alike: each position's run (L,) and
    each run's first position (S,)."""
    change = torch.ones(held.shape[1], dtype=torch.bool, device=held.device)
    if held.shape[1] > 1:
        change[1:] = (held[:, 1:] != held[:, :-1]).any(dim=0)
    return torch.cumsum(change, 0) - 1, change.nonzero().squeeze(1)


class _BoxGrid:
    """The rectangles the boxes' intervals cut the image into: ``count`` of them, ``row`` (H,) and ``col`` (W,) each
    pixel row's and column's run (pixel (u, v) is in rectangle ``row[v] * cols + col[u]``), and ``member`` (K, count)
    bool, which rectangles each box holds."""

    def __init__(self, in_u: Tensor, in_v: Tensor):
        self.col, col_first = _segments(in_u)
        self.row, row_first = _segments(in_v)
        self.cols = col_first.numel()
        self.count = row_first.numel() * self.cols
        self.member = (in_v.index_select(1, row_first)[:, :, None]
                       & in_u.index_select(1, col_first)[:, None, :]).reshape(in_u.shape[0], -1)

    def keys(self, per_rect: int) -> Tensor:
        """(H * W,) int32: ``rectangle * per_rect`` of every pixel (one broadcast pass)."""
        r = (self.row * (self.cols * per_rect)).to(torch.int32)
        c = (self.col * per_rect).to(torch.int32)
        return (r[:, None] + c[None, :]).reshape(-1)


def _depth_bins(d: Tensor, bins: int) -> Tuple[Tensor, Tensor, Tensor]:
    """A monotone binning of the finite depths of ``d`` (+inf where not a candidate) into ``bins`` bins between
    their extremes, +inf into bin ``bins``: each pixel's bin (int32), and ``lo``, ``scale`` to bin other values
    alike (:func:`_bin_of`)."""
    lo = d.min()
    hi = torch.nan_to_num(d, posinf=float("-inf")).max()
    span = hi - lo
    span = torch.where(torch.isfinite(span) & (span > 0), span, torch.ones_like(span))
    scale = (bins - 0.5) / span  # finite depths land below bins - 1/2 (rounding included): bins 0 .. bins - 1
    return _bin_of(d, lo, scale, bins), lo, scale


def _bin_of(x: Tensor, lo: Tensor, scale: Tensor, bins: int) -> Tensor:
    """One monotone function of x (so comparing bins orders values, ties aside): +inf into bin ``bins``."""
    return (x - lo).mul_(scale).clamp_(min=0, max=bins).to(torch.int32)  # truncation = floor on x >= 0


def _box_medians(d: Tensor, in_u: Tensor, in_v: Tensor, grid: _BoxGrid, bins: int):
    """The exact lower median of the finite values of ``d`` (H * W,) in each box, 0 for a box without any; and
    :func:`_depth_bins` of ``d`` (each pixel's bin, ``lo``, ``scale``). Per-rectangle histograms summed per box (one
    ``bincount`` and a small matmul) locate each box's median bin; the rank within it comes from the pixels in some
    box's median bin."""
    K, W = in_u.shape
    dev = d.device
    b, lo, scale = _depth_bins(d, bins)
    per_rect = torch.bincount(grid.keys(bins + 1).add_(b), minlength=grid.count * (bins + 1))
    per_rect = per_rect.view(grid.count, bins + 1)[:, :bins]
    # integer counts: exact in float64 on any device (a float32 matmul may run in TF32 on CUDA)
    hist = (grid.member.to(torch.float64) @ per_rect.to(torch.float64)).to(torch.int64)
    n = hist.sum(dim=1)
    rank = torch.div(n - 1, 2, rounding_mode="floor").clamp(min=0)
    med_bin, before = _bin_holding(hist, rank)
    median_bins = torch.zeros(bins + 1, dtype=torch.bool, device=dev).index_fill_(0, med_bin, True)
    pixels = median_bins.index_select(0, b).nonzero().squeeze(1)
    v, u = torch.div(pixels, W, rounding_mode="floor"), pixels % W
    held = (in_v.index_select(1, v) & in_u.index_select(1, u)
            & (b.index_select(0, pixels)[None, :].to(torch.int64) == med_bin[:, None]))
    k, j = held.nonzero(as_tuple=True)
    med = kth_smallest_per_group(d.index_select(0, pixels.index_select(0, j)), k, K, (rank - before).to(torch.int64))
    return med, (b, lo, scale)


def box_median_depths_on_grid(depth: Tensor, candidates: Tensor, in_u: Tensor, in_v: Tensor,
                              bins: int = 256) -> Tensor:
    """The lower median of the ``candidates`` (H * W,) bool among ``depth`` (H * W,) inside each box (``in_u`` (K, W),
    ``in_v`` (K, H), :func:`box_spans`), exactly; 0 for a box without candidates. Non-candidates may hold any depth;
    candidates must be finite.

    Equal to :func:`detic_memory.memory.observations.box_median_depths` on the boxes' dense (K, H * W) masks, with no
    (K, H * W) pass: per-rectangle histograms (:class:`_BoxGrid`) instead of per-box ones."""
    K = in_u.shape[0]
    if K == 0 or not bool(candidates.any()):
        return torch.zeros(K, dtype=depth.dtype, device=depth.device)
    d = torch.where(candidates, depth, torch.tensor(float("inf"), dtype=depth.dtype, device=depth.device))
    grid = _BoxGrid(in_u, in_v)
    return _box_medians(d, in_u, in_v, grid, _grid_bins(grid, bins))[0]


def _grid_bins(grid: _BoxGrid, bins: int) -> int:
    return int(max(16, min(bins, _TABLE_LIMIT // max(grid.count, 1) - 1)))


def _in_band(x: Tensor, m: Tensor, tolerance: float) -> Tensor:
    return (x - m).abs() <= tolerance  # the dense write's test, float32


def _ordered(x: Tensor) -> Tensor:
    """float32 -> int64 keys in the floats' order (consecutive floats, consecutive keys; -0 and +0 both 0)."""
    bits = x.contiguous().view(torch.int32).to(torch.int64)
    return torch.where(bits >= 0, bits, -(bits & 0x7FFFFFFF))


def _from_ordered(key: Tensor) -> Tensor:
    bits = torch.where(key >= 0, key, (-key) | -0x80000000)
    return bits.to(torch.int32).view(torch.float32)


def band_limits(m: Tensor, tolerance: float, steps: int = 2) -> Tuple[Tensor, Tensor]:
    """The floats ``[L, U]`` (K,) with ``|d - m| <= tolerance`` (float32) exactly when ``L <= d <= U``: that test is
    monotone in d on each side of m, so its floats form an interval. Found from ``m -/+ tolerance`` by moving
    ``steps`` floats each way (enough when the rounding errors are within a float or two); where that does not reach
    an edge (near ``m - tolerance = 0`` the floats are far denser than the differences' rounding), by bisection over
    the floats between m (inside) and ``m -/+ (2 tolerance + 1)`` (outside). ``tolerance >= 0``."""
    m = m.to(torch.float32)
    up, down = torch.tensor(float("inf"), device=m.device), torch.tensor(float("-inf"), device=m.device)
    lo, hi = m - tolerance, m + tolerance
    for _ in range(steps):  # into the band, then out to its edge
        lo = torch.where(_in_band(lo, m, tolerance), lo, torch.nextafter(lo, up))
        hi = torch.where(_in_band(hi, m, tolerance), hi, torch.nextafter(hi, down))
    for _ in range(steps):
        below, above = torch.nextafter(lo, down), torch.nextafter(hi, up)
        lo = torch.where(_in_band(below, m, tolerance), below, lo)
        hi = torch.where(_in_band(above, m, tolerance), above, hi)
    edge = torch.cat([lo, hi])
    mm = torch.cat([m, m])
    outward = torch.cat([torch.nextafter(lo, down), torch.nextafter(hi, up)])
    if bool((_in_band(edge, mm, tolerance) & ~_in_band(outward, mm, tolerance)).all()):
        return lo, hi
    # bisection: `inside` keeps a float in the band, `outside` one past it; 33 halvings close any float32 gap
    reach = 2.0 * tolerance + 1.0
    inside = _ordered(mm)
    outside = _ordered(torch.cat([m - reach, m + reach]))
    for _ in range(33):
        mid = inside + torch.div(outside - inside, 2, rounding_mode="trunc")
        ok = _in_band(_from_ordered(mid), mm, tolerance)
        inside = torch.where(ok, mid, inside)
        outside = torch.where(ok, outside, mid)
    edge = _from_ordered(inside)
    return edge[:m.numel()], edge[m.numel():]


def _depth_segments(d: Tensor, b: Tensor, cuts: Tensor, lo: Tensor, scale: Tensor, bins: int) -> Tensor:
    """``#{cuts <= d}`` for every pixel (int32), as ``torch.searchsorted(cuts, d, right=True)`` but from the pixels'
    bins (:func:`_depth_bins`): a cut in a lower bin is below the pixel, one in a higher bin above it; only the pixels
    sharing a bin with a cut are compared one by one. ``cuts`` sorted, finite."""
    cut_bin = _bin_of(cuts, lo, scale, bins).clamp_(max=bins - 1).to(torch.int64)  # +inf pixels: above all
    per_bin = torch.bincount(cut_bin, minlength=bins + 1)
    below = torch.cumsum(per_bin, 0) - per_bin  # cuts in lower bins
    # one gather: the cuts below, and whether a cut shares the bin
    code = (below * 2 + (per_bin > 0)).to(torch.int32).index_select(0, b)
    shared = (code & 1).nonzero().squeeze(1)
    segment = code.bitwise_right_shift_(1)
    exact = torch.searchsorted(cuts, d.index_select(0, shared), right=True).to(torch.int32)
    return segment.index_copy_(0, shared, exact)


def _unique_columns(owners: Tensor) -> Tuple[Tensor, Tensor]:
    """The distinct columns of ``owners`` (K, G) bool, as rows (S, K), and each column's row (G,). Columns of at most
    62 bits are packed into int64 codes (a 1-D unique: a sort of G codes); wider ones go through ``unique(dim=0)``."""
    K = owners.shape[0]
    if K > 62:
        return torch.unique(owners.t(), dim=0, return_inverse=True)
    weights = torch.ones(K, dtype=torch.int64, device=owners.device) << torch.arange(K, device=owners.device)
    codes = (owners.to(torch.int64) * weights[:, None]).sum(dim=0)
    distinct, inverse = torch.unique(codes, return_inverse=True)
    return (distinct[:, None] & weights[None, :]) != 0, inverse


def box_cell_counts(boxes: Tensor, depth: Tensor, valid: Tensor, cell_index: Tensor, n_cells: int,
                    depth_tolerance: float, dtype: torch.dtype = torch.float32, bins: int = 256) -> Optional[Tensor]:
    """How many of each box detection's pixels land in each cell, (K, n_cells) of ``dtype``: the dense write's
    ``object_pixel_weights(...)`` summed per cell, exactly, without a (K, H * W) pass.

    Args:
        boxes: (K, 4) ``x0, y0, x1, y1`` in image pixels.
        depth: (H, W) depth of the frame.
        valid: (H, W) bool, pixels with a return.
        cell_index: (H * W,) int64, each pixel's cell in ``[0, n_cells)`` (-1 where not valid).
        n_cells: cells of the frame.
        depth_tolerance: metres.

    Returns ``None`` when it would not pay (the rectangle grid or the signature table over ``_TABLE_LIMIT``: many
    distinct boxes): the caller then uses the dense path."""
    H, W = depth.shape
    dev = depth.device
    K = int(boxes.shape[0])
    cand = valid.reshape(-1)
    d = torch.where(cand, depth.reshape(-1).to(torch.float32), torch.tensor(float("inf"), device=dev))
    if K == 0 or depth_tolerance < 0 or not bool(torch.isfinite(d.min())):
        return torch.zeros(K, n_cells, dtype=dtype, device=dev)  # no pixel is within a negative tolerance
    in_u, in_v = box_spans(boxes.to(dev), H, W)
    grid = _BoxGrid(in_u, in_v)
    if grid.count * 17 > _TABLE_LIMIT:
        return None
    bins = _grid_bins(grid, bins)
    med, (b, d_lo, d_scale) = _box_medians(d, in_u, in_v, grid, bins)
    lo, hi = band_limits(med, depth_tolerance)
    above = torch.nextafter(hi, torch.tensor(float("inf"), device=dev))  # d < above  <=>  d <= hi
    cuts = torch.unique(torch.cat([lo, above]))  # sorted
    n_seg = cuts.numel() + 1
    seg_lo = torch.searchsorted(cuts, lo, right=True)
    seg_hi = torch.searchsorted(cuts, above, right=True)
    s = torch.arange(n_seg, device=dev)[None, :]
    in_band = (s >= seg_lo[:, None]) & (s < seg_hi[:, None])  # (K, segments): segment s is in object k's band
    # a pixel's class: its rectangle and depth segment (+inf, no return: past every band); the classes present, and
    # which objects own each
    cls = grid.keys(n_seg).add_(_depth_segments(d, b, cuts, d_lo, d_scale, bins))
    present = (torch.bincount(cls, minlength=grid.count * n_seg) > 0).nonzero().squeeze(1)
    owners = grid.member.index_select(1, present // n_seg) & in_band.index_select(1, present % n_seg)  # (K, classes)
    signatures, class_signature = _unique_columns(owners)  # (S, K), (classes,)
    if signatures.shape[0] * n_cells > _TABLE_LIMIT:
        return None
    # key: signature * (cells + 1) + cell + 1, the LUT scaled before the gather; a pixel without a return (cell -1)
    # lands in column 0, dropped (and owns nothing: +inf depth is past every band)
    lut = torch.zeros(grid.count * n_seg, dtype=torch.int32, device=dev)
    lut.index_copy_(0, present, (class_signature * (n_cells + 1) + 1).to(torch.int32))
    keys = lut.index_select(0, cls).add_(cell_index.to(torch.int32))
    per_signature = torch.bincount(keys, minlength=signatures.shape[0] * (n_cells + 1)).view(-1, n_cells + 1)
    per_signature = per_signature[:, 1:]
    counts = signatures.t().to(torch.float64) @ per_signature.to(torch.float64)  # integer sums: exact in float64
    return counts.to(dtype)
