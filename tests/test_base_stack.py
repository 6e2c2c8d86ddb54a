"""The base stack works here: python-only detectron2, the compat layer, model-zoo and CenterNet2 models."""
import os
import subprocess
import sys

import pytest
import torch

from detic_memory import compat

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow
def test_import_in_fresh_interpreter_then_detectron2_modeling():
    # detectron2.modeling imports detectron2.layers, which imports detectron2._C at import time.
    code = "import detic_memory, detectron2.modeling, detectron2.layers; print('imported')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "imported"


def run_python(code, cwd=REPO):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd)


@pytest.mark.slow
def test_detectron2_modeling_imported_before_detic_memory():
    # another project's train_net.py imports detectron2 (and CenterNet2) first: the python-only install's
    # detectron2/_C.py (tools/install_detectron2.py) stands in for the compiled ops before detic_memory is imported
    code = (
        "import detectron2.modeling, detectron2.layers\n"
        "from detectron2 import _C\n"
        "import detic_memory\n"
        "from detic_memory import compat\n"
        "print(compat.compiled_detectron2_available() or _C.IS_DETIC_MEMORY_STAND_IN)\n"
        "print(_C.box_iou_rotated.__name__)\n"
    )
    result = run_python(code, cwd="/")
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "box_iou_rotated"]


@pytest.mark.slow
@pytest.mark.skipif(compat.compiled_detectron2_available(), reason="compiled detectron2 present")
def test_stand_in_finder_serves_a_python_only_detectron2_installed_elsewhere(tmp_path):
    # a python-only detectron2 without detic_memory's _C.py (copied by hand): the finder registered by
    # `import detic_memory` stands in; without it detectron2.layers cannot be imported
    import detectron2

    installed = os.path.dirname(detectron2.__file__)
    copy = tmp_path / "detectron2"
    copy.mkdir()
    for name in os.listdir(installed):
        if name != "_C.py":
            os.symlink(os.path.join(installed, name), copy / name)
    head = f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n"
    result = run_python(head + "import detectron2.layers\n")
    assert result.returncode != 0 and "_C" in result.stderr
    result = run_python(head + (
        "import detic_memory, detectron2, detectron2.layers\n"
        "from detectron2 import _C\n"
        "print(detectron2.__file__.startswith(sys.path[0]), _C.IS_DETIC_MEMORY_STAND_IN)\n"
    ))
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "True"]


@pytest.mark.slow
def test_centernet_imported_before_detic_memory_is_fixed_in_place():
    # CenterNet2 loaded unfixed (before detic_memory): its inference still works once detic_memory is imported
    code = (
        "import torch, centernet.modeling.dense_heads.centernet as head\n"
        "import detic_memory\n"
        "from detic_memory import compat\n"
        "from detectron2.config import get_cfg\n"
        "from detectron2.modeling import build_model\n"
        "assert not isinstance(head.__spec__.loader, compat._CenterNetFixLoader)\n"
        "cfg = get_cfg(); detic_memory.add_detic_memory_config(cfg)\n"
        "cfg.merge_from_file('configs/Base-CenterNet2.yaml'); cfg.MODEL.DEVICE = 'cpu'\n"
        "cfg.MODEL.RESNETS.DEPTH = 18; cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64\n"
        "model = build_model(cfg).eval()\n"
        "with torch.no_grad():\n"
        "    out = model([{'image': torch.rand(3, 96, 128) * 255, 'height': 96, 'width': 128}])\n"
        "print(compat.centernet_fix_applied(), len(out[0]['instances']) > 0)\n"
    )
    result = run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["True", "True"]


@pytest.mark.skipif(compat.compiled_detectron2_available(), reason="compiled detectron2 present")
def test_missing_compiled_op_raises_clear_error():
    from detectron2.layers.rotated_boxes import pairwise_iou_rotated

    boxes = torch.tensor([[5.0, 5.0, 4.0, 4.0, 0.0]])
    with pytest.raises(compat.MissingCompiledOpError) as info:
        pairwise_iou_rotated(boxes, boxes)
    message = str(info.value)
    assert "detectron2._C.box_iou_rotated" in message
    assert "rotated boxes" in message
    assert "tools/install_detectron2.py" in message
    assert isinstance(info.value, RuntimeError)


@pytest.mark.skipif(compat.compiled_detectron2_available(), reason="compiled detectron2 present")
def test_stand_in_reports_environment_without_failing():
    from detectron2.utils.collect_env import collect_env_info

    info = collect_env_info()
    assert "python-only detectron2" in info


