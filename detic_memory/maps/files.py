"""Files of a :class:`~detic_memory.maps.semantic_map.SemanticMap` for navigation stacks and viewers.

:func:`export_semantic_map` writes into one folder, each file atomically (a temporary file, then a rename):

* ``map.pgm`` + ``map.yaml``: an occupancy grid in ROS ``map_server``'s format (``mode: trinary``): a cell holding
  an object is occupied (pixel 0), an observed cell without object free (254), an unseen cell unknown (205).
  Image row 0 is the top (the largest j), column 0 the smallest i; ``origin`` is the world ground-plane position
  of the lower-left corner of the lower-left cell, ``resolution`` the cell size. For up axis z the map's x, y are
  the world's x, y (REP 103); for another up axis ``map.yaml`` names the two world axes in a comment.
* ``semantic_map.png``: the cells in their classes' colours (x right, y up), a scale bar in metres and a legend.
* ``cells.npz``: ``cells`` (N, 2) int64, ``centers`` (N, 2) world metres, ``views`` (N,), ``scores`` (N, C)
  float32, ``labels`` (N,), ``names`` (C,), ``cell_size``, ``up_axis``, ``kind`` (:func:`load_cells` reads it
  back).
* ``objects.json``: the objects (class, name, score, centroid, extent, cells, views), the vocabulary, the grid.
* ``objects.ply``: one vertex per object cell at its world centre (up coordinate 0), coloured by class, with its
  ``label`` and ``object`` id.

Plain numpy / PIL / plyfile; nothing here imports Detectron2.
"""
from __future__ import annotations

import io
import os
from typing import Dict

import numpy as np
import torch

from ..io import atomic_write, atomic_write_json
from ..visualization import PALETTE, map_picture, scale_bar_length  # noqa: F401  (scale_bar_length: public here)
from .semantic_map import SemanticMap

__all__ = ["MAP_FILES", "OCCUPIED", "FREE_PIXEL", "UNKNOWN", "occupancy_image", "map_yaml", "write_pgm",
           "semantic_map_picture", "scale_bar_length", "write_cells", "load_cells", "write_objects_ply",
           "export_semantic_map"]

OCCUPIED, FREE_PIXEL, UNKNOWN = 0, 254, 205  # map_server's trinary values (negate 0)
MAP_FILES = {"map_pgm": "map.pgm", "map_yaml": "map.yaml", "semantic_map_png": "semantic_map.png",
             "cells": "cells.npz", "objects_json": "objects.json", "objects_ply": "objects.ply"}


def _number(value: float) -> str:
    """A float for YAML: shortest round trip, to a nanometre, never ``-0.0``."""
    v = round(float(value), 9)
    return repr(v + 0.0 if v != 0 else 0.0)


# ---------------------------------------------------------------------------------------------------- occupancy
def occupancy_image(smap: SemanticMap) -> np.ndarray:
    """(H, W) uint8 map_server picture of the observed bounding rectangle: row 0 the largest j, column 0 the
    smallest i; OCCUPIED / FREE_PIXEL / UNKNOWN."""
    grid = smap.dense()  # [i - lo_i, j - lo_j]
    picture = np.full(grid.shape, UNKNOWN, dtype=np.uint8)
    picture[grid == -1] = FREE_PIXEL
    picture[grid >= 0] = OCCUPIED
    return np.ascontiguousarray(np.flipud(picture.T))


def map_yaml(smap: SemanticMap, image: str = "map.pgm", title: str = "") -> str:
    """map_server's YAML of :func:`occupancy_image` (``origin``: the lower-left corner of the lower-left cell)."""
    lo, _ = smap.bounds()
    x0, y0 = lo * smap.cell_size
    a, b = smap.ground_axes
    lines = [f"# {title}" if title else "# detic_memory semantic map",
             "# occupied: a cell holding an object; free: observed, no object; unknown: not observed"]
    if (a, b) == ("x", "y"):
        lines.append("# map x, y = world x, y (up axis z, REP 103)")
    else:
        lines.append(f"# map x = world {a}, map y = world {b} (up axis {smap.up_axis}: not REP 103's z-up frame)")
    lines += [f"image: {image}", "mode: trinary", f"resolution: {_number(smap.cell_size)}",
              f"origin: [{_number(x0)}, {_number(y0)}, 0.0]", "negate: 0", "occupied_thresh: 0.65",
              "free_thresh: 0.196", ""]
    return "\n".join(lines)


