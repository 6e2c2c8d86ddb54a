"""``MemoryState``: the growable sparse ground-plane grid of one stream (one explored scene).

Storage is proportional to the observed area, not to a bounding square of the path:

* a **cell table** with one row per observed cell: ``keys`` (int64 cell key, see
  :func:`detic_memory.memory.grid.cell_keys`), ``counts`` (the view count V, int64), ``feature_index`` (row in the
  feature table, or -1 when nothing was ever written to the cell) and ``last_seen`` (int64, the value of the state's
  frame counter ``frame`` at the last frame that viewed the cell; 0 for a cell no frame has viewed);
* a **feature table** ``features`` (rows x feature_dim) holding M (object memories: only for cells where an
  object was written; pixel memory: the GRU hidden state of every touched cell), plus optional per-row
  auxiliary columns (e.g. the explicit memory's cached class label).

Both tables grow by amortised doubling of a capacity buffer (the cell table up to ``max_cells`` rows).  A key always
means the same (i, j) cell, and growth never changes earlier cells.  Lookup is vectorised: a sorted copy of the keys
with their rows, searched with :func:`torch.searchsorted`; inserting k new keys merges them in O(n + k).

``frame`` counts the frames the state has viewed (each :meth:`MemoryState.observe` with at least one cell, i.e. each
frame of a memory's write that sees something); the cells of the i-th such frame get ``last_seen = i``.

**Capacity.** At most ``max_cells`` cells.  A write whose new cells would pass it does what ``on_full`` says:

* ``"error"``: raises :class:`MemoryCapacityError` naming the limit; the state is unchanged;
* ``"evict"``: first drops, in one batch, the cells seen least recently among those the frame does not view: the
  write's shortfall (``num_cells + new cells - max_cells``) plus ``round(evict_fraction * max_cells)`` more, so that
  the following writes find room (fewer when fewer cells lie outside the frame).  Cells are ranked by ``last_seen``,
  ties by row (the cell first inserted goes first).  Eviction removes the cells' rows and their feature rows (features
  and aux fields) and compacts both tables: the surviving rows keep their relative order and their values bit for bit,
  and the freed rows are reused.

A frame that alone views more than ``max_cells`` cells cannot be written whole: with ``"evict"`` the memories skip
it (:meth:`MemoryState.skip_frame_over_capacity`: nothing written, the frame counted in ``frames_over_capacity``) and
the run goes on; with ``"error"``, and for a direct :meth:`MemoryState.insert`, it raises
:class:`MemoryCapacityError`, the state unchanged.

Row indices never change except by an eviction's compaction.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

import torch
from torch import Tensor

from . import defaults

__all__ = ["MemoryState", "MemoryCapacityError"]

_STATE_VERSION = 1
_MIN_CAPACITY = 256


def _resolve_device(device) -> torch.device:
    """``"cuda"`` -> ``cuda:<current>``, so that devices compare equal to tensors' devices."""
    if device is None:
        return torch.device("cpu")
    return torch.empty(0, device=device).device


class MemoryCapacityError(RuntimeError):
    """Raised when a write would exceed a state's ``max_cells`` (always with ``on_full="error"``; with ``"evict"``
    when one frame alone views more cells)."""


def _kept_rows(keep: Tensor, count: int):
    """For ``keep`` (n,) bool holding ``count`` True: the indices of the True entries in order (count,), and each
    entry's position among them (n,), -1 where False.  No host sync (``count`` is given)."""
    order = torch.sort(keep.logical_not().to(torch.int8), stable=True).indices[:count]
    position = torch.where(keep, torch.cumsum(keep, 0) - 1, torch.full(keep.shape, -1, dtype=torch.int64,
                                                                      device=keep.device))
    return order, position


