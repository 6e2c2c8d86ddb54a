"""Detectron2's own entry points build the embodied model from the config alone: EmbodiedDetector in
META_ARCH_REGISTRY, DefaultTrainer, a fresh interpreter that imports detectron2 first; nothing ignores memory
silently."""
import copy
import logging
import os
import subprocess
import sys

import pytest
import torch
from detectron2 import model_zoo
from detectron2.config import get_cfg
from detectron2.engine import DefaultTrainer
from detectron2.modeling import build_backbone
from detectron2.modeling import build_model as detectron2_build_model

from detic_memory import EmbodiedDetector, MemoryBackbone, add_detic_memory_config, build_model

from helpers import REPO

H, W = 96, 128
K = torch.tensor([[64.0, 0.0, 63.5], [0.0, 64.0, 47.5], [0.0, 0.0, 1.0]])


def small_faster_rcnn_cfg():
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.RESNETS.DEPTH = 18
    cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    return cfg


def centernet2_cfg():
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(REPO, "configs", "Base-CenterNet2.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.RESNETS.DEPTH = 18
    cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64
    return cfg


def embodied_by_name(cfg):
    """The same config, asking for memory by naming the embodied meta-architecture."""
    cfg = cfg.clone()
    cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE = cfg.MODEL.META_ARCHITECTURE
    cfg.MODEL.META_ARCHITECTURE = "EmbodiedDetector"
    return cfg


def embodied_by_flag(cfg):
    cfg = cfg.clone()
    cfg.MODEL.MEMORY.ENABLED = True
    return cfg


def seeded(build, cfg):
    torch.manual_seed(0)
    return build(cfg)


@pytest.mark.slow
@pytest.mark.parametrize("make_cfg", [small_faster_rcnn_cfg, centernet2_cfg], ids=["faster_rcnn", "centernet2"])
def test_stock_build_model_and_the_flag_build_the_same_model(make_cfg):
    by_name = seeded(detectron2_build_model, embodied_by_name(make_cfg()))
    by_flag = seeded(build_model, embodied_by_flag(make_cfg()))
    plain = seeded(detectron2_build_model, make_cfg())
    assert type(by_name) is type(by_flag) and type(by_name).__name__ == "EmbodiedGeneralizedRCNN"
    assert isinstance(by_name, EmbodiedDetector) and isinstance(by_name, type(plain))
    assert isinstance(by_name.backbone, MemoryBackbone) and by_name.memory.kind == "implicit_object"
    a, b = by_name.state_dict(), by_flag.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # the same weights as the plain model, plus W_m
    base = {("backbone.base." + k[len("backbone."):] if k.startswith("backbone.") else k): v
            for k, v in plain.state_dict().items()}
    assert set(a) - set(base) == {"backbone.memory_proj.weight"}
    assert all(torch.equal(a[k], v) for k, v in base.items())
    # detic_memory.build_model of the named config builds it too; copies (EMA, SWA) are the same class
    assert type(seeded(build_model, embodied_by_name(make_cfg()))) is type(by_name)
    assert type(copy.deepcopy(by_name)) is type(by_name)


def test_default_trainer_builds_the_embodied_model():
    model = DefaultTrainer.build_model(embodied_by_name(small_faster_rcnn_cfg()))
    assert isinstance(model, EmbodiedDetector) and isinstance(model.backbone, MemoryBackbone)


def test_base_meta_architecture_errors():
    cfg = embodied_by_name(small_faster_rcnn_cfg())
    cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE = "EmbodiedDetector"
    with pytest.raises(ValueError, match="BASE_META_ARCHITECTURE='EmbodiedDetector'"):
        detectron2_build_model(cfg)
    cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE = "NoSuchRCNN"
    with pytest.raises(KeyError, match="NoSuchRCNN"):
        detectron2_build_model(cfg)
    cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE = "ProposalNetwork"  # no ROI box heads to take z_o from
    with pytest.raises(TypeError, match="ProposalNetwork has no roi_heads"):
        detectron2_build_model(cfg)
    cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE = "GeneralizedRCNN"
    cfg.MODEL.MEMORY.TYPE = "no_such_memory"
    with pytest.raises(ValueError, match="MODEL.MEMORY.TYPE='no_such_memory'"):
        detectron2_build_model(cfg)


def test_memory_backbone_works_inside_the_embodied_model_and_is_refused_elsewhere():
    cfg = small_faster_rcnn_cfg()
    cfg.MODEL.BACKBONE.NAME = "MemoryBackbone"
    cfg.MODEL.MEMORY.BASE_BACKBONE = "build_resnet_fpn_backbone"
    # under a plain meta-architecture it would run as a plain backbone: refused, saying what to set
    for build in (detectron2_build_model, build_backbone):
        with pytest.raises(ValueError, match="META_ARCHITECTURE 'EmbodiedDetector'"):
            build(cfg)
    # inside the embodied model it is the same model as naming the base backbone
    with_name = seeded(detectron2_build_model, embodied_by_name(cfg))
    reference = seeded(detectron2_build_model, embodied_by_name(small_faster_rcnn_cfg()))
    a, b = with_name.state_dict(), reference.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    cfg.MODEL.MEMORY.BASE_BACKBONE = ""
    with pytest.raises(ValueError, match="needs MODEL.MEMORY.BASE_BACKBONE"):
        detectron2_build_model(embodied_by_name(cfg))


def test_stock_build_model_warns_when_the_flag_is_ignored(caplog):
    cfg = embodied_by_flag(small_faster_rcnn_cfg())
    with caplog.at_level(logging.WARNING):
        model = detectron2_build_model(cfg)
    assert not isinstance(model, EmbodiedDetector)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("MODEL.MEMORY.ENABLED is True but a plain GeneralizedRCNN" in w and
               "MODEL.META_ARCHITECTURE EmbodiedDetector" in w for w in warnings), warnings
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        build_model(cfg)  # detic_memory's builder honours the flag: no warning
        detectron2_build_model(small_faster_rcnn_cfg())  # memory off: no warning
    assert not [r for r in caplog.records if "MODEL.MEMORY.ENABLED" in r.getMessage()]


def test_the_warning_is_one_wrapper_however_often_it_is_installed(caplog):
    from detic_memory import compat

    compat.install_memory_flag_warning()
    compat.install_memory_flag_warning()
    with caplog.at_level(logging.WARNING):
        detectron2_build_model(embodied_by_flag(small_faster_rcnn_cfg()))
    assert len([r for r in caplog.records if "MODEL.MEMORY.ENABLED is True" in r.getMessage()]) == 1


@pytest.mark.slow
def test_fresh_interpreter_detectron2_first_builds_and_writes_memory(tmp_path):
    # another project's script: detectron2 imported first, a config file naming EmbodiedDetector, stock build_model
    config = tmp_path / "embodied.yaml"
    config.write_text(
        f'_BASE_: "{model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml")}"\n'
        "MODEL:\n"
        "  META_ARCHITECTURE: EmbodiedDetector\n"
        "  DEVICE: cpu\n"
        "  WEIGHTS: ''\n"
        "  RESNETS: {DEPTH: 18, RES2_OUT_CHANNELS: 64}\n"
        "  ROI_HEADS: {NUM_CLASSES: 3, SCORE_THRESH_TEST: 0.0}\n"
        "  MEMORY: {BASE_META_ARCHITECTURE: GeneralizedRCNN, SCORE_THRESH: 0.0}\n"
    )
    code = f"""
import torch
import detectron2.modeling
from detectron2.config import get_cfg
from detectron2.modeling import build_model
import detic_memory
from detic_memory.geometry import pose_from_xyz_theta
cfg = get_cfg()
detic_memory.add_detic_memory_config(cfg)
cfg.merge_from_file({str(config)!r})
torch.manual_seed(0)
model = build_model(cfg).eval()
frame = dict(image=torch.rand(3, {H}, {W}) * 255, height={H}, width={W}, depth=torch.full(({H}, {W}), 2.0),
             intrinsics=torch.tensor({K.tolist()}), pose=pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0), stream_id="room")
with torch.no_grad():
    instances = model([frame])[0]["instances"]
state = model.memory_store.get("room")
written = int((state.state_dict()["features"].abs().sum(1) > 0).sum())
print(type(model).__name__, len(instances) > 0, state.num_cells > 0, written > 0)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["EmbodiedGeneralizedRCNN", "True", "True", "True"]
