"""A memory read as a semantic map of the ground plane: per-cell class scores, object instances, spatial queries.

The object memories store per ground-plane cell the sum M of the object embeddings z_o written there and the
view count V (Eq. 4-7). The embeddings live in the classifier's text-embedding space, so any vocabulary of class
text embeddings (C x D) reads the memory as a map:

* **cells**: every observed cell (V > 0) with its index (i, j), its world centre on the ground plane (metres,
  ``(cells + 0.5) * cell_size`` along the two ground axes of :mod:`detic_memory.geometry`), V, and per class the
  cosine similarity between the cell's mean embedding M / V and the class embedding (0 for a cell without an
  object feature);
* **labels**: the best class of each cell holding an object, -1 elsewhere. A cell holds an object when it has a
  nonzero stored feature (implicit object memory) or when the explicit memory's Eq. 11 occupancy says so (its own
  ``cell_labels``, which then also give the class, Eq. 12);
* **objects**: the 8-connected cells of one class, merged into instances, with a class score (the mean of their
  cells' scores for that class), a centroid and extent in metres, their cells and views (the sum of their cells'
  V);
* **queries**: one embedding (e.g. the CLIP text embedding of "a red mug") ranks the objects (cosine with the
  normalised sum of their cells' M) and the cells holding a feature (cosine with M / V).

The pixel memory and MAMBA store no object embeddings: :func:`check_memory_kind` refuses them.

Plain numpy / torch / scipy; nothing here imports Detectron2.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from ..geometry import parse_up_axis

__all__ = ["OBJECT_MEMORY_KINDS", "SemanticMap", "MapObject", "build_semantic_map", "cell_classes", "check_memory_kind",
           "ground_axis_names"]

OBJECT_MEMORY_KINDS = ("implicit_object", "explicit_object")


def check_memory_kind(kind: str) -> str:
    """``kind`` when it is an object memory's; a ValueError naming the memory type otherwise."""
    if kind not in OBJECT_MEMORY_KINDS:
        raise ValueError(
            f"a {kind!r} memory stores no object embeddings, so it has no semantic map or object queries; these "
            f"need an object memory (MODEL.MEMORY.TYPE one of {', '.join(map(repr, OBJECT_MEMORY_KINDS))})")
    return kind


def ground_axis_names(up_axis: str) -> List[str]:
    """The world axes of the map's two coordinates: ``["x", "y"]`` for up axis z, ``["x", "z"]`` for y, ...."""
    return ["xyz"[a] for a in parse_up_axis(up_axis)[2]]


def _floats(values) -> List[float]:
    """For JSON: coordinates in metres rounded to the micrometre (no float noise such as 0.09999999999999999)."""
    return [round(float(v), 6) for v in np.asarray(values).reshape(-1)]


@dataclass
class MapObject:
    """One object instance of a :class:`SemanticMap` (ground-plane coordinates in metres).

    ``position``: the centroid in 3-D world coordinates (the up coordinate 0)."""

    id: int
    label: int
    name: str
    score: float
    centroid: np.ndarray  # (2,) mean of the cells' centres
    position: np.ndarray  # (3,)
    extent_min: np.ndarray  # (2,) lower corner of the cells' bounding rectangle
    extent_max: np.ndarray  # (2,) upper corner
    cells: np.ndarray  # (K, 2) int64
    views: int  # sum of the cells' V

    @property
    def size(self) -> np.ndarray:
        return self.extent_max - self.extent_min

    def to_json(self) -> Dict:
        return {"id": self.id, "class": self.label, "name": self.name, "score": round(self.score, 6),
                "centroid": _floats(self.centroid), "position": _floats(self.position),
                "extent": {"min": _floats(self.extent_min), "max": _floats(self.extent_max),
                           "size": _floats(self.size)},
                "cells": self.cells.tolist(), "views": self.views}


