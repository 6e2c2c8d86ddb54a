"""The text-embedding files the project ships in datasets/metadata/, and how configs find them."""
import json
import os

import numpy as np
import pytest
import torch
from detectron2.data.datasets.lvis_v1_categories import LVIS_CATEGORIES

from detic_memory.data.classes import PAPER_15_CLASSES, load_class_info
from detic_memory.modeling import load_text_embeddings
from detic_memory.paths import metadata_dir, metadata_file, resolve_project_path

from helpers import REPO

METADATA = os.path.join(REPO, "datasets", "metadata")


def test_metadata_folder_is_the_projects_own():
    assert metadata_dir() == METADATA
    names = sorted(os.listdir(METADATA))
    for name in ("classes.json", "coco_clip_a+cname.npy", "lvis_v1_clip_a+cname.npy", "mp3d_clip.npy",
                 "mp3d_clip_synonyms.npy"):
        assert name in names


@pytest.mark.parametrize("name, rows", [("mp3d_clip.npy", 20), ("mp3d_clip_synonyms.npy", 20),
                                        ("lvis_v1_clip_a+cname.npy", len(LVIS_CATEGORIES)),
                                        ("coco_clip_a+cname.npy", 80)])
def test_embedding_files_are_clip_sized_and_unnormalised(name, rows):
    array = np.load(os.path.join(METADATA, name))
    assert array.shape == (rows, 512)  # CLIP ViT-B/32 text embeddings, one row per class
    norms = np.linalg.norm(array.astype(np.float32), axis=1)
    assert np.all(norms > 1.5)  # raw CLIP outputs (about 10), not unit vectors: the classifier normalises them


def test_classes_json_rows_and_synonyms_match_the_embedding_files():
    info = load_class_info()
    rows, synonym_rows = info["rows_of_npy_files"], info["synonym_rows"]
    assert len(rows) == len(synonym_rows) == 20
    assert info["paper_15_classes"] == PAPER_15_CLASSES and all(c in rows for c in PAPER_15_CLASSES)
    plain = np.load(os.path.join(METADATA, "mp3d_clip.npy")).astype(np.float32)
    synonyms = np.load(os.path.join(METADATA, "mp3d_clip_synonyms.npy")).astype(np.float32)
    for i, (name, synonym) in enumerate(zip(rows, synonym_rows)):
        # a class without a synonym keeps its own embedding; one with a synonym has another one
        assert np.array_equal(plain[i], synonyms[i]) == (name == synonym)
    # real CLIP embeddings: "couch" is nearer to "sofa" than to "toilet"
    unit = lambda v: v / np.linalg.norm(v)
    sofa, toilet = unit(plain[rows.index("sofa")]), unit(plain[rows.index("toilet")])
    couch = unit(synonyms[rows.index("sofa")])
    assert couch @ sofa > couch @ toilet + 0.1


def test_relative_config_paths_resolve_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = "datasets/metadata/mp3d_clip.npy"
    assert not os.path.exists(path)
    assert resolve_project_path(path) == os.path.join(REPO, path)
    embeddings = load_text_embeddings(path, rows=[0, 19])
    expected = np.load(os.path.join(METADATA, "mp3d_clip.npy")).astype(np.float32)[[0, 19]]
    torch.testing.assert_close(embeddings, torch.from_numpy(expected))
    # a file in the current folder wins over the project's
    (tmp_path / "datasets" / "metadata").mkdir(parents=True)
    np.save(tmp_path / path, np.ones((2, 512), dtype=np.float32))
    assert resolve_project_path(path) == path
    assert load_text_embeddings(path).sum().item() == 1024.0


def test_missing_metadata_names_the_folder_and_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv("DETIC_MEMORY_METADATA", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"classes.json not found.*DETIC_MEMORY_METADATA"):
        load_class_info()
    (tmp_path / "classes.json").write_text("{not json")
    with pytest.raises(ValueError, match="classes.json: not valid JSON"):
        load_class_info()
    (tmp_path / "classes.json").write_text(json.dumps({"rows_of_npy_files": []}))
    with pytest.raises(FileNotFoundError, match="mp3d_clip.npy not found"):
        metadata_file("mp3d_clip.npy")
