"""Semantic maps of hand-written memories (detic_memory/maps/semantic_map.py) and their files (maps/files.py).

The memory (cell size 0.25 m, up axis z, D = 4; classes "chair" ~ e0, "mug" ~ e1, "plant" ~ e2):

    cell      V   M                          holds
    (2, 3)    2   2 (e0 + 0.2 e1)            chair
    (3, 3)    4   4 (e0 + 0.1 e2)            chair   -> one object with (2, 3)
    (-1, -2)  3   3 (0.1 e0 + e1)            mug
    (0, 0)    1   no feature row             free
    (1, 1)    5   a zero feature row          free (implicit); the explicit memory's fixture writes 1 e0 there:
                                              occupancy 1/5 < 0.4, free too
    (3, 2)    2   no feature row             free

Observed rectangle: i in [-1, 3] (5 columns), j in [-2, 3] (6 rows). map.yaml origin = (-1 x 0.25, -2 x 0.25);
pixel (row, col) of cell (i, j) = (3 - j, i + 1).
"""
import json
import math

import numpy as np
import pytest
import torch
from PIL import Image
from plyfile import PlyData

from detic_memory.maps.files import export_semantic_map, load_cells, map_yaml, occupancy_image, scale_bar_length
from detic_memory.maps.semantic_map import SemanticMap, build_semantic_map, cell_classes, check_memory_kind
from detic_memory.memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory
from detic_memory.memory.grid import cell_keys
from detic_memory.visualization import PALETTE

e = torch.eye(4)
NAMES = ["chair", "mug", "plant"]
CLASSES = torch.stack([e[0], e[1], e[2]]) * torch.tensor([[2.0], [0.5], [3.0]])  # not normalised on purpose
CELL = 0.25


def fill(state, entries):
    """entries: (cell, V, M or None for no feature row)."""
    rows = state.insert(cell_keys(torch.tensor([c for c, _, _ in entries])))
    state.counts[rows] = torch.tensor([v for _, v, _ in entries])
    written = [k for k, (_, _, m) in enumerate(entries) if m is not None]
    if not written:
        return state
    frows = state.ensure_feature_rows(rows[written])
    state.features[frows] = torch.stack([entries[k][2] for k in written])
    return state


def implicit_state():
    mem = ImplicitObjectMemory(feature_dim=4, cell_size=CELL)
    st = fill(mem.init_state(), [((2, 3), 2, 2 * (e[0] + 0.2 * e[1])), ((3, 3), 4, 4 * (e[0] + 0.1 * e[2])),
                                 ((-1, -2), 3, 3 * (0.1 * e[0] + e[1])), ((0, 0), 1, None),
                                 ((1, 1), 5, torch.zeros(4)), ((3, 2), 2, None)])
    return mem, st


def explicit_state(class_embeddings=CLASSES):
    unit = torch.nn.functional.normalize
    mem = ExplicitObjectMemory(class_embeddings, feature_dim=4, cell_size=CELL)
    st = fill(mem.init_state(), [((2, 3), 2, 2 * unit(e[0] + 0.2 * e[1], dim=0)),
                                 ((3, 3), 4, 2 * unit(e[0] + 0.1 * e[2], dim=0)),  # occupancy 2/4 >= 0.4
                                 ((-1, -2), 3, 3 * unit(0.1 * e[0] + e[1], dim=0)), ((0, 0), 1, None),
                                 ((1, 1), 5, e[0]), ((3, 2), 2, None)])  # occupancy 1/5 < 0.4
    return mem, st


def implicit_map():
    _, st = implicit_state()
    return build_semantic_map(st, "implicit_object", NAMES, CLASSES)


def explicit_map():
    mem, st = explicit_state()
    return build_semantic_map(st, "explicit_object", NAMES, CLASSES, cell_labels=mem.cell_labels(st))


def by_cell(smap, values):
    return {tuple(c): v for c, v in zip(smap.cells.tolist(), np.asarray(values).tolist())}