@dataclass
class SemanticMap:
    """The semantic map of one memory state (see the module's documentation). Arrays are in cell order.

    Attributes:
        cells: (N, 2) int64 cell indices (i, j) along the two ground axes.
        views: (N,) int64 V.
        scores: (N, C) float32 cosine similarity of M / V with each class embedding.
        labels: (N,) int64 class of a cell holding an object, -1 elsewhere.
        names: the C class names.
        cell_size, up_axis: the grid (:class:`detic_memory.memory.grid.GroundGrid`).
        kind: the memory type.
        features: (F, D) float32 the M of the cells holding a feature (F <= N: storage proportional to the
            object cells, as the memory's), for queries; None for a map read back from ``cells.npz``.
        feature_rows: (N,) int64 each cell's row in ``features``, -1 for none.
        objects: the instances (:meth:`find_objects` runs on construction).
        object_of_cell: (N,) int64 each cell's object id, -1 for none.
    """

    cells: np.ndarray
    views: np.ndarray
    scores: np.ndarray
    labels: np.ndarray
    names: List[str]
    cell_size: float
    up_axis: str = "z"
    kind: str = ""
    features: Optional[torch.Tensor] = None
    feature_rows: Optional[np.ndarray] = None
    objects: List[MapObject] = field(default_factory=list)
    object_of_cell: Optional[np.ndarray] = None

    def __post_init__(self):
        self.cells = np.asarray(self.cells, dtype=np.int64).reshape(-1, 2)
        n = len(self.cells)
        self.views = np.asarray(self.views, dtype=np.int64).reshape(n)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(n, len(self.names))
        self.labels = np.asarray(self.labels, dtype=np.int64).reshape(n)
        self.names = [str(s) for s in self.names]
        self.cell_size = float(self.cell_size)
        parse_up_axis(self.up_axis)
        if self.features is not None:
            if self.feature_rows is None:
                raise ValueError("features need their feature_rows")
            self.feature_rows = np.asarray(self.feature_rows, dtype=np.int64).reshape(n)
            if self.feature_rows.max(initial=-1) >= self.features.shape[0]:
                raise ValueError(f"feature_rows name rows beyond the {self.features.shape[0]} of features")
        if self.object_of_cell is None:
            self.find_objects()

    # ----------------------------------------------------------------------------------------------- geometry
    def __len__(self) -> int:
        return len(self.cells)

    @property
    def ground_axes(self) -> List[str]:
        return ground_axis_names(self.up_axis)

    @property
    def centers(self) -> np.ndarray:
        """(N, 2) float64 world ground-plane coordinates of the cells' centres (metres)."""
        return (self.cells.astype(np.float64) + 0.5) * self.cell_size

    def to_world(self, ground: np.ndarray) -> np.ndarray:
        """(..., 2) ground-plane coordinates -> (..., 3) world points with the up coordinate 0."""
        ground = np.asarray(ground, dtype=np.float64)
        out = np.zeros(ground.shape[:-1] + (3,), dtype=np.float64)
        a0, a1 = parse_up_axis(self.up_axis)[2]
        out[..., a0], out[..., a1] = ground[..., 0], ground[..., 1]
        return out

    @property
    def centers_3d(self) -> np.ndarray:
        """(N, 3) world coordinates of the cells' centres, the up coordinate 0."""
        return self.to_world(self.centers)

    def bounds(self):
        """(lo, hi): (2,) int64 inclusive cell-index range of the observed cells along each ground axis."""
        if len(self.cells) == 0:
            raise ValueError("the map has no observed cell")
        return self.cells.min(0), self.cells.max(0)

    def dense(self, unseen: int = -2) -> np.ndarray:
        """(span_i, span_j) int64 grid over the observed cells' bounding rectangle, indexed ``[i - lo_i, j - lo_j]``:
        the label of each cell (-1 observed without object), ``unseen`` where not observed."""
        lo, hi = self.bounds()
        grid = np.full(tuple(hi - lo + 1), unseen, dtype=np.int64)
        d = self.cells - lo
        grid[d[:, 0], d[:, 1]] = self.labels
        return grid

    # ----------------------------------------------------------------------------------------------- objects
    def find_objects(self) -> List[MapObject]:
        """Merge 8-connected cells of one class into object instances (ids in class order, then in the order of
        their first cell along i, then j); sets :attr:`objects` and :attr:`object_of_cell`."""
        from scipy import ndimage

        n = len(self.cells)
        self.object_of_cell = np.full(n, -1, dtype=np.int64)
        self.objects = []
        occupied = self.labels >= 0
        if not occupied.any():
            return self.objects
        lo, _ = self.bounds()
        grid = self.dense()
        d = self.cells - lo
        component = np.zeros(n, dtype=np.int64)
        count = 0
        for c in np.unique(self.labels[occupied]):  # a loop over the classes present
            parts, found = ndimage.label(grid == c, structure=np.ones((3, 3), dtype=bool))
            mine = self.labels == c
            component[mine] = parts[d[mine, 0], d[mine, 1]] + count
            count += found
        self.object_of_cell[occupied] = component[occupied] - 1
        # per-object aggregates over its cells, cells sorted by object (then by cell order)
        order = np.argsort(self.object_of_cell, kind="stable")
        order = order[self.object_of_cell[order] >= 0]
        obj = self.object_of_cell[order]
        starts = np.flatnonzero(np.r_[True, obj[1:] != obj[:-1]])
        cells = self.cells[order]
        centers = self.centers[order]
        label = self.labels[order]
        own = self.scores[order, label].astype(np.float64)
        sizes = np.diff(np.r_[starts, len(order)])
        centroid = np.add.reduceat(centers, starts, axis=0) / sizes[:, None]
        score = np.add.reduceat(own, starts) / sizes
        views = np.add.reduceat(self.views[order], starts)
        lo_c = np.minimum.reduceat(cells, starts, axis=0) * self.cell_size
        hi_c = (np.maximum.reduceat(cells, starts, axis=0) + 1) * self.cell_size
        position = self.to_world(centroid)
        for k, (s, e) in enumerate(zip(starts, np.r_[starts[1:], len(order)])):  # a loop over the objects found
            c = int(label[s])
            self.objects.append(MapObject(
                id=k, label=c, name=self.names[c], score=float(score[k]), centroid=centroid[k], position=position[k],
                extent_min=lo_c[k].astype(np.float64), extent_max=hi_c[k].astype(np.float64), cells=cells[s:e],
                views=int(views[k])))
        return self.objects

    def object_embeddings(self) -> torch.Tensor:
        """(objects, D) each object's normalised mean embedding: the sum of its cells' M over the sum of their V,
        normalised."""
        if self.features is None:
            raise ValueError("this map holds no cell features (read back from cells.npz?): build it from the memory "
                             "to query it")
        n_obj = len(self.objects)
        sums = torch.zeros(n_obj, self.features.shape[1], dtype=torch.float32)
        obj = torch.from_numpy(self.object_of_cell)
        rows = torch.from_numpy(self.feature_rows)
        written = (obj >= 0) & (rows >= 0)  # an explicit memory's object cell always holds a feature
        sums.index_add_(0, obj[written], self.features[rows[written]].to(torch.float32))
        views = torch.zeros(n_obj, dtype=torch.float32)
        views.index_add_(0, obj[obj >= 0], torch.from_numpy(self.views)[obj >= 0].to(torch.float32))
        mean = sums / views.clamp(min=1)[:, None]
        return torch.nn.functional.normalize(mean, dim=1)

    # ----------------------------------------------------------------------------------------------- queries
    def query(self, embedding, top: int = 5) -> Dict[str, List[Dict]]:
        """The ``top`` objects and the ``top`` cells holding a feature most similar (cosine) to ``embedding`` (D,),
        best first: ``{"objects": [...], "cells": [...]}``, each with its ground-plane ``position`` (metres), its
        3-D ``position_3d`` (up coordinate 0) and ``similarity``."""
        if self.features is None:
            self.object_embeddings()  # raises the error naming what is missing
        q = torch.as_tensor(np.asarray(embedding, dtype=np.float32) if not torch.is_tensor(embedding) else embedding)
        q = q.detach().to("cpu", torch.float32).reshape(-1)
        D = self.features.shape[1]
        if q.numel() != D:
            raise ValueError(f"the query embedding has {q.numel()} values, the memory's embeddings {D}")
        if not bool(torch.isfinite(q).all()) or float(q.norm()) == 0:
            raise ValueError("the query embedding must be finite and nonzero")
        q = q / q.norm()
        top = max(0, int(top))
        objects = []
        if self.objects:
            sim = self.object_embeddings() @ q
            best = torch.argsort(sim, descending=True, stable=True)[:top].tolist()
            for k in best:  # a loop over the objects returned
                o = self.objects[k]
                objects.append({"id": o.id, "class": o.label, "name": o.name, "similarity": round(float(sim[k]), 6),
                                "position": _floats(o.centroid), "position_3d": _floats(o.position),
                                "extent": {"min": _floats(o.extent_min), "max": _floats(o.extent_max)},
                                "cells": len(o.cells), "views": o.views, "score": round(o.score, 6)})
        rows = torch.from_numpy(np.flatnonzero(self.feature_rows >= 0))
        feats = self.features[torch.from_numpy(self.feature_rows)[rows]].to(torch.float32)
        nonzero = (feats != 0).any(dim=1)
        rows, feats = rows[nonzero], feats[nonzero]
        cells = []
        if rows.numel():
            sim = torch.nn.functional.normalize(feats, dim=1) @ q  # M / V has M's direction
            best = rows[torch.argsort(sim, descending=True, stable=True)[:top]]
            sims = torch.full((len(self),), float("nan"))
            sims[rows] = sim
            centers, centers_3d = self.centers, self.centers_3d
            for r in best.tolist():  # a loop over the cells returned
                lab = int(self.labels[r])
                cells.append({"cell": self.cells[r].tolist(), "similarity": round(float(sims[r]), 6),
                              "position": _floats(centers[r]), "position_3d": _floats(centers_3d[r]),
                              "views": int(self.views[r]), "class": lab, "name": self.names[lab] if lab >= 0 else None,
                              "object": int(self.object_of_cell[r])})
        return {"objects": objects, "cells": cells}

    # ----------------------------------------------------------------------------------------------- summary
    def objects_json(self) -> Dict:
        """What ``objects.json`` holds: the grid, the vocabulary and the objects."""
        return {"kind": self.kind, "cell_size": self.cell_size, "up_axis": self.up_axis,
                "ground_axes": self.ground_axes, "vocabulary": list(self.names),
                "cells": len(self), "objects": [o.to_json() for o in self.objects]}


