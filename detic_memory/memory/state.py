"""``MemoryState``: the growable sparse ground-plane grid of one stream (one explored scene).

Storage is proportional to the observed area, not to a bounding square of the path:

* a **cell table** with one row per observed cell: ``keys`` (int64 cell key, see
  :func:`detic_memory.geometry.cell_keys`), ``counts`` (the view count V, int64) and ``feature_index`` (row in the
  feature table, or -1 when nothing was ever written to the cell);
* a **feature table** ``features`` (rows x feature_dim) holding M (object memories: only for cells where an
  object was written; pixel memory: the GRU hidden state of every touched cell), plus optional per-row
  auxiliary columns (e.g. the explicit memory's cached class label).

Both tables grow by amortised doubling of a capacity buffer.  Row indices never change once assigned, and a key
always means the same (i, j) cell, so growth never changes earlier cells.  Lookup is vectorised: a sorted copy of
the keys with their rows, searched with :func:`torch.searchsorted`; inserting k new keys merges them in O(n + k).

A hard limit ``max_cells`` on observed cells raises :class:`MemoryCapacityError` naming the limit.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

import torch
from torch import Tensor

__all__ = ["MemoryState", "MemoryCapacityError"]

_STATE_VERSION = 1
_MIN_CAPACITY = 256


def _resolve_device(device) -> torch.device:
    """``"cuda"`` -> ``cuda:<current>``, so that devices compare equal to tensors' devices."""
    if device is None:
        return torch.device("cpu")
    return torch.empty(0, device=device).device


class MemoryCapacityError(RuntimeError):
    """Raised when a write would exceed a state's ``max_cells``."""