@pytest.mark.parametrize("make", [implicit_map, explicit_map])
def test_cells_labels_and_scores(make):
    smap = make()
    assert len(smap) == 6
    assert by_cell(smap, smap.labels) == {(2, 3): 0, (3, 3): 0, (-1, -2): 1, (0, 0): -1, (1, 1): -1, (3, 2): -1}
    assert by_cell(smap, smap.views) == {(2, 3): 2, (3, 3): 4, (-1, -2): 3, (0, 0): 1, (1, 1): 5, (3, 2): 2}
    scores = by_cell(smap, smap.scores)
    assert np.allclose(scores[(2, 3)], [1 / math.sqrt(1.04), 0.2 / math.sqrt(1.04), 0], atol=1e-6)
    assert np.allclose(scores[(-1, -2)], [0.1 / math.sqrt(1.01), 1 / math.sqrt(1.01), 0], atol=1e-6)
    assert np.allclose(scores[(0, 0)], 0)
    centers = by_cell(smap, smap.centers)
    assert centers[(-1, -2)] == [-0.125, -0.375] and centers[(3, 3)] == [0.875, 0.875]
    assert by_cell(smap, smap.centers_3d)[(2, 3)] == [0.625, 0.875, 0.0]


def test_explicit_labels_follow_occupancy_not_a_nonzero_feature():
    mem, st = explicit_state()
    # (1, 1) holds a feature near "chair" but was occupied in only 1 of 5 views: free
    assert by_cell(explicit_map(), explicit_map().scores)[(1, 1)][0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="cell_labels"):
        build_semantic_map(st, "explicit_object", NAMES, CLASSES)


@pytest.mark.parametrize("make", [implicit_map, explicit_map])
def test_objects_are_merged_cells_of_one_class(make):
    smap = make()
    assert [(o.id, o.name) for o in smap.objects] == [(0, "chair"), (1, "mug")]
    chair, mug = smap.objects
    assert chair.cells.tolist() == [[2, 3], [3, 3]] and mug.cells.tolist() == [[-1, -2]]
    assert chair.centroid.tolist() == [0.75, 0.875] and chair.position.tolist() == [0.75, 0.875, 0.0]
    assert chair.extent_min.tolist() == [0.5, 0.75] and chair.extent_max.tolist() == [1.0, 1.0]
    assert chair.size.tolist() == [0.5, 0.25]
    assert mug.centroid.tolist() == [-0.125, -0.375]
    assert mug.extent_min.tolist() == [-0.25, -0.5] and mug.extent_max.tolist() == [0.0, -0.25]
    assert (chair.views, mug.views) == (6, 3)
    expected = (1 / math.sqrt(1.04) + 1 / math.sqrt(1.01)) / 2  # cosines of (2, 3) and (3, 3) with "chair"
    assert chair.score == pytest.approx(expected, abs=1e-6)
    assert by_cell(smap, smap.object_of_cell) == {(2, 3): 0, (3, 3): 0, (-1, -2): 1, (0, 0): -1, (1, 1): -1,
                                                  (3, 2): -1}


def test_eight_connected_cells_merge_and_classes_stay_apart():
    cells = [[0, 0], [1, 1], [3, 1], [0, 1], [5, 5], [2, 0]]
    labels = [0, 0, 0, 1, 0, -1]  # (0,0)-(1,1) diagonal: one; (3,1) apart; (0,1) another class; (5,5) far
    smap = SemanticMap(cells=cells, views=[1] * 6, scores=np.zeros((6, 2)), labels=labels, names=["a", "b"],
                       cell_size=1.0)
    assert [(o.label, o.cells.tolist()) for o in smap.objects] == [
        (0, [[0, 0], [1, 1]]), (0, [[3, 1]]), (0, [[5, 5]]), (1, [[0, 1]])]


@pytest.mark.parametrize("make", [implicit_map, explicit_map])
def test_query_with_a_class_embedding_finds_its_object_first(make):
    smap = make()
    result = smap.query(7 * e[1], top=5)  # "mug"'s direction, any length
    first = result["objects"][0]
    assert first["name"] == "mug" and first["position"] == [-0.125, -0.375]
    assert first["position_3d"] == [-0.125, -0.375, 0.0]
    assert first["similarity"] == pytest.approx(1 / math.sqrt(1.01), abs=1e-6)
    assert [o["name"] for o in result["objects"]] == ["mug", "chair"]
    cell = result["cells"][0]
    assert cell["cell"] == [-1, -2] and cell["position"] == [-0.125, -0.375] and cell["object"] == 1
    chair = smap.query(e[0].numpy(), top=1)
    assert [o["name"] for o in chair["objects"]] == ["chair"] and len(chair["cells"]) == 1
    with pytest.raises(ValueError, match="4"):
        smap.query(torch.ones(3))


def test_object_embedding_is_the_normalised_sum_over_its_cells():
    smap = implicit_map()
    assert smap.features.shape == (4, 4)  # the cells holding a feature row only: (2, 3), (3, 3), (-1, -2), (1, 1)
    emb = smap.object_embeddings()
    chair = 2 * (e[0] + 0.2 * e[1]) + 4 * (e[0] + 0.1 * e[2])
    assert torch.allclose(emb[0], chair / chair.norm(), atol=1e-6)