def build_semantic_map(state, kind: str, names: Sequence[str], class_embeddings,
                       cell_labels: Optional[torch.Tensor] = None) -> SemanticMap:
    """The :class:`SemanticMap` of a memory state.

    Args:
        state: a :class:`~detic_memory.memory.MemoryState` of an object memory (any device; read, not changed).
        kind: the memory's type (``memory.kind``): ``"implicit_object"`` or ``"explicit_object"``; others raise a
            ValueError naming it.
        names: the C class names.
        class_embeddings: (C, D) class text embeddings (normalised here), D the memory's feature size.
        cell_labels: for the explicit memory, its ``cell_labels(state)`` (Eq. 11-12, computed with these
            ``class_embeddings``; -1 for an unoccupied cell), in the state's row order. Without them a cell holds
            an object when it has a nonzero feature, and takes the class of highest score.
    """
    check_memory_kind(kind)
    state_kind = getattr(state, "kind", "")
    if state_kind and state_kind != kind:
        raise ValueError(f"the state is a {state_kind!r} memory's, not {kind!r}")
    if kind == "explicit_object" and cell_labels is None:
        raise ValueError("the explicit object memory's cells take its own labels: pass cell_labels="
                         "memory.cell_labels(state), computed with the same class embeddings")
    names = [str(s) for s in names]
    emb = torch.as_tensor(class_embeddings).detach().to("cpu", torch.float32)
    if emb.dim() != 2 or emb.shape[0] != len(names) or emb.shape[0] == 0:
        raise ValueError(f"class_embeddings must be (C, D) with C = {len(names)} names (C > 0), got "
                         f"{tuple(emb.shape)}")
    if emb.shape[1] != state.feature_dim:
        raise ValueError(f"the class embeddings have {emb.shape[1]} values, the memory's embeddings "
                         f"{state.feature_dim}")
    emb = torch.nn.functional.normalize(emb, dim=1)
    n = state.num_cells
    views = state.counts[:n].detach().to("cpu")
    seen = views > 0
    cells = state.cells().detach().to("cpu")[seen]
    fi = state.feature_index[:n].detach().to("cpu")[seen]
    views = views[seen]
    has = fi >= 0
    table = state.features[: state.num_feature_rows].detach().to("cpu", torch.float32)[fi[has]]  # (F, D)
    rows = torch.full((len(fi),), -1, dtype=torch.int64)
    rows[has] = torch.arange(int(has.sum()))
    holds = torch.zeros(len(fi), dtype=torch.bool)
    scores = torch.zeros(len(fi), emb.shape[0], dtype=torch.float32)
    holds[has], scores[has] = _object_scores(table, emb)
    if cell_labels is not None:
        labels = torch.as_tensor(cell_labels).detach().to("cpu", torch.int64).reshape(-1)
        if labels.numel() != n:
            raise ValueError(f"cell_labels has {labels.numel()} entries for {n} cells")
        labels = labels[seen]
        if bool((labels >= len(names)).any()):
            raise ValueError(f"cell_labels name classes beyond the {len(names)} of the vocabulary")
    else:
        labels = _labels(holds, scores)
    return SemanticMap(cells=cells.numpy(), views=views.numpy(), scores=scores.numpy(), labels=labels.numpy(),
                       names=names, cell_size=state.cell_size, up_axis=state.up_axis, kind=kind, features=table,
                       feature_rows=rows.numpy())


