"""``ExplicitObjectMemory``: the explicit semantic-map baseline (Section IV.D, Eq. 10-12)."""
from __future__ import annotations

import hashlib
from typing import Optional

import torch
from torch import Tensor

from . import defaults
from .implicit_object import ImplicitObjectMemory
from .state import MemoryState

__all__ = ["ExplicitObjectMemory"]


class ExplicitObjectMemory(ImplicitObjectMemory):
    """Object memory read back as class text embeddings of occupied cells.

    Writing is the implicit object memory's (Eq. 4-7) with one difference: **object features are L2-normalised
    before they are written**.  That fixes the scale of the magnitude used for occupancy:

    * per frame, a cell's ``F`` is an average of unit vectors, so ``||F|| <= 1`` (= 1 when all object pixels in
      the cell agree in direction, 0 in a cell with no object);
    * ``M`` is the sum of ``F`` over the frames, so ``||M|| <= (number of views in which an object was there)``;
    * occupancy ratio (Eq. 10), with ``|M|`` read as the magnitude ``||M||``: ``r_o = ||M|| / V``, in [0, 1]; for
      consistent features it is exactly the fraction of the cell's views in which an object was written there.

    A cell is occupied when ``r_o >= occupancy_thresh`` (tau_o = 0.4, Eq. 11), i.e. it held an object in at
    least 40 % of its views.  Its class is the one of highest cosine similarity between ``M / V`` and the
    L2-normalised class embeddings ``z_l`` (Eq. 12); the read returns that class's normalised embedding (zeros for
    unoccupied, unseen or invalid-depth pixels).

    Labels and magnitudes are cached per feature row at write time (so reads cost O(pixels), whatever the
    vocabulary size) and recomputed for a whole state if the class embeddings change
    (:meth:`set_class_embeddings`).

    Args:
        class_embeddings: (C, d2) class text embeddings (normalised here).
        occupancy_thresh: tau_o.
        other arguments: as :class:`ImplicitObjectMemory` (``feature_dim`` defaults to ``class_embeddings``' d2).
    """

    kind = "explicit_object"
    aux_fields = {"norm": torch.float32, "label": torch.int64}
    scaled_aux_fields = ("norm",)  # |M|'s norm; the label (M's direction) is unchanged by a scale

    def __init__(
        self,
        class_embeddings: Tensor,
        occupancy_thresh: float = 0.4,
        feature_dim: Optional[int] = None,
        cell_size: float = defaults.CELL_SIZE,
        up_axis: str = defaults.UP_AXIS,
        score_thresh: float = defaults.SCORE_THRESH,
        max_depth: Optional[float] = defaults.MAX_DEPTH,
        max_cells: int = defaults.MAX_CELLS,
        depth_tolerance: float = defaults.DEPTH_TOLERANCE,
        on_full: str = defaults.ON_FULL,
        evict_fraction: float = defaults.EVICT_FRACTION,
        box_write: str = defaults.BOX_WRITE,
        box_write_max_mib: float = defaults.BOX_WRITE_MAX_MIB,
    ):
        class_embeddings = torch.as_tensor(class_embeddings)
        if class_embeddings.dim() != 2:
            raise ValueError(f"class_embeddings must be (C, d2), got shape {tuple(class_embeddings.shape)}")
        d2 = class_embeddings.shape[1]
        if feature_dim is not None and int(feature_dim) != d2:
            raise ValueError(f"feature_dim={feature_dim} but class_embeddings have d2={d2}")
        super().__init__(
            feature_dim=d2,
            cell_size=cell_size,
            up_axis=up_axis,
            score_thresh=score_thresh,
            max_depth=max_depth,
            max_cells=max_cells,
            depth_tolerance=depth_tolerance,
            normalize_features=True,
            on_full=on_full,
            evict_fraction=evict_fraction,
            box_write=box_write,
            box_write_max_mib=box_write_max_mib,
        )
        self.occupancy_thresh = float(occupancy_thresh)
        self.register_buffer("class_embeddings", torch.zeros(0, d2), persistent=False)
        self.set_class_embeddings(class_embeddings)

    def extra_repr(self) -> str:
        return super().extra_repr() + f", num_classes={self.class_embeddings.shape[0]}, occupancy_thresh={self.occupancy_thresh}"

    def set_class_embeddings(self, class_embeddings: Tensor) -> None:
        """Replace the vocabulary (e.g. open-vocabulary evaluation); cached labels are refreshed lazily."""
        e = torch.as_tensor(class_embeddings).detach().to(torch.float32)
        if e.dim() != 2 or e.shape[1] != self.feature_dim:
            raise ValueError(f"class_embeddings must be (C, {self.feature_dim}), got {tuple(e.shape)}")
        if e.shape[0] == 0:
            raise ValueError("class_embeddings is empty")
        e = e / e.norm(dim=1, keepdim=True).clamp(min=1e-12)
        self.class_embeddings = e.to(self.class_embeddings.device)
        self._vocab_id = hashlib.sha1(e.cpu().contiguous().numpy().tobytes()).hexdigest()[:16]

    # ---------------------------------------------------------------------------------------------- caches
    def _refresh(self, st: MemoryState, frows: Tensor) -> None:
        if frows.numel() == 0:
            return
        m = st.features.index_select(0, frows).to(torch.float32)
        st.aux["norm"][frows] = m.norm(dim=1)
        emb = self.class_embeddings.to(m.device)
        st.aux["label"][frows] = (m @ emb.t()).argmax(dim=1)  # cosine argmax: |M| / V has M's direction

    def _sync_vocab(self, st: MemoryState) -> None:
        if st.meta.get("vocab") != self._vocab_id:
            self._refresh(st, torch.arange(st.num_feature_rows, device=st.device))
            st.meta["vocab"] = self._vocab_id

    def _after_write(self, st: MemoryState, frows: Tensor) -> None:
        self._sync_vocab(st)
        self._refresh(st, frows)

    # ---------------------------------------------------------------------------------------------- read
    def occupancy_ratio(self, st: MemoryState) -> Tensor:
        """(num_cells,) ``r_o = ||M|| / V`` per observed cell in row order (0 where nothing was written)."""
        n = st.num_cells
        fi = st.feature_index[:n]
        norm = torch.where(fi >= 0, st.aux["norm"][fi.clamp(min=0)], torch.zeros(n, device=st.device))
        return norm / st.counts[:n].clamp(min=1).to(norm.dtype)

    def cell_labels(self, st: MemoryState) -> Tensor:
        """(num_cells,) class index of each observed cell in row order, -1 where not occupied."""
        self._sync_vocab(st)
        n = st.num_cells
        fi = st.feature_index[:n]
        occ = (fi >= 0) & (self.occupancy_ratio(st) >= self.occupancy_thresh)
        lab = st.aux["label"][fi.clamp(min=0)]
        return torch.where(occ, lab, torch.full_like(lab, -1))

    def _cell_values(self, st: MemoryState, rows: Tensor) -> Tensor:
        """Normalised class embedding of each occupied cell of ``rows`` (zeros elsewhere)."""
        self._sync_vocab(st)
        rc = rows.clamp(min=0)
        fi = st.feature_index[rc]
        fc = fi.clamp(min=0)
        r_o = st.aux["norm"][fc] / st.counts[rc].clamp(min=1).to(torch.float32)
        occ = (fi >= 0) & (r_o >= self.occupancy_thresh)
        out = torch.empty(rows.numel(), self.out_dim, dtype=st.dtype, device=st.device)
        emb = self.class_embeddings.to(device=out.device, dtype=out.dtype)
        torch.index_select(emb, 0, st.aux["label"][fc], out=out)
        return out.mul_(occ.to(out.dtype)[:, None])
