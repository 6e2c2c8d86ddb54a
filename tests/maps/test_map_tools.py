"""The model-side glue of semantic maps (detic_memory/maps/memory_maps.py) and tools/export_map.py, tools/query_memory.py
end to end on a memory file written by hand.

The synthetic implicit-object config's model (built on CPU, no weights: only its memory module and its classifier's
15 class text embeddings T are used), cell size 0.25 m. Stream "kitchen": class 3 at cells (2, 3), (3, 3), class 7
at (-1, -2) (M = V T[c]), (0, 0) seen without object. The tools take the config's vocabulary (T, named by the
synthetic test split's 15 classes); a free-text query is encoded by a small random CLIP model (tests/helpers.py).
"""
import json
import os
import types

import pytest
import torch

from detic_memory.config import load_config
from detic_memory.data.classes import PAPER_15_CLASSES
from detic_memory.maps.memory_maps import (
    export_memory_map,
    has_semantic_map,
    memory_semantic_map,
    model_vocabulary,
    query_memory,
)
from detic_memory.memory import ExplicitObjectMemory, ImplicitPixelMemory
from detic_memory.memory.grid import cell_keys
from detic_memory.modeling import MemoryStore, build_model
from detic_memory.modeling.object_embeddings import text_embeddings
from detic_memory.vocabulary import Vocabulary, clip_text_embeddings

import helpers

