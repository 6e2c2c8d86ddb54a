"""tools/dump_text_embeddings.py with the offline MiniLM encoder, and loading its file into a zero-shot head (the CLIP
path: tests/runtime/test_vocabulary.py)."""
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import detic_memory  # noqa: F401
from detic_memory import add_detic_memory_config, build_model

from helpers import REPO

TOOL = os.path.join(REPO, "tools", "dump_text_embeddings.py")


def run_tool(*args):
    return subprocess.run([sys.executable, TOOL, *args], capture_output=True, text=True, cwd=REPO)


@pytest.mark.slow
def test_dump_embeddings_and_use_them_as_a_vocabulary(tmp_path):
    out = str(tmp_path / "vocab.npy")
    result = run_tool("--encoder", "minilm", "--names", "sofa,couch,bathtub", "--output", out)
    assert result.returncode == 0, result.stderr
    emb = np.load(out)
    assert emb.shape == (3, 384) and emb.dtype == np.float32
    unit = emb / np.linalg.norm(emb, axis=1, keepdims=True)
    # a real sentence encoder: synonyms are closer than unrelated furniture
    assert unit[0] @ unit[1] > unit[0] @ unit[2]

    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.RESNETS.DEPTH = 18
    cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64
    cfg.MODEL.ROI_HEADS.NAME = "ZeroShotROIHeads"
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH = out
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_DIM = 384
    model = build_model(cfg)
    torch.testing.assert_close(model.roi_heads.box_predictor.cls_score.class_embeddings, torch.from_numpy(unit))

    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_DIM = 512
    with pytest.raises(ValueError, match="384-d embeddings but MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_DIM=512"):
        build_model(cfg)
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_DIM = 384
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 4
    with pytest.raises(ValueError, match="3 rows but MODEL.ROI_HEADS.NUM_CLASSES=4"):
        build_model(cfg)


@pytest.mark.slow
def test_dump_tool_rejects_bad_input(tmp_path):
    result = run_tool("--names-file", str(tmp_path / "nope.txt"), "--output", str(tmp_path / "x.npy"))
    assert result.returncode != 0 and "nope.txt" in result.stderr
    result = run_tool("--names", "bed,bed", "--output", str(tmp_path / "x.npy"))
    assert result.returncode != 0 and "duplicate class names ['bed']" in result.stderr
    assert not os.path.exists(tmp_path / "x.npy")


def test_load_text_embeddings_errors(tmp_path):
    from detic_memory.modeling import load_text_embeddings

    with pytest.raises(FileNotFoundError, match="missing.npy"):
        load_text_embeddings(str(tmp_path / "missing.npy"))
    bad = str(tmp_path / "bad.npy")
    np.save(bad, np.zeros((3,), dtype=np.float32))
    with pytest.raises(ValueError, match="expected a 2-D array"):
        load_text_embeddings(bad)
    good = str(tmp_path / "good.npy")
    np.save(good, np.eye(3, dtype=np.float32))
    assert load_text_embeddings(good, rows=[2, 0]).tolist() == [[0, 0, 1], [1, 0, 0]]
    with pytest.raises(ValueError, match=r"ZEROSHOT_WEIGHT_ROWS \[5\] out of range"):
        load_text_embeddings(good, rows=[5])
