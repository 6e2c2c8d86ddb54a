"""``ImplicitPixelMemory``: the implicit pixel-memory baseline (Section IV.D, Eq. 13; after SMNet)."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor, nn

from . import defaults
from .base import SpatialMemory
from .grid import counts_of
from .state import MemoryState

__all__ = ["ImplicitPixelMemory"]


class ImplicitPixelMemory(SpatialMemory):
    """Pixel features projected onto the grid and merged per cell by a GRU shared over cells.

    **Write**, for each batch element: the pixel features ``z_p`` (B, d1, h, w) -- any resolution; depth is
    sampled and intrinsics scaled to (h, w) as in the reads -- are back-projected; ``G`` = per-frame per-cell
    average of the features of the valid pixels landing in each cell; every touched cell is updated
    ``P <- GRUCell(G, P)`` (hidden state 0 for a cell's first update); ``V += 1`` for touched cells.  Pixels with
    invalid depth or non-finite features are ignored.

    **Read**: the hidden state ``P`` of each valid pixel's cell (zeros elsewhere), one ``(B, hidden_dim, h, w)``
    tensor per size.

    Differentiable end to end: read outputs depend on the GRU weights and on the written ``pixel_features``
    through the state's tensors.  Within a training step gradients may flow through several writes; call
    ``state.detach_()`` (or :meth:`detach_states`) between steps to cut the history.  Under ``torch.no_grad()``
    no graph is kept.
    """

    kind = "implicit_pixel"

    def decay(self, state, factor: float):
        if factor != 1:
            raise ValueError("MODEL.MEMORY.DECAY scales the object memories' feature sums M and view counts V; the "
                             "implicit pixel memory holds GRU hidden states, which have neither")
        return state

    def __init__(
        self,
        pixel_dim: int = 256,
        hidden_dim: int = 256,
        cell_size: float = defaults.CELL_SIZE,
        up_axis: str = defaults.UP_AXIS,
        max_depth: Optional[float] = defaults.MAX_DEPTH,
        max_cells: int = defaults.MAX_CELLS,
        on_full: str = defaults.ON_FULL,
        evict_fraction: float = defaults.EVICT_FRACTION,
    ):
        super().__init__(hidden_dim, cell_size=cell_size, up_axis=up_axis, max_depth=max_depth, max_cells=max_cells,
                         on_full=on_full, evict_fraction=evict_fraction)
        self.pixel_dim = int(pixel_dim)
        self.hidden_dim = int(hidden_dim)
        self.gru = nn.GRUCell(self.pixel_dim, self.hidden_dim)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", pixel_dim={self.pixel_dim}"

    @staticmethod
    def detach_states(states: Sequence[MemoryState]) -> None:
        for s in states:
            s.detach_()

    def write(
        self,
        states: Sequence[MemoryState],
        depth: Tensor,
        intrinsics: Tensor,
        pose: Tensor,
        pixel_features: Tensor,
    ) -> None:
        """Update ``states`` in place (differentiably when grad is enabled)."""
        self._check_batch(states, depth, intrinsics, pose)
        B = depth.shape[0]
        if pixel_features.dim() != 4 or pixel_features.shape[0] != B or pixel_features.shape[1] != self.pixel_dim:
            raise ValueError(f"pixel_features must be (B={B}, {self.pixel_dim}, h, w), got {tuple(pixel_features.shape)}")
        h, w = pixel_features.shape[-2:]
        pc = self.pixel_cell_coords(depth, intrinsics, pose, size=(h, w))
        pc.valid = pc.valid & torch.isfinite(pixel_features).all(dim=1)  # non-finite features: not written
        feats = pixel_features.reshape(B, self.pixel_dim, -1)
        wdtype = self.gru.weight_ih.dtype
        for b, st in enumerate(states):
            cells, inverse = pc.frame_cells(b)
            if cells.numel() == 0 or st.skip_frame_over_capacity(cells.numel()):
                continue  # nothing seen, or more cells than the cap (counted)
            rows = st.observe(cells)  # V += 1, last_seen = this frame (evicting other cells if full)
            n = cells.numel()
            # every pixel summed into its cell's row, the pixels without a return (or with non-finite features)
            # into a dropped row n: each cell's sum adds its pixels in pixel order, as over the valid pixels alone
            inv = torch.where(inverse >= 0, inverse, n)
            f = feats[b].t().to(wdtype)  # (P, d1)
            G = torch.zeros(n + 1, self.pixel_dim, dtype=wdtype, device=f.device).index_add_(0, inv, f)[:n]
            G = G / counts_of(inv, n + 1)[:n].to(wdtype)[:, None]  # per-frame per-cell average
            frows = st.ensure_feature_rows(rows)
            h_old = st.features.index_select(0, frows).to(wdtype)
            h_new = self.gru(G, h_old)
            st.features.index_copy_(0, frows, h_new.to(st.dtype))

    def _cell_values(self, st: MemoryState, rows: Tensor) -> Tensor:
        """The hidden state of each cell of ``rows`` (zeros where it has none)."""
        rc = rows.clamp(min=0)
        fi = st.feature_index[rc]
        has = fi >= 0
        vals = st.features.index_select(0, fi.clamp(min=0))
        return vals * has.to(vals.dtype)[:, None]