CONFIG = helpers.SYNTHETIC_IMPLICIT_OBJECT
PIXEL_CONFIG = os.path.join(helpers.REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml")
OPTS = ["MODEL.MEMORY.CELL_SIZE", "0.25"]


def fill(state, entries):
    """entries: (cell, V, M or None)."""
    rows = state.insert(cell_keys(torch.tensor([c for c, _, _ in entries])))
    state.counts[rows] = torch.tensor([v for _, v, _ in entries])
    written = [k for k, (_, _, m) in enumerate(entries) if m is not None]
    frows = state.ensure_feature_rows(rows[written])
    state.features[frows] = torch.stack([entries[k][2] for k in written]).to(state.features.dtype)
    return state


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = build_model(load_config(CONFIG, OPTS))
    m.eval()
    T = text_embeddings(m.roi_heads).detach()
    m.memory_store.set("kitchen", fill(m.memory.init_state(), [
        ((2, 3), 2, 2 * T[3]), ((3, 3), 4, 4 * T[3]), ((-1, -2), 3, 3 * T[7]), ((0, 0), 1, None)]))
    m.memory_store.set("hall", fill(m.memory.init_state(), [((0, 0), 1, T[5]), ((1, 0), 1, None)]))
    return m


@pytest.fixture(scope="module")
def memory_file(model, tmp_path_factory):
    folder = tmp_path_factory.mktemp("memory")
    model.save_memory(str(folder / "kitchen.pth"), ["kitchen"])
    model.save_memory(str(folder / "two.pth"))
    return folder


@pytest.fixture
def names():
    """The tools' default vocabulary: the config's classifier, named by its test dataset's classes."""
    return list(PAPER_15_CLASSES)


# -------------------------------------------------------------------------------------------- glue
def test_map_and_query_of_a_model(model, tmp_path):
    assert has_semantic_map(model)
    names, emb = model_vocabulary(model)
    assert names[3] == "class 3" and emb.shape == (15, 512)
    smap = memory_semantic_map(model, "kitchen")
    assert [(o.name, o.centroid.tolist()) for o in smap.objects] == [("class 3", [0.75, 0.875]),
                                                                    ("class 7", [-0.125, -0.375])]
    result = query_memory(model, "kitchen", emb[7], top=2)
    assert result["objects"][0]["name"] == "class 7" and result["objects"][0]["position"] == [-0.125, -0.375]
    assert result["objects"][0]["similarity"] == pytest.approx(1.0, abs=1e-5)
    assert result["cells"][0]["cell"] == [-1, -2]
    paths = export_memory_map(model, "kitchen", str(tmp_path))
    assert sorted(os.path.basename(p) for p in paths.values()) == sorted(
        ["map.pgm", "map.yaml", "semantic_map.png", "cells.npz", "objects.json", "objects.ply"])
    assert "origin: [-0.25, -0.5, 0.0]" in open(paths["map_yaml"]).read()
    with pytest.raises(KeyError, match="no stream 'attic'.*kitchen"):
        memory_semantic_map(model, "attic")


def test_explicit_memory_labels_under_the_given_vocabulary():
    e = torch.eye(4)
    memory = ExplicitObjectMemory(torch.stack([e[2], e[0], e[1]]), feature_dim=4, cell_size=0.25)
    store = MemoryStore(memory)
    store.set(7, fill(memory.init_state(), [((0, 0), 2, 2 * e[1]), ((1, 0), 4, 1 * e[0]), ((2, 0), 1, None)]))
    fake = types.SimpleNamespace(memory=memory, memory_store=store)
    kept = memory.class_embeddings.clone()
    smap = memory_semantic_map(fake, "7", Vocabulary(["a", "b"], torch.stack([e[0], e[1]])))  # "7": as typed
    assert smap.labels.tolist() == [1, -1, -1]  # (1, 0): occupancy 1/4 < 0.4
    assert [o.name for o in smap.objects] == ["b"]
    assert torch.equal(memory.class_embeddings, kept)  # the memory's own vocabulary is back


def test_memories_without_objects_are_refused():
    pixel = ImplicitPixelMemory(pixel_dim=8, hidden_dim=4)
    fake = types.SimpleNamespace(memory=pixel, memory_store=MemoryStore(pixel))
    assert not has_semantic_map(fake)
    with pytest.raises(ValueError, match="'implicit_pixel' memory stores no object embeddings"):
        memory_semantic_map(fake, "kitchen")


# -------------------------------------------------------------------------------------------- tools
def test_export_map_tool(memory_file, tmp_path, names, capsys):
    export_map = helpers.load_tool("export_map")
    out = tmp_path / "one"
    assert export_map.main(["--config-file", CONFIG, "--memory", str(memory_file / "kitchen.pth"),
                            "--output", str(out)] + OPTS) == 0
    printed = capsys.readouterr().out
    assert "stream kitchen" in printed and str(out / "map.yaml") in printed
    doc = json.load(open(out / "objects.json"))
    assert [(o["name"], o["centroid"]) for o in doc["objects"]] == [(names[3], [0.75, 0.875]),
                                                                    (names[7], [-0.125, -0.375])]
    data = open(out / "map.pgm", "rb").read()
    assert data.startswith(b"P5\n5 6\n255\n")  # i in [-1, 3], j in [-2, 3]
    # every stream of a file of two: one folder each
    out = tmp_path / "two"
    export_map.main(["--config-file", CONFIG, "--memory", str(memory_file / "two.pth"), "--output", str(out)] + OPTS)
    assert sorted(os.listdir(out)) == ["hall", "kitchen"]
    assert json.load(open(out / "hall" / "objects.json"))["objects"][0]["name"] == names[5]
    export_map.main(["--config-file", CONFIG, "--memory", str(memory_file / "two.pth"), "--output",
                     str(tmp_path / "hall"), "--stream-id", "hall"] + OPTS)
    assert os.path.isfile(tmp_path / "hall" / "map.pgm")


def test_query_memory_tool(model, memory_file, names, tiny_clip, tmp_path, capsys):
    query_memory_tool = helpers.load_tool("query_memory")
    base = ["--config-file", CONFIG, "--memory", str(memory_file / "kitchen.pth")]
    cache = str(tmp_path / "cache")
    assert query_memory_tool.main(base + ["--text", "a red mug", "--clip-weights", tiny_clip, "--embedding-cache",
                                          cache, "--json"] + OPTS) == 0
    result = json.loads(capsys.readouterr().out)
    # the object whose stored embedding (T[3] or T[7]) is nearer the text's CLIP embedding comes first
    q = clip_text_embeddings(["a red mug"], tiny_clip, cache_dir=cache)[0]
    T = text_embeddings(model.roi_heads).detach()
    nearer, position = (3, [0.75, 0.875]) if float(q @ T[3]) > float(q @ T[7]) else (7, [-0.125, -0.375])
    first = result["streams"]["kitchen"]["objects"][0]
    assert (first["name"], first["position"]) == (names[nearer], position)
    assert first["similarity"] == pytest.approx(float(q @ T[nearer]), abs=1e-5)
    query_memory_tool.main(base + ["--class", names[3], "--top", "1"] + OPTS)
    printed = capsys.readouterr().out
    assert f"{names[3]} #0 at (0.750, 0.875) m" in printed and names[7] not in printed
    with pytest.raises(ValueError, match="'armchair' is not in the vocabulary"):
        query_memory_tool.main(base + ["--class", "armchair"] + OPTS)


def test_tools_name_what_is_wrong(memory_file, tmp_path):
    export_map = helpers.load_tool("export_map")
    args = ["--config-file", CONFIG, "--output", str(tmp_path)]
    with pytest.raises(FileNotFoundError, match="missing.pth: no such file"):
        export_map.main(args + ["--memory", str(tmp_path / "missing.pth")])
    with pytest.raises(KeyError, match="kitchen.pth has no stream 'attic'"):
        export_map.main(args + ["--memory", str(memory_file / "kitchen.pth"), "--stream-id", "attic"] + OPTS)
    with pytest.raises(ValueError, match="ImplicitPixelMemory.yaml: a 'implicit_pixel' memory stores no object"):
        export_map.main(["--config-file", PIXEL_CONFIG, "--output", str(tmp_path), "--memory",
                         str(memory_file / "kitchen.pth")])
    assert not os.listdir(tmp_path)