def test_memories_without_object_embeddings_are_refused():
    pixel = ImplicitPixelMemory(pixel_dim=8, hidden_dim=4)
    for kind in ("implicit_pixel", "mamba", "mamba_pixel"):
        with pytest.raises(ValueError, match=repr(kind)):
            check_memory_kind(kind)
    with pytest.raises(ValueError, match="'implicit_pixel' memory stores no object embeddings"):
        build_semantic_map(pixel.init_state(), pixel.kind, NAMES, CLASSES)
    _, st = implicit_state()
    with pytest.raises(ValueError, match="not 'explicit_object'"):
        build_semantic_map(st, "explicit_object", NAMES, CLASSES, cell_labels=torch.zeros(6))
    with pytest.raises(ValueError, match="embeddings have 3 values"):
        build_semantic_map(st, "implicit_object", NAMES, torch.eye(3))


def test_cells_never_viewed_are_not_on_the_map():
    mem, st = implicit_state()
    fill(st, [((9, 9), 0, None)])
    smap = build_semantic_map(st, "implicit_object", NAMES, CLASSES)
    assert len(smap) == 6 and [9, 9] not in smap.cells.tolist()


# -------------------------------------------------------------------------------------------- files
def test_map_server_files(tmp_path):
    paths = export_semantic_map(implicit_map(), str(tmp_path))
    yaml_text = open(paths["map_yaml"]).read()
    entries = dict(line.split(": ", 1) for line in yaml_text.splitlines() if line and not line.startswith("#"))
    assert entries == {"image": "map.pgm", "mode": "trinary", "resolution": "0.25", "origin": "[-0.25, -0.5, 0.0]",
                       "negate": "0", "occupied_thresh": "0.65", "free_thresh": "0.196"}
    assert "# map x, y = world x, y (up axis z, REP 103)" in yaml_text
    data = open(paths["map_pgm"], "rb").read()
    assert data.startswith(b"P5\n5 6\n255\n")
    pixels = np.frombuffer(data[len(b"P5\n5 6\n255\n"):], dtype=np.uint8).reshape(6, 5)
    expected = np.full((6, 5), 205, dtype=np.uint8)
    for (i, j), value in {(2, 3): 0, (3, 3): 0, (-1, -2): 0, (0, 0): 254, (1, 1): 254, (3, 2): 254}.items():
        expected[3 - j, i + 1] = value
    assert np.array_equal(pixels, expected)
    assert np.array_equal(np.asarray(Image.open(paths["map_pgm"])), expected)  # a reader agrees on the format


def test_map_yaml_names_the_ground_axes_of_another_up_axis():
    smap = SemanticMap(cells=[[1, -3]], views=[1], scores=np.zeros((1, 1)), labels=[-1], names=["a"],
                       cell_size=0.2, up_axis="y")
    text = map_yaml(smap)
    assert "# map x = world x, map y = world z (up axis y" in text
    assert "origin: [0.2, -0.6, 0.0]" in text and "resolution: 0.2" in text
    assert occupancy_image(smap).tolist() == [[254]]
    assert smap.to_world(np.array([1.0, 2.0])).tolist() == [1.0, 0.0, 2.0]


def test_cells_npz_round_trip(tmp_path):
    smap = implicit_map()
    paths = export_semantic_map(smap, str(tmp_path))
    with np.load(paths["cells"], allow_pickle=False) as data:
        assert data["cells"].dtype == np.int64 and data["scores"].dtype == np.float32
        assert np.array_equal(data["centers"], smap.centers) and data["names"].tolist() == NAMES
        assert float(data["cell_size"]) == 0.25 and str(data["up_axis"]) == "z"
    back = load_cells(paths["cells"])
    for name in ("cells", "views", "scores", "labels", "object_of_cell"):
        assert np.array_equal(getattr(back, name), getattr(smap, name)), name
    assert (back.names, back.cell_size, back.up_axis, back.kind) == (NAMES, 0.25, "z", "implicit_object")
    assert [o.to_json() for o in back.objects] == [o.to_json() for o in smap.objects]
    with pytest.raises(ValueError, match="no cell features"):
        back.query(e[0])
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        load_cells(str(tmp_path / "missing.npz"))


