"""Shared machinery of the spatial memories: configuration, state creation and checks, and the read lookup."""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from . import defaults
from .defaults import ON_FULL_MODES
from .grid import CameraConstants, GroundGrid, PixelCells
from .state import MemoryState

__all__ = ["SpatialMemory"]


class SpatialMemory(nn.Module):
    """Base class: a ground-plane memory keyed by cell, with one :class:`MemoryState` per stream.

    Args:
        feature_dim: channels stored per cell.
        cell_size: cell side in metres (paper: 0.2).
        up_axis: world up axis, see :mod:`detic_memory.geometry`.
        max_depth: depths beyond it (metres) are no return.  ``None`` = no limit.
        max_cells: limit on observed cells per state.
        on_full: what a write past ``max_cells`` does: ``"evict"`` drops the cells seen least recently (not those of
            the frame) first, ``"error"`` raises ``MemoryCapacityError`` (see :mod:`detic_memory.memory.state`).
        evict_fraction: an eviction drops the write's shortfall plus this fraction of ``max_cells``.

    ``read``/``write`` take a batch whose elements may belong to different streams, or to the same stream (the
    same :class:`MemoryState` object repeated): geometry is computed for the whole batch at once, then the
    per-state table updates are applied element by element *in batch order*, so consecutive frames of one
    stream in one batch behave exactly as if written one after the other.

    Determinism: on CPU every op is deterministic.  On CUDA the object memories use only integer bincounts,
    matmuls and unique-index updates (deterministic); the pixel memory's per-cell sum uses ``index_add_``, which
    is deterministic on CUDA under ``torch.use_deterministic_algorithms(True)``.
    """

    kind = "spatial"
    aux_fields: dict = {}
    scaled_aux_fields: tuple = ()  # aux fields proportional to a cell's feature sum M (scaled with it by decay)

    def __init__(
        self,
        feature_dim: int,
        cell_size: float = defaults.CELL_SIZE,
        up_axis: str = defaults.UP_AXIS,
        max_depth: Optional[float] = defaults.MAX_DEPTH,
        max_cells: int = defaults.MAX_CELLS,
        on_full: str = defaults.ON_FULL,
        evict_fraction: float = defaults.EVICT_FRACTION,
    ):
        super().__init__()
        self.feature_dim = int(feature_dim)
        self.grid = GroundGrid(float(cell_size), str(up_axis))
        self.max_depth = None if max_depth is None else float(max_depth)
        self.max_cells = int(max_cells)
        if on_full not in ON_FULL_MODES:
            raise ValueError(f"on_full={on_full!r}: expected one of {ON_FULL_MODES}")
        if not 0 <= evict_fraction <= 1:
            raise ValueError(f"evict_fraction must be in [0, 1], got {evict_fraction}")
        self.on_full = str(on_full)
        self.evict_fraction = float(evict_fraction)

    @property
    def cell_size(self) -> float:
        return self.grid.cell_size

    @property
    def up_axis(self) -> str:
        return self.grid.up_axis

    @property
    def out_dim(self) -> int:
        """Channels of the egocentric memory features z_m returned by :meth:`read`."""
        return self.feature_dim

    @property
    def state_dim(self) -> int:
        return self.feature_dim

    def extra_repr(self) -> str:
        return (
            f"feature_dim={self.feature_dim}, cell_size={self.cell_size}, up_axis={self.up_axis!r}, "
            f"max_depth={self.max_depth}, max_cells={self.max_cells}, on_full={self.on_full!r}"
            + (f", evict_fraction={self.evict_fraction}" if self.on_full == "evict" else "")
        )

    def init_state(self, device=None, dtype: torch.dtype = torch.float32) -> MemoryState:
        """A fresh, empty state for one stream."""
        return MemoryState(
            feature_dim=self.state_dim,
            cell_size=self.cell_size,
            up_axis=self.up_axis,
            max_cells=self.max_cells,
            device=device,
            dtype=dtype,
            aux_fields=self.aux_fields,
            kind=self.kind,
            on_full=self.on_full,
            evict_fraction=self.evict_fraction,
        )

    def decay(self, state: MemoryState, factor: float) -> MemoryState:
        """Forgetting between visits (``MODEL.MEMORY.DECAY``): every cell's view count V and feature sum M scaled by
        ``factor`` (V rounded, at least 1), its mean M / V kept (:meth:`MemoryState.decay_views_`)."""
        return state.decay_views_(factor, self.scaled_aux_fields)

    # ---------------------------------------------------------------------------------------------- helpers
    def _check_batch(self, states: Sequence[MemoryState], depth: Tensor, intrinsics: Tensor, pose: Tensor):
        if depth.dim() != 3:
            raise ValueError(f"depth must be (B, H, W), got shape {tuple(depth.shape)}")
        B = depth.shape[0]
        if len(states) != B:
            raise ValueError(f"got {len(states)} states for a batch of {B}")
        if intrinsics.shape != (B, 3, 3) or pose.shape != (B, 4, 4):
            raise ValueError(
                f"intrinsics must be (B,3,3) and pose (B,4,4); got {tuple(intrinsics.shape)}, {tuple(pose.shape)}"
            )
        for s in states:
            if not isinstance(s, MemoryState):
                raise TypeError(f"expected MemoryState, got {type(s).__name__}")
            if s.device != depth.device:
                raise ValueError(f"{s!r} is on {s.device} but the frame is on {depth.device}; use state.to(device)")
            if s.feature_dim != self.state_dim or s.up_axis != self.up_axis or abs(s.cell_size - self.cell_size) > 1e-12:
                raise ValueError(f"{s!r} was not made by this memory ({self!r}); use memory.init_state()")

    def pixel_cells(self, depth: Tensor, intrinsics: Tensor, pose: Tensor, size=None) -> Tuple[Tensor, Tensor]:
        """(B, h, w) cell keys and validity of each pixel of a map of ``size`` (default: image resolution)."""
        return self.grid.pixel_cells(depth, intrinsics, pose, size=size, max_depth=self.max_depth)

    def pixel_cell_coords(self, depth: Tensor, intrinsics: Tensor, pose: Tensor, size=None,
                          camera: Optional[CameraConstants] = None) -> PixelCells:
        return self.grid.pixel_cell_coords(depth, intrinsics, pose, size=size, max_depth=self.max_depth,
                                           camera=camera)

    #: subclasses whose values carry no autograd set this: their read fills one preallocated buffer (``out=``)
    _values_fill_out = False

    def read(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        camera: Optional[CameraConstants] = None,
    ) -> List[Tensor]:
        """Egocentric memory features z_m: one ``(B, out_dim, h, w)`` tensor per ``(h, w)`` in ``sizes``.
        ``camera``: the frames' :meth:`GroundGrid.camera_constants` for these maps, made on the host (used where
        they match; ``intrinsics`` and ``pose`` may be on the host too)."""
        dtype = torch.promote_types(states[0].dtype, torch.float32) if len(states) else torch.float32
        return self._read_lookup(states, depth, intrinsics, pose, sizes, dtype, camera=camera)

    def forward(self, states, depth, intrinsics, pose, sizes):
        return self.read(states, depth, intrinsics, pose, sizes)

    def read_projected(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        weight: Tensor,
        camera: Optional[CameraConstants] = None,
    ) -> List[Tensor]:
        """``weight`` applied to every feature pixel of :meth:`read`'s maps: one ``(B, D, h, w)`` tensor per size, for
        a linear map without bias ``weight`` (D, out_dim) -- W_m of Eq. 8, ``W_m z_m``.

        The map is applied once per memory cell the frame's pixels see rather than once per feature pixel (pixels of
        one cell share their value), then spread to the pixels; the result equals projecting :meth:`read`'s output up
        to float rounding. Differentiable with respect to ``weight`` (and to the states, where their values are).
        Without autograd the maps are views into one (B, D, sum h w) buffer (each row of a map contiguous).
        ``camera`` as :meth:`read` takes it."""
        self._check_batch(states, depth, intrinsics, pose)
        sizes = [(int(s[0]), int(s[1])) for s in sizes]
        B = depth.shape[0]
        pc = self.grid.feature_cell_coords(depth, intrinsics, pose, sizes, max_depth=self.max_depth, camera=camera)
        P = pc.shape[-1]
        D = weight.shape[0]
        track = torch.is_grad_enabled()
        if not track:  # float16 storage projects in float32
            dtype = torch.promote_types(weight.dtype, states[0].dtype if states else torch.float32)
            out = torch.empty(B, D, P, dtype=torch.promote_types(dtype, torch.float32), device=depth.device)
        parts = []
        for b, (table, column) in enumerate(self._frame_tables(states, pc)):  # (L + 1, out_dim), (P,) per element
            dtype = torch.promote_types(weight.dtype, table.dtype)  # float16 storage computes in float32
            projected = weight.to(dtype) @ table.to(dtype).t()  # (D, L + 1)
            if track:
                parts.append(projected.index_select(1, column))
            else:
                torch.index_select(projected.to(out.dtype), 1, column, out=out[b])
        if track:
            out = torch.stack(parts, dim=0) if B > 1 else parts[0][None]
        return self._split(out, sizes, channels_last=False)

    def _frame_tables(self, states: Sequence[MemoryState], pc: PixelCells) -> List[Tuple[Tensor, Tensor]]:
        """For each batch element ``b``: the values of the cells its pixels see, once per cell, and each pixel's row
        (P,) in them: ``(L + 1, out_dim)``, the L cells holding a feature row in key order, then a zero row for every
        other pixel (no return, a cell never observed or never written: each memory reads zeros there).

        The pixels' keys are sorted (a pixel without a return sorts last, past every key); the first pixel of each
        cell holding a feature row takes the next rank (a cumulative sum), and the others of its cell share it. The
        only host read of the read: the batch's L, at once, which size the tables (W_m is applied once per cell)."""
        # the pixels without a return: a key past every cell's (keys < 2^62)
        keys = pc.keys(missing=torch.iinfo(torch.int64).max).flatten(1)  # (B, P)
        sorted_keys, order = torch.sort(keys, dim=1)
        valid = pc.valid.flatten(1)
        first = torch.ones_like(valid)
        first[:, 1:] = sorted_keys[:, 1:] != sorted_keys[:, :-1]
        found, ranks, lives = [], [], []
        for b, st in enumerate(states):
            rows = st.lookup(sorted_keys[b])  # -1 for a pixel without a return or a cell never observed
            live = (rows >= 0) & (st.feature_index.index_select(0, rows.clamp(min=0)) >= 0)
            found.append(rows)
            lives.append(live)
            ranks.append(torch.cumsum(live & first[b], 0))
        # the batch's L: one device-to-host copy (the tables' sizes)
        counts = torch.stack([r[-1] for r in ranks]).tolist() if keys.shape[1] else [0] * len(states)
        out = []
        for b, st in enumerate(states):
            L = int(counts[b])
            rank = ranks[b] - 1  # each pixel's cell's rank among the live cells, where live
            live = lives[b]
            cell = torch.where(live & first[b], rank, torch.full_like(rank, L))  # a cell's first pixel, else L
            cell_rows = found[b].new_zeros(L + 1).index_copy_(0, cell, found[b])[:L]  # entry L: a dump
            values = self._cell_values(st, cell_rows)
            table = torch.cat([values, values.new_zeros(1, values.shape[1])], dim=0)
            column = torch.empty_like(rank).index_copy_(0, order[b], torch.where(live, rank, torch.full_like(rank, L)))
            out.append((table, column))
        return out

    @staticmethod
    def _split(out: Tensor, sizes: Sequence[Tuple[int, int]], channels_last: bool) -> List[Tensor]:
        """Per-size ``(B, C, h, w)`` views of ``out``: (B, C, P) channels first, or (B, P, C) channels last."""
        maps, start = [], 0
        B = out.shape[0]
        for h, w in sizes:
            if channels_last:
                part = out[:, start:start + h * w].view(B, h, w, -1).permute(0, 3, 1, 2)
            else:
                part = out[:, :, start:start + h * w].view(B, -1, h, w)
            maps.append(part)
            start += h * w
        return maps

    def _read_lookup(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        sizes: Sequence[Sequence[int]],
        dtype: torch.dtype,
        camera: Optional[CameraConstants] = None,
    ) -> List[Tensor]:
        """Look up the cell of every feature pixel at every requested size and fill ``(B, out_dim, h, w)`` maps.

        ``self._cell_values(state, rows)`` gets the rows of the cells the frame sees that hold a feature row and
        returns their values; each such cell is valued once for all sizes, then spread
        to its pixels (:meth:`_frame_tables`). The returned maps are channels-last in memory (views of one ``(B, sum h w, C)``
        buffer: ``(B, h, w, C)`` storage viewed as ``(B, C, h, w)``, i.e. ``torch.channels_last``), which saves a
        transpose copy.
        """
        self._check_batch(states, depth, intrinsics, pose)
        sizes = [(int(s[0]), int(s[1])) for s in sizes]
        B = depth.shape[0]
        pc = self.grid.feature_cell_coords(depth, intrinsics, pose, sizes, max_depth=self.max_depth, camera=camera)
        P = pc.shape[-1]
        fill = self._values_fill_out
        out = torch.empty(B, P, self.out_dim, dtype=dtype, device=depth.device) if fill else None
        parts = []
        for b, (table, column) in enumerate(self._frame_tables(states, pc)):
            if fill:
                torch.index_select(table.to(dtype), 0, column, out=out[b])
            else:
                parts.append(table.to(dtype).index_select(0, column))
        if not fill:
            out = torch.stack(parts, dim=0)
        return self._split(out, sizes, channels_last=True)
