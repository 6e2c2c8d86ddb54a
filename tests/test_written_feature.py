"""MODEL.MEMORY.WRITTEN_FEATURE: the implicit object memory writes each detection's class text embedding instead of
its z_o, checked by hand."""
import os

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from detic_memory import build_model
from tests.test_oracle_write import REPO, cfg_with_oracle, read_back, wall_frame


def class_embedding_cfg():
    cfg = cfg_with_oracle("", zero_shot=True)  # the detector's own detections, no ground truth
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "class_embedding"
    cfg.TEST.DETECTIONS_PER_IMAGE = 1  # one detection: every cell it covers holds exactly its vector
    return cfg


def test_a_detection_is_written_as_its_class_text_embedding():
    torch.manual_seed(0)
    model = build_model(class_embedding_cfg()).eval()
    item = wall_frame(with_truth=False)
    with torch.no_grad():
        det = model([item])[0]["instances"]
    assert len(det) == 1
    mp3d = torch.from_numpy(np.load(os.path.join(REPO, "datasets", "metadata", "mp3d_clip.npy")).astype(np.float32))
    expected = F.normalize(mp3d[int(det.pred_classes[0])], dim=0)
    z_m = read_back(model, item)
    written = (z_m.abs().sum(0) > 0).all(0)  # the columns whose cells the box's wall pixels landed in
    assert written.any()
    column = int(torch.nonzero(written)[0])
    torch.testing.assert_close(z_m[:, 48, column], expected)
    # and not z_o: the detection's own embedding points elsewhere
    assert F.cosine_similarity(det.pred_embeddings[0], expected, dim=0) < 0.99


def test_class_embedding_write_refuses_what_it_cannot_do():
    cfg = cfg_with_oracle("")  # a linear classifier: no class text embeddings
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "class_embedding"
    with pytest.raises(ValueError, match="WRITTEN_FEATURE='class_embedding' needs a box predictor with class text"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.WRITTEN_FEATURE = "logits"
    with pytest.raises(ValueError, match="WRITTEN_FEATURE='logits': expected one of"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.ORACLE_WRITE = "model_embedding"
    with pytest.raises(ValueError, match="contradicts MODEL.MEMORY.ORACLE_WRITE='model_embedding'"):
        build_model(cfg)
    cfg = class_embedding_cfg()
    cfg.MODEL.MEMORY.TYPE = "explicit_object"
    with pytest.raises(ValueError, match="not\\s+MODEL.MEMORY.TYPE='explicit_object'"):
        build_model(cfg)
