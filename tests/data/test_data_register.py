"""Dataset registration and the episode loaders on a tiny generated split."""
import os

import pytest
from detectron2.config import get_cfg
from detectron2.data import DatasetCatalog, MetadataCatalog

from detic_memory import add_detic_memory_config
from detic_memory.data import (
    build_embodied_test_loader,
    build_embodied_train_loader,
    register_all_embodied_synthetic,
    register_embodied_dataset,
)
from detic_memory.data.classes import PAPER_15_CLASSES
from embodied_bench.synthetic.generate import generate_split

from helpers import REPO


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("datasets")
    generate_split(str(r / "synthetic" / "mini"), "val", 1, 2, 3, (64, 48), seed=1, progress=False)
    return str(r)


def test_builtin_names_and_metadata(root):
    assert "embodied_synthetic_train" in DatasetCatalog.list()  # registered on import
    names = register_all_embodied_synthetic(root)
    assert names == ["embodied_synthetic_mini"]  # the standard names exist already; the extra folder is found
    meta = MetadataCatalog.get("embodied_synthetic_mini")
    assert meta.thing_classes == PAPER_15_CLASSES and meta.evaluator_type == "embodied_ap50"
    # the CLIP embeddings shipped in datasets/metadata/: rows of mp3d_clip.npy in classes.json order
    assert meta.embedding_file == os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")
    assert len(meta.embedding_rows) == 15
    assert meta.embedding_rows[0] == 0 and meta.embedding_rows[-1] == 19  # bed, tv_monitor
    assert meta.synonym_classes[0] == "cot" and meta.synonym_classes[-1] == "television"
    dicts = DatasetCatalog.get("embodied_synthetic_mini")
    assert len(dicts) == 6
    assert [(d["episode_id"], d["frame_index"]) for d in dicts] == [(e, f) for e in range(2) for f in range(3)]
    assert os.path.isabs(dicts[0]["file_name"]) and os.path.isfile(dicts[0]["depth_file_name"])
    assert all(0 <= a["category_id"] < 15 for d in dicts for a in d["annotations"])


def test_episode_loaders(root):
    register_embodied_dataset("mini_for_loader", os.path.join(root, "synthetic", "mini", "annotations.json"))
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.DATASETS.TRAIN = ("mini_for_loader",)
    cfg.DATALOADER.FRAMES_PER_EPISODE = 3
    cfg.DATALOADER.NUM_WORKERS = 0
    cfg.INPUT.MIN_SIZE_TRAIN = (48,)
    cfg.INPUT.MIN_SIZE_TEST = 48
    batch = next(iter(build_embodied_train_loader(cfg, seed=0)))
    assert len(batch) == 6
    assert [b["frame_index"] for b in batch] == [0, 1, 2, 0, 1, 2]
    assert {b["episode_id"] for b in batch[:3]} != {b["episode_id"] for b in batch[3:]}
    assert all(b["depth"].shape == b["image"].shape[1:] for b in batch) and "instances" in batch[0]
    cfg.TEST.MEMORY_PROTOCOL = "scene_x2"
    walk = [x[0] for x in build_embodied_test_loader(cfg, "mini_for_loader")]
    assert [(x["pass_index"], x["episode_id"], x["frame_index"]) for x in walk] == \
        [(p, e, f) for p in range(2) for e in range(2) for f in range(3)]
    assert [x["memory_reset"] for x in walk].count(True) == 1