class MemoryState:
    """Sparse, growable memory of one stream.  Create it with ``memory.init_state()``.

    Attributes (first ``num_cells`` / ``num_feature_rows`` rows are meaningful):
        keys (cap,) int64, counts (cap,) int64, feature_index (cap,) int64, features (fcap, feature_dim),
        aux: dict name -> (fcap,) tensor.
    """

    def __init__(
        self,
        feature_dim: int,
        cell_size: float = 0.2,
        up_axis: str = "z",
        max_cells: int = 10_000_000,
        device=None,
        dtype: torch.dtype = torch.float32,
        aux_fields: Optional[Dict[str, torch.dtype]] = None,
        kind: str = "",
    ):
        if max_cells < 1:
            raise ValueError(f"max_cells must be >= 1, got {max_cells}")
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
        self.keys = torch.zeros(cap, dtype=torch.int64, device=dev)
        self.counts = torch.zeros(cap, dtype=torch.int64, device=dev)
        self.feature_index = torch.full((cap,), -1, dtype=torch.int64, device=dev)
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
        ts = [self.keys, self.counts, self.feature_index, self.features, self.sorted_keys, self.sorted_rows]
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
        """Rows of ``keys`` (1-D, unique), adding the cells not yet present (new rows numbered in input order).

        Returns (k,) int64 rows."""
        rows = self.lookup(keys)
        missing = rows < 0
        new_keys = keys[missing]
        k = int(new_keys.numel())
        if k == 0:
            return rows
        n = self.num_cells
        if n + k > self.max_cells:
            raise MemoryCapacityError(
                f"spatial memory is full: writing this frame needs {n + k} observed cells but max_cells={self.max_cells}"
                f" (cell_size={self.cell_size} m, i.e. {self.max_cells * self.cell_size ** 2:.0f} m^2). Raise the limit"
                f" with the memory's max_cells argument, use a larger cell_size, or reset the state."
            )
        self._reserve_cells(n + k)
        dev = keys.device
        new_rows = torch.arange(n, n + k, device=dev, dtype=torch.int64)  # new cells get rows in input order
        self.keys[n : n + k] = new_keys
        self.counts[n : n + k] = 0
        self.feature_index[n : n + k] = -1
        # merge the (sorted) new keys into the sorted table in O(n + k)
        sorted_new, order = torch.sort(new_keys)
        pos_new = torch.searchsorted(self.sorted_keys, sorted_new) + torch.arange(k, device=dev)
        merged_k = torch.empty(n + k, dtype=torch.int64, device=dev)
        merged_r = torch.empty(n + k, dtype=torch.int64, device=dev)
        old_slot = torch.ones(n + k, dtype=torch.bool, device=dev)
        old_slot[pos_new] = False
        merged_k[old_slot] = self.sorted_keys
        merged_r[old_slot] = self.sorted_rows
        merged_k[pos_new] = sorted_new
        merged_r[pos_new] = new_rows[order]
        self.sorted_keys, self.sorted_rows = merged_k, merged_r
        self.num_cells = n + k
        rows = rows.clone()
        rows[missing] = new_rows
        return rows

    def ensure_feature_rows(self, rows: Tensor) -> Tensor:
        """Feature-table rows of cell ``rows`` (1-D, unique), allocating zero rows where missing."""
        frows = self.feature_index[rows]
        missing = frows < 0
        k = int(missing.sum())
        if k == 0:
            return frows
        m = self.num_feature_rows
        self._reserve_features(m + k)
        new = torch.arange(m, m + k, device=rows.device, dtype=torch.int64)
        frows = frows.clone()
        frows[missing] = new
        self.feature_index[rows[missing]] = new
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

    def _reserve_features(self, needed: int) -> None:
        cap = self.features.shape[0]
        if needed <= cap:
            return
        new_cap = max(needed, 2 * cap)
        self.features = self._grow(self.features, new_cap)
        self.aux = {k: self._grow(v, new_cap) for k, v in self.aux.items()}

    # ------------------------------------------------------------------------------------------------ copies
    def clone(self) -> "MemoryState":
        """Independent copy (tensors cloned; autograd history, if any, is kept)."""
        other = MemoryState.__new__(MemoryState)
        other.__dict__.update(self.__dict__)
        for name in ("keys", "counts", "feature_index", "features", "sorted_keys", "sorted_rows"):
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
        grow): a new, compact state with ``V - V_earlier`` and ``M - M_earlier`` on the cells viewed since."""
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
                          kind=self.kind)
        rows = out.insert(keys[seen])
        out.counts[rows] = counts[seen]
        written = (fi[seen] >= 0) & (M[seen] != 0).any(dim=1)
        frows = out.ensure_feature_rows(rows[written])
        out.features[frows] = M[seen][written]
        return out

    def subtract(self, part: "MemoryState") -> "MemoryState":
        """A new state: this one without ``part`` (e.g. a scene's memory without what one of its episodes wrote,
        ``part`` from :meth:`difference`): ``V - V_part`` and ``M - M_part``; a cell left with no view holds no
        feature."""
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
        empty = out.feature_index[rows[counts == 0]]
        out.features[empty[empty >= 0]] = 0  # rounding leftovers of cells only the part saw
        return out

    def to(self, device=None, dtype: Optional[torch.dtype] = None) -> "MemoryState":
        """Move to ``device`` (and cast features to ``dtype``) **in place**; returns ``self``."""
        if device is not None:
            self.device = _resolve_device(device)
        if dtype is not None:
            self.dtype = dtype
        for name in ("keys", "counts", "feature_index", "sorted_keys", "sorted_rows"):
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
            "features": self.features[:m].detach().cpu().clone(),
        }
        for k, v in self.aux.items():
            sd["aux." + k] = v[:m].detach().cpu().clone()
        for k, v in self.meta.items():
            sd["meta." + k] = str(v)
        return sd

    def load_state_dict(self, sd: dict) -> "MemoryState":
        """Restore from :meth:`state_dict` (onto this state's device/dtype).  The saved grid (cell size, up axis)
        and feature size must match this state's."""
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
        visit of a place whose objects may have moved)."""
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
        from ..geometry import decode_cell_keys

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