def test_detectron2_python_ops_do_not_need_compiled_code():
    from detectron2.layers import ROIAlign, batched_nms

    features = torch.arange(16.0).reshape(1, 1, 4, 4)
    pooled = ROIAlign((1, 1), spatial_scale=1.0, sampling_ratio=1, aligned=True)(
        features, torch.tensor([[0.0, 0.0, 0.0, 2.0, 2.0]])
    )
    # the 2x2 box [0,2]x[0,2] (aligned) sampled once at its centre (1.0, 1.0) -> pixel-centre
    # coordinates (0.5, 0.5): bilinear mean of features[0:2, 0:2] = (0 + 1 + 4 + 5) / 4
    assert pooled.item() == pytest.approx(2.5)
    boxes = torch.tensor([[0.0, 0.0, 10.0, 10.0], [1.0, 1.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0]])
    keep = batched_nms(boxes, torch.tensor([0.9, 0.8, 0.7]), torch.zeros(3, dtype=torch.long), 0.5)
    assert keep.tolist() == [0, 2]


def test_centernet_view_fix_is_needed_and_applied():
    # The layout CenterNet2 builds in predict_single_level: N x C x H x W permuted to
    # N x H x W x C and merged to N x HW x C is a non-contiguous view; the comparison keeps
    # those strides, so `.view(N, -1)` fails under current PyTorch while `.reshape` works.
    heatmap = torch.rand(2, 3, 4, 5).permute(0, 2, 3, 1).reshape(2, -1, 3)
    with pytest.raises(RuntimeError, match="view size is not compatible"):
        (heatmap > 0.5).view(2, -1)
    assert torch.equal((heatmap > 0.5).reshape(2, -1), (heatmap > 0.5).contiguous().view(2, -1))

    import centernet.modeling.dense_heads.centernet as dense_head

    assert compat.centernet_fix_applied()
    assert isinstance(dense_head.__spec__.loader, compat._CenterNetFixLoader)


def _tiny_batch(height=96, width=128):
    from detectron2.structures import Boxes, Instances

    torch.manual_seed(0)
    image = torch.randint(0, 256, (3, height, width), dtype=torch.uint8)
    instances = Instances((height, width))
    instances.gt_boxes = Boxes(torch.tensor([[10.0, 12.0, 60.0, 70.0], [70.0, 20.0, 120.0, 90.0]]))
    instances.gt_classes = torch.tensor([0, 1])
    return [{"image": image, "height": height, "width": width, "instances": instances}]


def _forward_and_train_step(cfg):
    from detectron2.modeling import build_model

    torch.manual_seed(0)
    model = build_model(cfg)
    batch = _tiny_batch()

    model.eval()
    with torch.no_grad():
        outputs = model([{k: v for k, v in batch[0].items() if k != "instances"}])
    assert len(outputs) == 1
    instances = outputs[0]["instances"]
    assert instances.image_size == (96, 128)
    assert instances.pred_boxes.tensor.shape[1] == 4
    assert torch.isfinite(instances.scores).all()

    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    before = [p.detach().clone() for p in params]
    optimizer = torch.optim.SGD(params, lr=1e-3)
    from detectron2.utils.events import EventStorage

    with EventStorage(0):
        losses = model(batch)
    total = sum(losses.values())
    assert torch.isfinite(total), losses
    optimizer.zero_grad()
    total.backward()
    optimizer.step()
    changed = sum(int(not torch.equal(a, p.detach())) for a, p in zip(before, params))
    assert changed > 0.5 * len(params), f"only {changed}/{len(params)} tensors were updated"
    return losses


def test_model_zoo_faster_rcnn_forward_and_train_step():
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    cfg = get_cfg()
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 2
    cfg.MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE = 32
    cfg.MODEL.RPN.POST_NMS_TOPK_TEST = 50
    losses = _forward_and_train_step(cfg)
    assert {"loss_cls", "loss_box_reg", "loss_rpn_cls", "loss_rpn_loc"} <= set(losses)


def test_centernet2_forward_and_train_step():
    from centernet.config import add_centernet_config
    from detectron2.config import get_cfg

    cfg = get_cfg()
    add_centernet_config(cfg)
    cfg.merge_from_file(os.path.join(REPO, "configs", "Base-CenterNet2.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 2
    cfg.MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE = 32
    cfg.MODEL.CENTERNET.POST_NMS_TOPK_TRAIN = 64
    cfg.MODEL.CENTERNET.POST_NMS_TOPK_TEST = 32
    assert cfg.MODEL.PROPOSAL_GENERATOR.NAME == "CenterNet"
    assert cfg.MODEL.ROI_HEADS.NAME == "CustomCascadeROIHeads"
    assert cfg.MODEL.ROI_HEADS.IN_FEATURES == ["p3", "p4", "p5", "p6", "p7"]
    losses = _forward_and_train_step(cfg)
    # CenterNet proposal losses and the three cascade stages' losses
    assert any(k.startswith("loss_centernet") for k in losses), losses
    assert {"loss_cls_stage0", "loss_cls_stage2"} <= set(losses), losses