def write_pgm(path: str, picture: np.ndarray) -> None:
    """``picture`` (H, W) uint8 as a binary (P5) PGM, atomically."""
    picture = np.ascontiguousarray(picture, dtype=np.uint8)
    h, w = picture.shape
    data = f"P5\n{w} {h}\n255\n".encode("ascii") + picture.tobytes()
    atomic_write(path, lambda f: f.write(data))


# ---------------------------------------------------------------------------------------------------- picture
def semantic_map_picture(smap: SemanticMap, title: str = "", target: int = 480) -> np.ndarray:
    """(H, W, 3) uint8: the cells in their classes' colours (x right, y up), a scale bar and a legend
    (:func:`~detic_memory.visualization.map_picture`)."""
    return map_picture(torch.from_numpy(smap.cells), torch.from_numpy(smap.labels), smap.names, smap.cell_size,
                       title=title, target=target)


# ---------------------------------------------------------------------------------------------------- cells
def write_cells(path: str, smap: SemanticMap) -> None:
    """``cells.npz`` (see the module's documentation), atomically."""
    arrays = dict(cells=smap.cells, centers=smap.centers, views=smap.views, scores=smap.scores, labels=smap.labels,
                  names=np.array(smap.names, dtype=str), cell_size=np.float64(smap.cell_size),
                  up_axis=np.array(smap.up_axis), kind=np.array(smap.kind))

    def write(f):
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        f.write(buffer.getvalue())

    atomic_write(path, write)


def load_cells(path: str) -> SemanticMap:
    """The :class:`SemanticMap` of a ``cells.npz`` (its objects found again from the labels; no cell features, so
    no queries)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file")
    with np.load(path, allow_pickle=False) as data:
        missing = {"cells", "views", "scores", "labels", "names", "cell_size", "up_axis"} - set(data.files)
        if missing:
            raise ValueError(f"{path}: not a semantic map's cells.npz (missing {sorted(missing)})")
        return SemanticMap(cells=data["cells"], views=data["views"], scores=data["scores"], labels=data["labels"],
                           names=data["names"].tolist(), cell_size=float(data["cell_size"]),
                           up_axis=str(data["up_axis"]), kind=str(data["kind"]) if "kind" in data.files else "")


# ---------------------------------------------------------------------------------------------------- objects
def _object_vertices(smap: SemanticMap) -> np.ndarray:
    dtype = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
             ("label", "i4"), ("object", "i4")]
    rows = np.flatnonzero(smap.object_of_cell >= 0)
    vertices = np.zeros(len(rows), dtype=dtype)
    xyz = smap.centers_3d[rows]
    colour = PALETTE[smap.labels[rows] % len(PALETTE)]
    for k, axis in enumerate("xyz"):
        vertices[axis] = xyz[:, k]
    for k, channel in enumerate(("red", "green", "blue")):
        vertices[channel] = colour[:, k]
    vertices["label"] = smap.labels[rows]
    vertices["object"] = smap.object_of_cell[rows]
    return vertices


def write_objects_ply(path: str, smap: SemanticMap) -> None:
    """``objects.ply`` (binary): one vertex per object cell, atomically."""
    from plyfile import PlyData, PlyElement

    element = PlyElement.describe(_object_vertices(smap), "vertex")
    comments = [f"detic_memory semantic map objects, cell size {smap.cell_size} m, up axis {smap.up_axis}",
                "classes: " + ", ".join(f"{k} {name}" for k, name in enumerate(smap.names))]
    atomic_write(path, lambda f: PlyData([element], text=False, comments=comments).write(f))


# ---------------------------------------------------------------------------------------------------- all
def export_semantic_map(smap: SemanticMap, output_dir: str, title: str = "") -> Dict[str, str]:
    """Write the files of :data:`MAP_FILES` for ``smap`` into ``output_dir`` (made when missing); returns their
    paths by key. A map without an observed cell raises a ValueError (there is nothing to draw)."""
    from PIL import Image

    if len(smap) == 0:
        raise ValueError("the memory has no observed cell: there is no map to write")
    os.makedirs(output_dir, exist_ok=True)
    paths = {key: os.path.join(output_dir, name) for key, name in MAP_FILES.items()}
    write_pgm(paths["map_pgm"], occupancy_image(smap))
    text = map_yaml(smap, MAP_FILES["map_pgm"], title).encode()
    atomic_write(paths["map_yaml"], lambda f: f.write(text))
    picture = Image.fromarray(semantic_map_picture(smap, title))
    atomic_write(paths["semantic_map_png"], lambda f: picture.save(f, format="PNG"))
    write_cells(paths["cells"], smap)
    atomic_write_json(paths["objects_json"], smap.objects_json())
    write_objects_ply(paths["objects_ply"], smap)
    return paths