class MemoryState:
    """Sparse, growable memory of one stream.  Create it with ``memory.init_state()``.

    Attributes (first ``num_cells`` / ``num_feature_rows`` rows are meaningful):
        keys (cap,) int64, counts (cap,) int64, feature_index (cap,) int64, last_seen (cap,) int64,
        features (fcap, feature_dim), aux: dict name -> (fcap,) tensor; ``frame`` (int) the frames viewed.

    ``on_full`` (``"evict"`` or ``"error"``) and ``evict_fraction`` (in [0, 1]) say what a write past ``max_cells``
    does (see the module's docstring).
    """

    def __init__(
        self,
        feature_dim: int,
        cell_size: float = defaults.CELL_SIZE,
        up_axis: str = defaults.UP_AXIS,
        max_cells: int = defaults.MAX_CELLS,
        device=None,
        dtype: torch.dtype = torch.float32,
        aux_fields: Optional[Dict[str, torch.dtype]] = None,
        kind: str = "",
        on_full: str = defaults.ON_FULL,
        evict_fraction: float = defaults.EVICT_FRACTION,
    ):
        if max_cells < 1:
            raise ValueError(f"max_cells must be >= 1, got {max_cells}")
        if on_full not in defaults.ON_FULL_MODES:
            raise ValueError(f"on_full={on_full!r}: expected one of {defaults.ON_FULL_MODES}")
        if not 0 <= evict_fraction <= 1:
            raise ValueError(f"evict_fraction must be in [0, 1], got {evict_fraction}")
        self.on_full = str(on_full)
        self.evict_fraction = float(evict_fraction)
        self.feature_dim = int(feature_dim)
        self.cell_size = float(cell_size)
        self.up_axis = str(up_axis)
        self.max_cells = int(max_cells)
        self.kind = str(kind)
        self.device = _resolve_device(device)
        self.dtype = dtype
        self.aux_fields = dict(aux_fields or {})
        self.meta: Dict[str, str] = {}
        self.reset()

    # ------------------------------------------------------------------------------------------------ basics
    def reset(self) -> "MemoryState":
        """Forget everything (keeps configuration, device and dtype)."""
        dev = self.device
        cap = min(_MIN_CAPACITY, self.max_cells)
        self.num_cells = 0
        self.num_feature_rows = 0
        self.frame = 0
        self.frames_over_capacity = 0  # frames not written: alone they view more than max_cells cells
        self.cells_evicted = 0  # cells dropped to make room, since the state was made or reset
        self.keys = torch.zeros(cap, dtype=torch.int64, device=dev)
        self.counts = torch.zeros(cap, dtype=torch.int64, device=dev)
        self.feature_index = torch.full((cap,), -1, dtype=torch.int64, device=dev)
        self.last_seen = torch.zeros(cap, dtype=torch.int64, device=dev)
        self.features = torch.zeros(_MIN_CAPACITY, self.feature_dim, dtype=self.dtype, device=dev)
        self.aux = {k: torch.zeros(_MIN_CAPACITY, dtype=dt, device=dev) for k, dt in self.aux_fields.items()}
        self.sorted_keys = torch.zeros(0, dtype=torch.int64, device=dev)
        self.sorted_rows = torch.zeros(0, dtype=torch.int64, device=dev)
        self.meta = {}
        return self

    def __len__(self) -> int:
        return self.num_cells

    def __repr__(self) -> str:
        return (
            f"MemoryState(kind={self.kind!r}, cells={self.num_cells}, feature_rows={self.num_feature_rows}, "
            f"feature_dim={self.feature_dim}, cell_size={self.cell_size}, up_axis={self.up_axis!r}, "
            f"device={self.device}, dtype={self.dtype})"
        )

    @property
    def observed_area_m2(self) -> float:
        return self.num_cells * self.cell_size * self.cell_size

    def nbytes(self) -> int:
        """Bytes of tensor storage held (capacity buffers included)."""
        ts = [self.keys, self.counts, self.feature_index, self.last_seen, self.features, self.sorted_keys,
              self.sorted_rows]
        ts += list(self.aux.values())
        return int(sum(t.numel() * t.element_size() for t in ts))

    # ------------------------------------------------------------------------------------------------ lookup
    def lookup(self, keys: Tensor) -> Tensor:
        """Row of each key (any shape), -1 for cells never observed."""
        if self.num_cells == 0 or keys.numel() == 0:
            return torch.full_like(keys, -1, dtype=torch.int64)
        sk = self.sorted_keys
        pos = torch.searchsorted(sk, keys.reshape(-1)).clamp_(max=sk.numel() - 1)
        found = sk[pos] == keys.reshape(-1)
        rows = torch.where(found, self.sorted_rows[pos], torch.full_like(pos, -1))
        return rows.view(keys.shape)

    def insert(self, keys: Tensor) -> Tensor:
        """Rows of ``keys`` (1-D, unique), adding the cells not yet present (new rows after the existing ones, in input
        order; V = 0, no feature row, ``last_seen`` 0).  When the new cells would pass ``max_cells``, ``on_full``
        decides: ``"evict"`` first evicts cells not in ``keys`` (the least recently seen; the rows of the cells kept
        may move down, see the module's docstring), ``"error"`` raises :class:`MemoryCapacityError`.  Raises it either
        way, leaving the state unchanged, when ``keys`` alone are more than ``max_cells``.

        Returns (k,) int64 rows."""
        rows = self.lookup(keys)
        missing = rows < 0
        k = int(missing.sum())  # the one host read of a write: how many rows the cell table grows by
        if k == 0:
            return rows
        n = self.num_cells
        if n + k > self.max_cells:
            in_frame = int(keys.numel())
            if self.on_full == "error" or in_frame > self.max_cells:
                evicting = "" if self.on_full == "error" else (
                    f"; evicting every other cell cannot make room: the frame alone views {in_frame} cells")
                raise MemoryCapacityError(
                    f"spatial memory is full: writing this frame needs {n + k} observed cells but "
                    f"max_cells={self.max_cells} (cell_size={self.cell_size} m, i.e. "
                    f"{self.max_cells * self.cell_size ** 2:.0f} m^2){evicting}. Raise MODEL.MEMORY.MAX_CELLS (the "
                    "memory's max_cells), set MODEL.MEMORY.ON_FULL evict (old cells make room; a frame larger than "
                    "the cap is skipped), use a larger MODEL.MEMORY.CELL_SIZE, or reset the memory."
                )
            shortfall = n + k - self.max_cells
            count = min(n - (in_frame - k), shortfall + self.evict_headroom)
            new_row = self._evict_least_recent(rows, count)
            rows = torch.where(missing, rows, new_row.index_select(0, rows.clamp(min=0)))
            n = self.num_cells
        self._reserve_cells(n + k)
        dev = keys.device
        # the new keys in input order, by index arithmetic: the j-th missing key goes to row n + j (the rows past
        # num_cells hold V = 0, no feature row and last_seen 0 already: growth fills them so, eviction resets them)
        slot = torch.cumsum(missing, 0).mul_(missing)  # j + 1 for the j-th missing key, 0 for the others
        rows = torch.where(missing, slot + (n - 1), rows)
        new_keys = keys.new_empty(k + 1).index_copy_(0, slot, keys)[1:]  # slot 0: the others' dump
        self.keys[n : n + k] = new_keys
        # merge the (sorted) new keys into the sorted table in O(n + k): a key's place is its rank among both
        sorted_new, order = torch.sort(new_keys)
        pos_new = torch.searchsorted(self.sorted_keys, sorted_new) + torch.arange(k, device=dev)
        pos_old = torch.searchsorted(sorted_new, self.sorted_keys) + torch.arange(n, device=dev)
        merged_k = torch.empty(n + k, dtype=torch.int64, device=dev)
        merged_r = torch.empty(n + k, dtype=torch.int64, device=dev)
        merged_k.index_copy_(0, pos_old, self.sorted_keys).index_copy_(0, pos_new, sorted_new)
        merged_r.index_copy_(0, pos_old, self.sorted_rows).index_copy_(0, pos_new, order + n)
        self.sorted_keys, self.sorted_rows = merged_k, merged_r
        self.num_cells = n + k
        return rows

    def skip_frame_over_capacity(self, num_keys: int) -> bool:
        """True, and the frame counted in ``frames_over_capacity``, when ``on_full`` is ``"evict"`` and a frame
        viewing ``num_keys`` cells views more than ``max_cells``: evicting every other cell cannot make room, and the
        memory's write leaves the frame out (the state unchanged but for the count). False otherwise (with
        ``"error"`` the write goes on and :meth:`insert` raises)."""
        if self.on_full != "evict" or int(num_keys) <= self.max_cells:
            return False
        self.frames_over_capacity += 1
        return True

    def observe(self, keys: Tensor) -> Tensor:
        """One frame's view of the cells ``keys`` (1-D, unique): :meth:`insert` them, then ``V += 1`` on each, count
        the frame (``frame += 1``) and set their ``last_seen`` to it.  No keys: nothing changes (no frame counted).

        Returns their (k,) int64 rows."""
        if keys.numel() == 0:
            return torch.zeros(0, dtype=torch.int64, device=keys.device)
        rows = self.insert(keys)
        self.counts.index_add_(0, rows, torch.ones_like(rows))  # rows unique
        self.frame += 1
        self.last_seen.index_fill_(0, rows, self.frame)
        return rows

    @property
    def evict_headroom(self) -> int:
        """Cells an eviction drops beyond a write's shortfall: ``evict_fraction * max_cells``, rounded half up."""
        return int(math.floor(self.evict_fraction * self.max_cells + 0.5))

    # ------------------------------------------------------------------------------------------------ eviction
    def _evict_least_recent(self, protected: Tensor, count: int) -> Tensor:
        """Evict the ``count`` cells of lowest ``last_seen`` (ties: lowest row first) among the rows not in
        ``protected`` (rows; -1 entries ignored), of which there must be at least ``count``.  Returns the old -> new
        row map (num_cells,), -1 for the evicted rows."""
        n = self.num_cells
        rank = torch.cat([self.last_seen[:n], self.last_seen.new_zeros(1)])  # entry n: where -1 rows point
        rank.index_fill_(0, torch.where(protected >= 0, protected, torch.full_like(protected, n)),
                         torch.iinfo(torch.int64).max)
        order = torch.sort(rank[:n], stable=True).indices  # stable: equal last_seen in row order
        keep = torch.ones(n, dtype=torch.bool, device=rank.device)
        keep.index_fill_(0, order[:count], False)
        self.cells_evicted += int(count)
        return self._compact(keep, n - count)

    def _compact(self, keep: Tensor, n_keep: int) -> Tensor:
        """Keep only the cells ``keep`` (num_cells,) bool, ``n_keep`` of them, and their feature rows: both tables
        compacted, the rows kept in their relative order with their values unchanged, the sorted lookup table
        rebuilt.  Returns the old -> new row map (num_cells,), -1 for the rows dropped."""
        n, m = self.num_cells, self.num_feature_rows
        dev = self.keys.device
        kept, new_row = _kept_rows(keep, n_keep)
        fi = self.feature_index[:n].index_select(0, kept)
        has = fi >= 0
        # the feature rows of the kept cells (each feature row belongs to one cell)
        held = torch.zeros(m + 1, dtype=torch.bool, device=dev)
        held.index_fill_(0, torch.where(has, fi, torch.full_like(fi, m)), True)
        held = held[:m]
        m_keep = int(held.sum())
        kept_f, new_frow = _kept_rows(held, m_keep)
        new_frow = torch.cat([new_frow, new_frow.new_full((1,), -1)])  # row m: none
        fi = new_frow.index_select(0, torch.where(has, fi, torch.full_like(fi, m)))
        for name, value in (("keys", 0), ("counts", 0), ("feature_index", -1), ("last_seen", 0)):
            t = getattr(self, name)
            t[:n_keep] = fi if name == "feature_index" else t[:n].index_select(0, kept)
            t[n_keep:n] = value
        # out of place: the pixel memory's features may carry autograd history
        fcap = self.features.shape[0]
        self.features = torch.cat([self.features.index_select(0, kept_f),
                                   self.features.new_zeros((fcap - m_keep,) + tuple(self.features.shape[1:]))])
        self.aux = {k: torch.cat([v.index_select(0, kept_f), v.new_zeros(fcap - m_keep)]) for k, v in self.aux.items()}
        sorted_kept, _ = _kept_rows(keep.index_select(0, self.sorted_rows), n_keep)
        self.sorted_keys = self.sorted_keys.index_select(0, sorted_kept)
        self.sorted_rows = new_row.index_select(0, self.sorted_rows.index_select(0, sorted_kept))
        self.num_cells, self.num_feature_rows = n_keep, m_keep
        return new_row

    def ensure_feature_rows(self, rows: Tensor, missing: Optional[int] = None) -> Tensor:
        """Feature-table rows of cell ``rows`` (1-D, unique), allocating zero rows where missing (in the order of
        ``rows``). ``missing``: how many of the cells have none, when the caller knows it (else it is read from the
        device: the feature table's buffers are sized on the host)."""
        frows = self.feature_index.index_select(0, rows)
        absent = frows < 0
        k = int(absent.sum()) if missing is None else int(missing)
        if k == 0:
            return frows
        m = self.num_feature_rows
        self._reserve_features(m + k)
        frows = torch.where(absent, torch.cumsum(absent, 0).add_(m - 1), frows)
        self.feature_index.index_copy_(0, rows, frows)  # the cells that had a row keep it
        self.num_feature_rows = m + k
        return frows

    # ------------------------------------------------------------------------------------------------ growth
    def _grow(self, t: Tensor, cap: int, fill=0) -> Tensor:
        shape = (cap,) + tuple(t.shape[1:])
        out = torch.full(shape, fill, dtype=t.dtype, device=t.device)
        out[: t.shape[0]] = t  # differentiable copy when t carries a graph
        return out

    def _reserve_cells(self, needed: int) -> None:
        cap = self.keys.shape[0]
        if needed <= cap:
            return
        new_cap = min(max(needed, 2 * cap), self.max_cells)
        self.keys = self._grow(self.keys, new_cap)
        self.counts = self._grow(self.counts, new_cap)
        self.feature_index = self._grow(self.feature_index, new_cap, fill=-1)
        self.last_seen = self._grow(self.last_seen, new_cap)

    def _reserve_features(self, needed: int) -> None:
        cap = self.features.shape[0]
        if needed <= cap:
            return
        new_cap = max(needed, min(2 * cap, self.max_cells))  # a cell holds at most one feature row
        self.features = self._grow(self.features, new_cap)
        self.aux = {k: self._grow(v, new_cap) for k, v in self.aux.items()}

    # ------------------------------------------------------------------------------------------------ copies
    def clone(self) -> "MemoryState":
        """Independent copy (tensors cloned; autograd history, if any, is kept)."""
        other = MemoryState.__new__(MemoryState)
        other.__dict__.update(self.__dict__)
        for name in ("keys", "counts", "feature_index", "last_seen", "features", "sorted_keys", "sorted_rows"):
            setattr(other, name, getattr(self, name).clone())
        other.aux = {k: v.clone() for k, v in self.aux.items()}
        other.aux_fields = dict(self.aux_fields)
        other.meta = dict(self.meta)
        return other

    # ------------------------------------------------------------------------------------------------ arithmetic
    def _check_same_grid(self, other: "MemoryState", what: str) -> None:
        if self.aux_fields or other.aux_fields:
            raise ValueError(f"{what}: a memory with cached per-cell fields ({sorted(self.aux_fields)}) cannot be "
                             "subtracted; only the implicit object memory's (M, V) can")
        if (other.feature_dim, other.up_axis) != (self.feature_dim, self.up_axis) or not math.isclose(
                other.cell_size, self.cell_size, rel_tol=0, abs_tol=1e-12):
            raise ValueError(f"{what}: the states have different grids or feature sizes")

    def difference(self, earlier: "MemoryState") -> "MemoryState":
        """What was written into this state since it was ``earlier`` (a copy taken before; ``M`` and ``V`` only
        grow): a new, compact state with ``V - V_earlier`` and ``M - M_earlier`` on the cells viewed since, their
        ``last_seen`` this state's and its ``frame`` this state's (frame numbers stay those of this state's history).
        A ValueError when ``earlier`` is not an earlier copy, which includes a state that evicted cells since."""
        self._check_same_grid(earlier, "difference")
        n = self.num_cells
        keys = self.keys[:n]
        before = earlier.lookup(keys)
        known = before >= 0
        b = before.clamp(min=0)
        counts = self.counts[:n] - torch.where(known, earlier.counts[b], torch.zeros_like(b))
        if bool((counts < 0).any()) or earlier.num_cells > int(known.sum()):
            raise ValueError("difference: the earlier state is not an earlier copy of this one")
        fi = self.feature_index[:n]
        fb = torch.where(known, earlier.feature_index[b], torch.full_like(b, -1))
        M = torch.zeros(n, self.feature_dim, dtype=self.dtype, device=self.device)
        M[fi >= 0] = self.features[fi[fi >= 0]]
        M[fb >= 0] -= earlier.features[fb[fb >= 0]].to(self.dtype)
        seen = counts > 0  # a cell written since was viewed since (a write counts a view of every seen cell)
        out = MemoryState(self.feature_dim, self.cell_size, self.up_axis, self.max_cells, self.device, self.dtype,
                          kind=self.kind, on_full=self.on_full, evict_fraction=self.evict_fraction)
        rows = out.insert(keys[seen])
        out.counts[rows] = counts[seen]
        out.last_seen[rows] = self.last_seen[:n][seen]
        out.frame = self.frame
        written = (fi[seen] >= 0) & (M[seen] != 0).any(dim=1)
        frows = out.ensure_feature_rows(rows[written])
        out.features[frows] = M[seen][written]
        return out

    def subtract(self, part: "MemoryState") -> "MemoryState":
        """A new state: this one without ``part`` (e.g. a scene's memory without what one of its episodes wrote,
        ``part`` from :meth:`difference`): ``V - V_part`` and ``M - M_part``; a cell left with no view holds no
        feature and has ``last_seen`` 0 (it is the first to be evicted). The other cells keep this state's
        ``last_seen`` (the part's frames may have been their latest views: the frame counter is not rewound), and the
        state its ``frame``."""
        self._check_same_grid(part, "subtract")
        out = self.clone()
        k = part.num_cells
        if k == 0:
            return out
        rows = out.lookup(part.keys[:k])
        if bool((rows < 0).any()):
            raise ValueError("subtract: the part has cells this state never observed")
        counts = out.counts[rows] - part.counts[:k]
        if bool((counts < 0).any()):
            raise ValueError("subtract: the part has more views of a cell than this state")
        out.counts[rows] = counts
        pf = part.feature_index[:k]
        has = pf >= 0
        of = out.feature_index[rows[has]]
        if bool((of < 0).any()):
            raise ValueError("subtract: the part has features on cells where this state has none")
        out.features[of] -= part.features[pf[has]].to(out.dtype)
        unviewed = rows[counts == 0]
        empty = out.feature_index[unviewed]
        out.features[empty[empty >= 0]] = 0  # rounding leftovers of cells only the part saw
        out.last_seen[unviewed] = 0
        return out

    def to(self, device=None, dtype: Optional[torch.dtype] = None) -> "MemoryState":
        """Move to ``device`` (and cast features to ``dtype``) **in place**; returns ``self``."""
        if device is not None:
            self.device = _resolve_device(device)
        if dtype is not None:
            self.dtype = dtype
        for name in ("keys", "counts", "feature_index", "last_seen", "sorted_keys", "sorted_rows"):
            setattr(self, name, getattr(self, name).to(self.device))
        self.features = self.features.to(device=self.device, dtype=self.dtype)
        self.aux = {k: v.to(self.device) for k, v in self.aux.items()}
        return self

    def detach_(self) -> "MemoryState":
        """Cut autograd history (call between training steps of the differentiable pixel memory)."""
        self.features = self.features.detach()
        self.aux = {k: v.detach() for k, v in self.aux.items()}
        return self

    # ------------------------------------------------------------------------------------------------ (de)serialise
    def state_dict(self) -> dict:
        """Plain tensors (on CPU, only the used rows) and ints/floats/strings; ``torch.save``-able."""
        n, m = self.num_cells, self.num_feature_rows
        sd = {
            "version": _STATE_VERSION,
            "kind": self.kind,
            "feature_dim": self.feature_dim,
            "cell_size": self.cell_size,
            "up_axis": self.up_axis,
            "max_cells": self.max_cells,
            "dtype": str(self.dtype).replace("torch.", ""),
            "keys": self.keys[:n].detach().cpu().clone(),
            "counts": self.counts[:n].detach().cpu().clone(),
            "feature_index": self.feature_index[:n].detach().cpu().clone(),
            "last_seen": self.last_seen[:n].detach().cpu().clone(),
            "frame": int(self.frame),
            "frames_over_capacity": int(self.frames_over_capacity),
            "cells_evicted": int(self.cells_evicted),
            "features": self.features[:m].detach().cpu().clone(),
        }
        for k, v in self.aux.items():
            sd["aux." + k] = v[:m].detach().cpu().clone()
        for k, v in self.meta.items():
            sd["meta." + k] = str(v)
        return sd

    def load_state_dict(self, sd: dict) -> "MemoryState":
        """Restore from :meth:`state_dict` (onto this state's device/dtype).  The saved grid (cell size, up axis)
        and feature size must match this state's.  A state dict without ``last_seen`` loads with ``last_seen`` 0;
        without ``frame``, the counter is the largest ``last_seen`` (0 without either)."""
        if int(sd.get("version", -1)) != _STATE_VERSION:
            raise ValueError(f"unsupported MemoryState version {sd.get('version')!r} (expected {_STATE_VERSION})")
        for name in ("feature_dim", "up_axis"):
            if sd[name] != getattr(self, name):
                raise ValueError(f"MemoryState mismatch: saved {name}={sd[name]!r}, this state has {getattr(self, name)!r}")
        if not math.isclose(float(sd["cell_size"]), self.cell_size, rel_tol=0, abs_tol=1e-12):
            raise ValueError(f"MemoryState mismatch: saved cell_size={sd['cell_size']}, this state has {self.cell_size}")
        aux_saved = {k[4:] for k in sd if k.startswith("aux.")}
        if aux_saved != set(self.aux_fields):
            raise ValueError(f"MemoryState mismatch: saved aux fields {sorted(aux_saved)}, expected {sorted(self.aux_fields)}")
        n = int(sd["keys"].numel())
        if n > self.max_cells:
            raise MemoryCapacityError(f"saved state has {n} cells, more than max_cells={self.max_cells}; raise max_cells")
        last_seen = sd.get("last_seen")
        if last_seen is not None and tuple(last_seen.shape) != (n,):
            raise ValueError(f"MemoryState mismatch: saved last_seen has shape {tuple(last_seen.shape)}, expected ({n},)")
        self.kind = str(sd.get("kind", self.kind))
        self.reset()
        m = int(sd["features"].shape[0])
        self._reserve_cells(max(n, 1))
        self._reserve_features(max(m, 1))
        dev = self.device
        keys = sd["keys"].to(device=dev, dtype=torch.int64)
        self.keys[:n] = keys
        self.counts[:n] = sd["counts"].to(device=dev, dtype=torch.int64)
        self.feature_index[:n] = sd["feature_index"].to(device=dev, dtype=torch.int64)
        if last_seen is not None:
            self.last_seen[:n] = last_seen.to(device=dev, dtype=torch.int64)
        frame = sd.get("frame")
        if frame is None:
            frame = int(last_seen.max()) if last_seen is not None and n > 0 else 0
        self.frame = int(frame)
        self.frames_over_capacity = int(sd.get("frames_over_capacity", 0))
        self.cells_evicted = int(sd.get("cells_evicted", 0))
        self.features[:m] = sd["features"].to(device=dev, dtype=self.dtype)
        for k in self.aux_fields:
            self.aux[k][:m] = sd["aux." + k].to(device=dev, dtype=self.aux[k].dtype)
        self.sorted_keys, self.sorted_rows = torch.sort(keys)
        self.num_cells, self.num_feature_rows = n, m
        self.meta = {k[5:]: str(v) for k, v in sd.items() if k.startswith("meta.")}
        return self

    def decay_views_(self, factor: float, scaled_aux: Sequence[str] = ()) -> "MemoryState":
        """Forget a fraction of what was seen, keeping what it says: each seen cell's view count V becomes
        max(1, round(``factor`` V)) and its feature row M (and the aux fields named in ``scaled_aux``) is scaled by
        V_new / V, so that the mean M / V is unchanged and later observations weigh more against it (the next
        visit of a place whose objects may have moved).  ``last_seen`` and ``frame`` are unchanged: decay forgets
        weight, not recency."""
        if not 0 < factor <= 1:
            raise ValueError(f"decay factor must be in (0, 1], got {factor}")
        n = self.num_cells
        v = self.counts[:n]
        new = torch.where(v > 0, torch.round(v.double() * factor).clamp(min=1).to(v.dtype), v)
        fi = self.feature_index[:n]
        has = (fi >= 0) & (v > 0)
        rows = fi[has]
        ratio = new[has].double() / v[has].double()
        self.features[rows] = (self.features[rows].double() * ratio[:, None]).to(self.features.dtype)
        for name in scaled_aux:
            self.aux[name][rows] = (self.aux[name][rows].double() * ratio).to(self.aux[name].dtype)
        self.counts[:n] = new
        return self

    # ------------------------------------------------------------------------------------------------ views
    def cells(self) -> Tensor:
        """(num_cells, 2) int64 cell coordinates, in row order."""
        from .grid import decode_cell_keys

        return decode_cell_keys(self.keys[: self.num_cells])

    def cell_values(self, normalise: bool = True) -> Tensor:
        """(num_cells, feature_dim) per-cell features in row order: M / V if ``normalise`` (0 where V = 0 or no
        feature row) else M.  Dense: for inspection and tests, O(num_cells x feature_dim)."""
        n = self.num_cells
        out = torch.zeros(n, self.feature_dim, dtype=self.dtype, device=self.device)
        fi = self.feature_index[:n]
        has = fi >= 0
        vals = self.features[fi[has]]
        if normalise:
            v = self.counts[:n][has].to(self.dtype)
            vals = torch.where(v[:, None] > 0, vals / v.clamp(min=1)[:, None], torch.zeros_like(vals))
        out[has] = vals
        return out
