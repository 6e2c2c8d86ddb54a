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
* a pixel's rectangle and depth segment decide which objects own it (its *signature*). A depth bin holding no
  limit lies inside one segment, so the (rectangle, bin) the pixel was histogrammed by gives its signature through
  one table gather; only the pixels in a bin that holds a limit are placed among the limits one by one. The pixels
  are counted per (signature, cell) by one ``bincount``, and a matmul of the signatures (K x S, 0 / 1) with those
  counts gives the (K, cells) counts.

Pixels without a return go to a bin of their own by integer arithmetic (no masked copy of the depth), past every
limit. With ``depth_range`` (the memory's ``(0, max_depth)``) the depths are binned without a pass for their extremes.

Every count is an integer sum (the matmuls in float64, exact on any device): the result equals the dense
computation's exactly. When the grid or the signature table would be too large for this to pay (many distinct boxes),
:func:`box_cell_counts` returns ``None`` and the caller writes densely.

That algorithm saves flops but sizes five tables on the host and launches about 260 kernels. On a GPU, where the
kernels and the host's waits are what cost, the dense write (:class:`DenseBoxSpans`, :func:`box_cell_counts_dense`)
computes the same counts with 16 kernels and 8 more per chunk of boxes, and no host read of its own: per chunk one
(boxes x H * W) pass, each box's median by one ``kthvalue`` of its row. The bound on the medians' ranks that sizes
the rows is read with the frame's cells. The chunks keep its working memory within ``MODEL.MEMORY.BOX_WRITE_MAX_MIB``
(:func:`dense_chunk`; at 640x480 with 100 boxes of up to 320x270 pixels, 3 chunks on a GPU).
A memory's ``box_write`` (``MODEL.MEMORY.BOX_WRITE``) chooses between them (:func:`algorithm`): ``"auto"``, the grid
on CPU and the dense pass on any other device; ``"grid"``; ``"dense"``. Both are exact: they give equal counts.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple, Union

import torch
from torch import Tensor

from . import defaults
from .devices import device_type
from .grid import counts_of, positions_of
from .observations import _bin_holding, box_spans, kth_smallest_per_group

__all__ = ["AUTO_CHOICE_ON", "algorithm", "box_median_depths_on_grid", "band_limits", "box_cell_counts",
           "box_cell_counts_dense", "DenseBoxSpans", "dense_chunk", "selection_bytes",
           "SELECTION_BYTES"]

#: where "auto" chooses each algorithm (:func:`algorithm`), as benchmarks and reports name it
AUTO_CHOICE_ON = {"grid": "CPU", "dense": "CUDA"}

_TABLE_LIMIT = 1 << 22  # most bins of a (rectangle x depth bin) or (signature x cell) table before writing densely


def _changes(held: Tensor) -> Tensor:
    """Where a run of consecutive positions that every row of ``held`` (K, L) holds alike starts, (L,) bool."""
    change = torch.ones(held.shape[1], dtype=torch.bool, device=held.device)
    if held.shape[1] > 1:
        change[1:] = (held[:, 1:] != held[:, :-1]).any(dim=0)
    return change


class _BoxGrid:
    """The rectangles the boxes' intervals cut the image into: ``count`` of them, ``row`` (H,) and ``col`` (W,) each
    pixel row's and column's run (pixel (u, v) is in rectangle ``row[v] * cols + col[u]``), and ``member`` (K, count)
    bool, which rectangles each box holds. The numbers of runs (the tables' sizes) are read on the host in one copy."""

    def __init__(self, in_u: Tensor, in_v: Tensor):
        change_u, change_v = _changes(in_u), _changes(in_v)
        self.cols, rows = torch.stack([change_u.sum(), change_v.sum()]).tolist()
        self.col, self.row = torch.cumsum(change_u, 0) - 1, torch.cumsum(change_v, 0) - 1
        col_first, row_first = positions_of(change_u, self.cols), positions_of(change_v, rows)
        self.count = rows * self.cols
        self.member = (in_v.index_select(1, row_first)[:, :, None]
                       & in_u.index_select(1, col_first)[:, None, :]).reshape(in_u.shape[0], -1)

    def add_rectangles_(self, key: Tensor, scale: int) -> Tensor:
        """``key`` (H * W,) int32 plus every pixel's rectangle times ``scale``, in place (two broadcast passes)."""
        view = key.view(self.row.numel(), self.col.numel())
        view.add_((self.row * (self.cols * scale)).to(torch.int32)[:, None])
        view.add_((self.col * scale).to(torch.int32)[None, :])
        return key


def _depth_scale(d: Tensor, ok: Tensor, depth_range, bins: int) -> Tuple[Union[Tensor, float], Union[Tensor, float]]:
    """``lo`` and ``scale`` of the binning (:func:`_bin_of`): ``bins`` bins between ``depth_range`` (a bound on the
    depths of the pixels with a return; any bound is exact, a tight one leaves fewer pixels per bin), or between the
    extremes of the depths of the pixels ``ok`` when it is ``None``."""
    if depth_range is not None:  # numbers: one scalar each for every pass
        lo, hi = float(depth_range[0]), float(depth_range[1])
        return lo, bins / (hi - lo if math.isfinite(hi - lo) and hi > lo else 1.0)
    inf = torch.full((), float("inf"), dtype=d.dtype, device=d.device)  # filled on the device: no copy
    lo, hi = torch.where(ok, d, inf).min(), torch.where(ok, d, -inf).max()
    lo = torch.where(torch.isfinite(lo), lo, torch.zeros_like(lo)).to(torch.float32)
    span = (hi - lo).to(torch.float32)
    span = torch.where(torch.isfinite(span) & (span > 0), span, torch.ones_like(span))
    return lo, bins / span


def _bin_of(x: Tensor, lo, scale, top: int) -> Tensor:
    """A non-decreasing function of float32 ``x`` into ``[0, top]`` (int32): ``floor((x - lo) scale)`` clamped.
    Comparing bins orders values (a value in a lower bin is smaller), ties aside; the pixels and the band edges are
    binned by this one function (the same two IEEE operations), so their bins compare consistently."""
    return (x - lo).mul_(scale).clamp_(min=0, max=top).to(torch.int32)  # truncation = floor on x >= 0


def _pixel_keys(d: Tensor, ok: Tensor, lo, scale, bins: int, grid: _BoxGrid) -> Tensor:
    """Each pixel's (rectangle, bin), ``rectangle * (bins + 1) + bin`` (int32): the pixels ``ok`` (bool, with a
    return) in bins ``[0, bins - 1]``, the others in bin ``bins`` (whatever their depth: NaN, +-inf or any number),
    by integer arithmetic on the whole image."""
    b = _bin_of(d, lo, scale, bins - 1).sub_(bins).mul_(ok).add_(bins)
    return grid.add_rectangles_(b, bins + 1)


def _box_medians(d: Tensor, key: Tensor, grid: _BoxGrid, bins: int) -> Tuple[Tensor, Tensor]:
    """The exact lower median of the depths with a return in each box (0 for a box without any), and the pixels'
    histogram per (rectangle, bin), (rectangles, bins + 1) int64. ``key`` (H * W,) int32 is each pixel's
    ``rectangle * (bins + 1) + bin`` (:func:`_pixel_keys`). The rectangles' histograms summed per box (a small
    matmul) locate each box's median bin; the rank within it comes from the pixels in the median bin of a box holding
    their rectangle."""
    member = grid.member
    K = member.shape[0]
    dev = d.device
    per_rect = counts_of(key, grid.count * (bins + 1)).view(grid.count, bins + 1)
    # integer counts: exact in float64 on any device (a float32 matmul may run in TF32 on CUDA)
    hist = (member.to(torch.float64) @ per_rect[:, :bins].to(torch.float64)).to(torch.int64)
    n = hist.sum(dim=1)
    rank = torch.div(n - 1, 2, rounding_mode="floor").clamp(min=0)
    med_bin, before = _bin_holding(hist, rank)
    # the (rectangle, bin) pairs holding a median bin of a box over the rectangle: every (box, rectangle) pair adds
    # its membership at (rectangle, the box's median bin)
    pair = (torch.arange(grid.count, device=dev) * (bins + 1))[None, :] + med_bin[:, None]  # (K, rectangles)
    wanted = counts_of(pair.view(-1), grid.count * (bins + 1), member.view(-1)) > 0
    in_wanted = wanted.index_select(0, key)
    # one host read: how many pixels lie in a wanted (rectangle, bin), and how many (box, pixel) pairs of a box's
    # median bin they make (the boxes' counts in their median bins)
    n_pixels, n_pairs = torch.stack([in_wanted.sum(), hist.gather(1, med_bin[:, None]).sum()]).tolist()
    pixels = positions_of(in_wanted, n_pixels)
    pixel_key = key.index_select(0, pixels)
    rect = torch.div(pixel_key, bins + 1, rounding_mode="floor")
    held = member.index_select(1, rect) & ((pixel_key - rect * (bins + 1))[None, :] == med_bin[:, None])
    pair = positions_of(held.view(-1), n_pairs)  # row-major: by box, then pixel (as nonzero lists them)
    k, j = torch.div(pair, max(n_pixels, 1), rounding_mode="floor"), torch.remainder(pair, max(n_pixels, 1))
    # the pairs are few (one bin of `bins` per box): sorted at once, without the selection's rounds (each a host read)
    med = kth_smallest_per_group(d.index_select(0, pixels.index_select(0, j)), k, K, (rank - before).to(torch.int64),
                                 exact_below=1 << 16)
    return med, per_rect


def box_median_depths_on_grid(depth: Tensor, candidates: Tensor, in_u: Tensor, in_v: Tensor,
                              bins: int = 512) -> Tensor:
    """The lower median of the ``candidates`` (H * W,) bool among ``depth`` (H * W,) inside each box (``in_u`` (K, W),
    ``in_v`` (K, H), :func:`box_spans`), exactly; 0 for a box without candidates. Non-candidates may hold any depth;
    candidates must be finite.

    Equal to :func:`detic_memory.memory.observations.box_median_depths` on the boxes' dense (K, H * W) masks, with no
    (K, H * W) pass: per-rectangle histograms (:class:`_BoxGrid`) instead of per-box ones."""
    K = in_u.shape[0]
    if K == 0:
        return torch.zeros(K, dtype=depth.dtype, device=depth.device)
    grid = _BoxGrid(in_u, in_v)
    bins = _grid_bins(grid, bins)
    d = depth.reshape(-1).to(torch.float32)
    lo, scale = _depth_scale(d, candidates, None, bins)
    key = _pixel_keys(d, candidates, lo, scale, bins, grid)
    return _box_medians(d, key, grid, bins)[0].to(depth.dtype)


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
    K = m.numel()
    mm = torch.cat([m, m])  # the lower edges, then the upper ones
    inf = torch.full((K,), float("inf"), device=m.device)
    outward = torch.cat([-inf, inf])
    edge = mm + torch.cat([-inf.new_ones(K), inf.new_ones(K)]) * tolerance  # m - tolerance, m + tolerance
    for _ in range(steps):  # into the band, then out to its edge
        edge = torch.where(_in_band(edge, mm, tolerance), edge, torch.nextafter(edge, -outward))
    for _ in range(steps):
        beyond = torch.nextafter(edge, outward)
        edge = torch.where(_in_band(beyond, mm, tolerance), beyond, edge)
    if bool((_in_band(edge, mm, tolerance) & ~_in_band(torch.nextafter(edge, outward), mm, tolerance)).all()):
        return edge[:K], edge[K:]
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
    return edge[:K], edge[K:]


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
                    depth_tolerance: float, dtype: torch.dtype = torch.float32, bins: int = 512,
                    depth_range: Optional[Tuple[float, float]] = None) -> Optional[Tensor]:
    """How many of each box detection's pixels land in each cell, (K, n_cells) of ``dtype``: the dense write's
    ``object_pixel_weights(...)`` summed per cell, exactly, without a (K, H * W) pass.

    Args:
        boxes: (K, 4) ``x0, y0, x1, y1`` in image pixels.
        depth: (H, W) depth of the frame.
        valid: (H, W) bool, pixels with a return (their depths finite).
        cell_index: (H * W,) integer, each pixel's cell in ``[0, n_cells)``; a pixel without a return may hold any
            value in ``[-1, n_cells]``.
        n_cells: cells of the frame.
        depth_tolerance: metres.
        depth_range: ``(lo, hi)`` metres holding every depth with a return (``(0, max_depth)``), to bin depths
            without a pass for their extremes; any range gives the same counts.

    Returns ``None`` when it would not pay (the rectangle grid or the signature table over ``_TABLE_LIMIT``: many
    distinct boxes): the caller then uses the dense path."""
    H, W = depth.shape
    dev = depth.device
    K = int(boxes.shape[0])
    if K == 0 or depth_tolerance < 0:
        return torch.zeros(K, n_cells, dtype=dtype, device=dev)  # no pixel is within a negative tolerance
    in_u, in_v = box_spans(boxes.to(dev), H, W)
    grid = _BoxGrid(in_u, in_v)
    if grid.count * 17 > _TABLE_LIMIT:
        return None
    bins = _grid_bins(grid, bins)
    d, ok = depth.reshape(-1).to(torch.float32), valid.reshape(-1)
    lo, scale = _depth_scale(d, ok, depth_range, bins)
    key = _pixel_keys(d, ok, lo, scale, bins, grid)  # each pixel's (rectangle, bin)
    med, per_rect = _box_medians(d, key, grid, bins)
    # object k's band is the floats [lo_k, hi_k]; the cuts lo_k and above_k (the float after hi_k) split the depths
    # into segments, and segment s is in band k when lo_k <= its values < above_k
    band_lo, band_hi = band_limits(med, depth_tolerance)
    above = torch.nextafter(band_hi, torch.full_like(band_hi, float("inf")))
    # sorted, repeats kept (no host read of how many differ): between two equal cuts lies an empty segment, which
    # no pixel is placed in (a pixel's segment is the number of cuts at or below its depth) and which adds nothing
    cuts = torch.sort(torch.cat([band_lo, above])).values
    n_seg = cuts.numel() + 1
    s = torch.arange(n_seg, device=dev)[None, :]
    in_band = ((s >= torch.searchsorted(cuts, band_lo, right=True)[:, None])
               & (s < torch.searchsorted(cuts, above, right=True)[:, None]))  # (K, segments)
    # each pixel's segment, the number of cuts at or below its depth (a pixel without a return: past every cut, in
    # the last segment, which is in no band), and its class (rectangle, segment); the classes holding pixels
    rect = torch.div(key, bins + 1, rounding_mode="floor").to(torch.int64)
    pixel_class = rect.mul_(n_seg).add_(torch.searchsorted(cuts, torch.where(ok, d, float("inf")), right=True))
    present = (counts_of(pixel_class, grid.count * n_seg) > 0).nonzero().squeeze(1)
    owners = grid.member.index_select(1, present // n_seg) & in_band.index_select(1, present % n_seg)  # (K, classes)
    signatures, class_signature = _unique_columns(owners)  # (S, K), (classes,)
    stride = n_cells + 2  # a signature's columns: cell + 1, so that cells -1 and n_cells (no return) are dropped
    if signatures.shape[0] * stride > _TABLE_LIMIT:
        return None
    class_key = torch.zeros(grid.count * n_seg, dtype=torch.int32, device=dev)
    class_key.index_copy_(0, present, (class_signature * stride + 1).to(torch.int32))
    keys = class_key.index_select(0, pixel_class).add_(cell_index.to(torch.int32))
    per_signature = counts_of(keys, signatures.shape[0] * stride).view(-1, stride)
    per_signature = per_signature[:, 1:n_cells + 1]
    counts = signatures.t().to(torch.float64) @ per_signature.to(torch.float64)  # integer sums: exact in float64
    return counts.to(dtype)


def algorithm(device, choice: str = defaults.BOX_WRITE) -> str:
    """The algorithm the box write runs on ``device`` for ``choice`` (one of :data:`~.defaults.BOX_WRITES`):
    ``"grid"`` (:func:`box_cell_counts`) or ``"dense"`` (:func:`box_cell_counts_dense`) as named, ``"auto"`` resolved
    to ``"grid"`` on CPU (fewer flops, where flops are what costs) and ``"dense"`` on any other device (a fixed number
    of kernels and no host read, where kernel launches and host-device syncs are what costs)."""
    if choice not in defaults.BOX_WRITES:
        raise ValueError(f"box_write must be one of {defaults.BOX_WRITES} (MODEL.MEMORY.BOX_WRITE), got {choice!r}")
    if choice != "auto":
        return choice
    return "grid" if torch.device(device).type == "cpu" else "dense"


#: bytes a pixel of a box holds while the dense write selects the box's median (``kthvalue``), by device type: the
#: float32 value alone where the selection reads its input in place (CUDA's radix select); on CPU also the copy
#: that ``kthvalue`` partitions and its int64 indices
SELECTION_BYTES = {"cpu": 16}
_SELECTION_BYTES_ELSEWHERE = 4
_HALVES_EXACT = 1 << 23  # float32 holds every half-integer below it


def selection_bytes(device) -> int:
    """Bytes per (box, pixel) of the dense write's median selection on ``device`` (:data:`SELECTION_BYTES`; a
    benchmark may size them as on another device type: :func:`~detic_memory.memory.devices.runs_as_on`)."""
    return SELECTION_BYTES.get(device_type(device), _SELECTION_BYTES_ELSEWHERE)


def dense_chunk(boxes: int, pixels: int, pad: int, n_cells: int, side: int, index_bytes: int, device,
                max_mib: float = defaults.BOX_WRITE_MAX_MIB) -> int:
    """How many boxes :meth:`DenseBoxSpans.cell_counts` takes at once so that its working memory stays within
    ``max_mib`` MiB: what every chunk shares (the frame's depths, the cell index, the counts, the boxes' spans) and,
    per box, a row of ``pixels + pad`` values at :func:`selection_bytes` each. At least one box; the chunks are
    then evened out (``ceil(boxes / chunks)`` each)."""
    shared = 4 * pixels + index_bytes * pixels + 4 * boxes * (n_cells + 1) + 5 * boxes * 2 * side + 8 * boxes
    row = (pixels + pad) * selection_bytes(device)
    most = max(1, min(boxes, (max_mib * 2 ** 20 - shared) // row))
    most = int(most) if math.isfinite(most) else boxes
    chunks = -(-boxes // most)
    return -(-boxes // chunks)


class DenseBoxSpans:
    """What the dense box write (:meth:`cell_counts`) takes of a frame's boxes before the frame's host read: each
    box's columns and rows, and how many of its pixels have a return. :attr:`most` (a device int64 scalar), the most
    pixels with a return in any box, bounds the rank of every box's median: read on the host with the frame's other
    counts, it sizes the selection's rows and so the chunks of boxes.

    Args:
        boxes: (N, 4) ``x0, y0, x1, y1`` in image pixels; pixel (u, v) is inside when ``x0 <= u + 0.5 <= x1`` and
            ``y0 <= v + 0.5 <= y1`` (:func:`~detic_memory.memory.observations.box_spans`, float32).
        valid: (H, W) bool, the pixels with a return.
    """

    def __init__(self, boxes: Tensor, valid: Tensor, kept: Optional[Tensor] = None):
        H, W = valid.shape
        dev = valid.device
        self.valid = valid
        boxes = boxes.to(device=dev, dtype=torch.float32)
        centres = torch.arange(0.5, max(H, W), dtype=torch.float32, device=dev)  # u + 0.5 and v + 0.5 (exact)
        #: (N, 2, max(W, H)) bool: the columns each box holds (the first W), then its rows (the first H)
        self.inside = (centres >= boxes[:, 0:2, None]) & (centres <= boxes[:, 2:4, None])
        # rows @ valid @ columns: sums of 0 / 1, exact in float32 below 2^24 pixels (in TF32 too, which rounds only
        # the inputs), in float64 beyond
        exact = torch.float32 if H * W < 1 << 24 else torch.float64
        ones = self.inside.to(exact)
        #: (N,) the pixels with a return in each box
        self.returns = (ones[:, 1, :H] @ valid.to(exact)).mul_(ones[:, 0, :W]).sum(dim=1)
        #: the most pixels with a return in a box (int64, on the device; 0 without boxes), over the boxes ``kept``
        #: (bool (N,)) when given
        most = self.returns if kept is None else torch.where(kept.to(dev), self.returns, 0)
        self.most = (most.amax() if boxes.shape[0] else most.new_zeros(())).to(torch.int64)

    def pad(self, most: Optional[int] = None) -> int:
        """The entries a row takes after its pixels: ``C + 1``, C = (most - 1) // 2 (``most``: :attr:`most` as read
        on the host, read here when ``None``)."""
        return max(int(self.most if most is None else most) - 1, 0) // 2 + 1

    def boxes_per_chunk(self, boxes: int, n_cells: int, index_bytes: int, most: Optional[int] = None,
                        max_mib: float = defaults.BOX_WRITE_MAX_MIB) -> int:
        """How many of ``boxes`` boxes :meth:`cell_counts` takes at once (:func:`dense_chunk`), with a cell index of
        ``index_bytes`` per pixel."""
        H, W = self.valid.shape
        return dense_chunk(boxes, H * W, self.pad(most), n_cells, self.inside.shape[2], index_bytes,
                           self.valid.device, max_mib)

    def cell_counts(self, depth: Tensor, cell_index: Tensor, n_cells: int, depth_tolerance: float,
                    dtype: torch.dtype = torch.float32, keep: Optional[Tensor] = None, most: Optional[int] = None,
                    max_mib: float = defaults.BOX_WRITE_MAX_MIB) -> Tensor:
        """How many of each box's pixels land in each cell, (K, n_cells) of ``dtype``: :func:`box_cell_counts`'s
        counts, for the boxes ``keep`` (indices; all when ``None``), with a fixed number of kernels per chunk of
        boxes and no host read. ``depth`` (H, W); ``cell_index`` (H * W,) integer, each pixel's cell in
        ``[0, n_cells]`` (``n_cells``, or any cell, for a pixel without a return: the write's convention).
        ``most``: :attr:`most` as read on the host (read here when ``None``). The boxes go in chunks whose working
        memory stays within ``max_mib`` MiB (:func:`dense_chunk`).

        Each box's row holds the depths of its pixels with a return and +inf elsewhere. Its lower median, the r-th
        smallest (r = (n - 1) // 2 of its n depths), is the (C + 1)-th smallest (C = (most - 1) // 2, at least
        every r) of the row followed by C - r entries -inf and +inf after them: one ``kthvalue`` for the chunk, the
        exact value (a box without depth gets -inf, and its row owns nothing). A pixel is the object's where
        ``|d - median| <= tolerance`` in float32 (the +inf entries fail it), and the 0 / 1 results are summed per
        cell by one ``index_add_`` (integer sums, exact in any order)."""
        H, W = self.valid.shape
        P = H * W
        dev = depth.device
        inside, returns = self.inside, self.returns
        if keep is not None:
            inside, returns = inside.index_select(0, keep), returns.index_select(0, keep)
        K = int(inside.shape[0])
        if K == 0 or P == 0 or depth_tolerance < 0:
            return torch.zeros(K, n_cells, dtype=dtype, device=dev)  # no pixel is within a negative tolerance
        most = int(self.most if most is None else most)  # the one host read when not given
        C = self.pad(most) - 1
        # +inf where a box does not reach (added to the depths), +0 where it does (which leaves a depth as it is)
        beyond = torch.where(inside, 0.0, math.inf).to(torch.float32)  # float32 whatever the default dtype
        d = torch.where(self.valid.reshape(-1), depth.reshape(-1).to(torch.float32), math.inf)
        # the pad: entry j of a row holding n depths is -inf where 2 (C - j) + 1 / 2 > n, C - r entries (C + 1 for
        # n = 0), +inf elsewhere; lerp(key, n, inf) = key + inf (n - key) is that sign (n - key is never 0). The
        # halves stay exact in float32 below 2^23
        wide = torch.float64 if 2 * C + 1 >= _HALVES_EXACT else torch.float32
        key = torch.arange(2 * C + 0.5, 0.0, -2.0, dtype=wide, device=dev)  # C + 1 entries: 2 (C - j) + 1 / 2
        returns = returns.to(wide)
        # compared in float32: a tolerance past the largest float32 would become +inf there, and +inf <= +inf would
        # own the +inf entries (NaN owns nothing, as the test reads)
        tolerance = min(depth_tolerance, torch.finfo(torch.float32).max)  # min(nan, x) is nan
        counts = torch.zeros(K, n_cells + 1, dtype=torch.float32, device=dev)
        step = self.boxes_per_chunk(K, n_cells, cell_index.element_size(), most, max_mib)
        buf = torch.empty(step, P + C + 1, dtype=torch.float32, device=dev)
        for k0 in range(0, K, step):
            k1 = min(k0 + step, K)
            rows = buf[:k1 - k0, :P]
            torch.add(d.view(1, H, W), beyond[k0:k1, 1, :H, None], out=rows.view(k1 - k0, H, W))
            rows.view(k1 - k0, H, W).add_(beyond[k0:k1, 0, None, :W])
            torch.lerp(key[None, :], returns[k0:k1, None], math.inf, out=buf[:k1 - k0, P:])
            med = torch.kthvalue(buf[:k1 - k0], C + 1, dim=1).values
            rows.sub_(med[:, None]).abs_().le_(tolerance)  # 1 / 0
            counts[k0:k1].index_add_(1, cell_index, rows)
        return counts[:, :n_cells].to(dtype)


def box_cell_counts_dense(boxes: Tensor, depth: Tensor, valid: Tensor, cell_index: Tensor, n_cells: int,
                          depth_tolerance: float, dtype: torch.dtype = torch.float32,
                          max_mib: float = defaults.BOX_WRITE_MAX_MIB) -> Tensor:
    """:func:`box_cell_counts` (the same arguments; no ``depth_range``, and never ``None``) by passes over (boxes x
    pixels) (:class:`DenseBoxSpans`), with one host read (:attr:`DenseBoxSpans.most`). A memory's write reads it with
    the frame's cells instead, in the same copy."""
    spans = DenseBoxSpans(boxes, valid)
    return spans.cell_counts(depth, cell_index.clamp(min=0), n_cells, depth_tolerance, dtype, max_mib=max_mib)