def test_objects_json_and_ply(tmp_path):
    paths = export_semantic_map(explicit_map(), str(tmp_path))
    doc = json.load(open(paths["objects_json"]))
    assert doc["vocabulary"] == NAMES and doc["cell_size"] == 0.25 and doc["ground_axes"] == ["x", "y"]
    chair, mug = doc["objects"]
    assert (chair["name"], chair["class"], chair["centroid"], chair["cells"]) == ("chair", 0, [0.75, 0.875],
                                                                                  [[2, 3], [3, 3]])
    assert chair["extent"] == {"min": [0.5, 0.75], "max": [1.0, 1.0], "size": [0.5, 0.25]}
    assert (mug["name"], mug["centroid"], mug["position"], mug["views"]) == ("mug", [-0.125, -0.375],
                                                                             [-0.125, -0.375, 0.0], 3)
    vertices = PlyData.read(paths["objects_ply"])["vertex"].data
    assert vertices.dtype.names == ("x", "y", "z", "red", "green", "blue", "label", "object")
    rows = sorted(tuple(v) for v in vertices.tolist())
    red = tuple(int(c) for c in PALETTE[0])
    green = tuple(int(c) for c in PALETTE[1])
    assert rows == sorted([(0.625, 0.875, 0.0) + red + (0, 0), (0.875, 0.875, 0.0) + red + (0, 0),
                           (-0.125, -0.375, 0.0) + green + (1, 1)])


def test_picture_has_the_map_a_scale_bar_and_a_legend(tmp_path):
    paths = export_semantic_map(implicit_map(), str(tmp_path), title="memory of kitchen")
    picture = np.asarray(Image.open(paths["semantic_map_png"]))
    scale = 480 // 6  # 80 pixels per cell: 5 x 6 cells
    assert picture.shape[1] == 5 * scale and picture.shape[0] > 6 * scale + 22
    assert tuple(picture[scale // 2, 4 * scale + scale // 2]) == tuple(PALETTE[0])  # (3, 3): top right
    assert tuple(picture[5 * scale + scale // 2, scale // 2]) == tuple(PALETTE[1])  # (-1, -2): bottom left
    bar = picture[6 * scale + 10]  # the scale bar's row: 0.2 m (1.25 m wide) = 0.8 cell = 64 pixels from x = 6
    black = np.flatnonzero((bar == 0).all(axis=1))
    assert black[black < 6 + 64 + 6].tolist() == list(range(6, 6 + 64))  # then its label, "0.2 m"
    assert [scale_bar_length(w) for w in (1.25, 4.0, 10.0, 30.0, 0.3)] == [0.2, 1.0, 2.0, 5.0, 0.05]


def test_an_empty_memory_has_no_map(tmp_path):
    mem = ImplicitObjectMemory(feature_dim=4, cell_size=CELL)
    smap = build_semantic_map(mem.init_state(), mem.kind, NAMES, CLASSES)
    assert len(smap) == 0 and smap.objects == [] and smap.query(e[0]) == {"objects": [], "cells": []}
    with pytest.raises(ValueError, match="no observed cell"):
        export_semantic_map(smap, str(tmp_path))


def test_the_map_modules_import_no_detectron2():
    import ast
    import os

    import detic_memory

    allowed = {"geometry", "io", "semantic_map", "visualization"}  # plugin modules free of Detectron2
    folder = os.path.dirname(detic_memory.__file__)
    for module in ("maps/semantic_map.py", "maps/files.py"):
        tree = ast.parse(open(os.path.join(folder, module)).read())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] == "detectron2" for a in node.names), module
            elif isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] != "detectron2", module
                if node.level:
                    assert node.module in allowed, (module, node.module)


def test_the_cells_drawn_while_a_stream_runs_take_the_maps_labels():
    """One labelling: cell_classes (the video's panel, on the state's device) gives every cell of the state, in row
    order, the label the semantic map gives it: by hand, (2, 3) and (3, 3) hold features nearest chair, (-1, -2)
    one nearest mug; (1, 1) holds a zero feature and (0, 0), (3, 2) none: -1."""
    _, st = implicit_state()
    cells, labels = cell_classes(st, CLASSES)
    drawn = dict(zip(map(tuple, cells.tolist()), labels.tolist()))
    assert drawn == {(2, 3): 0, (3, 3): 0, (-1, -2): 1, (0, 0): -1, (1, 1): -1, (3, 2): -1}
    assert drawn == by_cell(implicit_map(), implicit_map().labels)
    mem, st = explicit_state()
    own = mem.cell_labels(st)
    cells, labels = cell_classes(st, CLASSES, cell_labels=own)
    assert labels.tolist() == own.tolist()  # the explicit memory's own labels, as they are
    assert dict(zip(map(tuple, cells.tolist()), labels.tolist())) == by_cell(explicit_map(), explicit_map().labels)