def _object_scores(table: torch.Tensor, emb: torch.Tensor):
    """(holds (F,), scores (F, C)) of the stored features ``table`` (F, D) float32 against the normalised class
    embeddings ``emb`` (C, D): whether a row holds an object (a nonzero feature), and its cosine with each class
    (the direction of M, that of M / V)."""
    return (table != 0).any(dim=1), torch.nn.functional.normalize(table, dim=1) @ emb.t()


def _labels(holds: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
    """The class of highest score of each cell holding an object, -1 elsewhere: the labelling of every map."""
    best = scores.argmax(dim=1)
    return torch.where(holds, best, torch.full_like(best, -1))


def cell_classes(state, class_embeddings, cell_labels: Optional[torch.Tensor] = None):
    """(cells (N, 2), labels (N,)) of every cell of an object memory's ``state``, in its row order, on the state's
    device (nothing of the state is copied): the labels of :func:`build_semantic_map` (``cell_labels``, the explicit
    memory's own, when given; else the class of highest cosine for a cell holding an object feature, -1 for the
    others), for drawing a memory as it is written."""
    cells = state.cells()
    if cell_labels is not None:
        return cells, torch.as_tensor(cell_labels).to(torch.long)
    n = state.num_cells
    fi = state.feature_index[:n]
    has = fi >= 0
    emb = torch.nn.functional.normalize(torch.as_tensor(class_embeddings).detach().to(fi.device, torch.float32), dim=1)
    holds, scores = _object_scores(state.features.index_select(0, fi[has]).to(torch.float32), emb)
    labels = torch.full((n,), -1, dtype=torch.long, device=fi.device)
    labels[has] = _labels(holds, scores)
    return cells, labels
