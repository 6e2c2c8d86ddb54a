"""Detectron2 integration: memory by a config flag, MemoryBackbone, object embeddings, streams, predictor."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from detectron2 import model_zoo
from detectron2.checkpoint import DetectionCheckpointer
from detectron2.config import get_cfg
from detectron2.modeling import build_model as detectron2_build_model

import detic_memory  # noqa: F401  (registers the plugin)
from detic_memory import EmbodiedPredictor, MemoryBackbone, add_detic_memory_config, build_model
from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import ObjectObservations

from helpers import REPO

METADATA = os.path.join(REPO, "datasets", "metadata")  # the CLIP text embeddings the project ships
H, W = 96, 128
K = torch.tensor([[64.0, 0.0, 63.5], [0.0, 64.0, 47.5], [0.0, 0.0, 1.0]])


def faster_rcnn_cfg(small=True):
    """The model-zoo Faster R-CNN R50-FPN config; ``small``: ResNet-18 (random R50 weights blow up)."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    cfg.MODEL.RPN.POST_NMS_TOPK_TEST = 40
    cfg.TEST.DETECTIONS_PER_IMAGE = 20
    cfg.MODEL.MEMORY.SCORE_THRESH = 0.0
    if small:
        cfg.MODEL.RESNETS.DEPTH = 18
        cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64
    return cfg


def centernet2_cfg(name="Base-CenterNet2.yaml"):
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(REPO, "configs", name))
    cfg.MODEL.DEVICE = "cpu"
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 15 if "Detic" in name else 3
    cfg.MODEL.CENTERNET.POST_NMS_TOPK_TEST = 32
    return cfg


def frame(stream_id="a", episode_id=0, frame_index=0, theta=0.0, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return {
        "image": torch.randint(0, 256, (3, H, W), generator=generator).float(),
        "height": H,
        "width": W,
        "depth": torch.full((H, W), 2.0),
        "intrinsics": K.clone(),
        "pose": pose_from_xyz_theta(0.0, 0.0, 1.25, theta),
        "stream_id": stream_id,
        "episode_id": episode_id,
        "frame_index": frame_index,
    }


def state_tensors(state):
    return {k: v.clone() for k, v in state.state_dict().items() if isinstance(v, torch.Tensor)}


def same_state(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "make_cfg",
    [lambda: faster_rcnn_cfg(small=False), centernet2_cfg, lambda: centernet2_cfg("Detic-C2_R50_FPN_MP3D15.yaml")],
    ids=["faster_rcnn", "centernet2", "detic_style"],
)
@pytest.mark.slow
def test_configs_build_with_and_without_memory(make_cfg):
    cfg = make_cfg()
    torch.manual_seed(0)
    base = build_model(cfg)
    torch.manual_seed(0)
    reference = detectron2_build_model(cfg)
    # flag off: exactly the base model
    assert type(base) is type(reference)
    assert not isinstance(base.backbone, MemoryBackbone)
    assert base.state_dict().keys() == reference.state_dict().keys()

    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg)
    assert isinstance(model, type(reference)) and type(model) is not type(reference)
    assert isinstance(model.backbone, MemoryBackbone)
    new_keys = set(model.state_dict()) - {"backbone.base." + k[len("backbone."):] if k.startswith("backbone.") else k for k in reference.state_dict()}
    assert new_keys == {"backbone.memory_proj.weight"}
    # the top-block levels are not enhanced directly; they are computed from the enhanced ones
    levels = list(reference.backbone.output_shape())
    assert model.backbone.in_features == levels[: len(levels) - reference.backbone.top_block.num_levels]


@pytest.mark.slow
def test_two_frames_change_only_their_stream():
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg).eval()
    with torch.no_grad():
        model([frame("b", seed=5)])
        b_before = state_tensors(model.memory_store.get("b"))
        model([frame("a", frame_index=0)])
        a_after_1 = state_tensors(model.memory_store.get("a"))
        cells_after_1 = model.memory_store.get("a").num_cells
        outputs = model([frame("a", frame_index=1, theta=0.3, seed=1)])
        a_after_2 = state_tensors(model.memory_store.get("a"))
    assert same_state(b_before, state_tensors(model.memory_store.get("b")))
    assert not same_state(a_after_1, a_after_2)
    # frame 2 saw new cells (the camera turned) and wrote detections
    assert model.memory_store.get("a").num_cells > cells_after_1
    instances = outputs[0]["instances"]
    assert len(instances) > 0
    assert instances.pred_embeddings.shape == (len(instances), 1024)  # Faster R-CNN box-head feature


def test_memory_enhances_features_exactly_where_memory_has_features():
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    cfg_off = faster_rcnn_cfg()
    base = build_model(cfg_off).eval()
    missing = model.load_state_dict(
        {("backbone.base." + k[9:] if k.startswith("backbone.") else k): v for k, v in base.state_dict().items()},
        strict=False,
    ).missing_keys
    assert missing == ["backbone.memory_proj.weight"]

    f = frame("s")
    # write one object by hand: the left half of the image at 2 m, feature = ones
    state = model.memory_store.state("s", 0)
    feature = torch.ones(1, model.memory.feature_dim)
    obs = ObjectObservations(features=feature, scores=torch.tensor([0.9]), boxes=torch.tensor([[0.0, 0.0, 64.0, 96.0]]))
    model.memory.write([state], f["depth"][None], K[None], f["pose"][None], [obs])

    with torch.no_grad():
        base_features = base.backbone(((f["image"] - base.pixel_mean) / base.pixel_std)[None])
    # z_m of this frame, read before the forward pass writes the frame's own detections
    memory_features = {
        level: model.memory.read([state], f["depth"][None], K[None], f["pose"][None], [base_features[level].shape[-2:]])[0]
        for level in model.backbone.in_features
    }
    captured = {}

    def spy(module, inputs, output):
        captured.update(output)

    handle = model.backbone.register_forward_hook(spy)
    with torch.no_grad():
        with_memory = model([f])[0]["instances"]
        plain = base([{k: f[k] for k in ("image", "height", "width")}])[0]["instances"]
    handle.remove()

    weight = model.backbone.weight
    assert weight == 5.0  # the paper's lambda for the implicit object memory
    for level in model.backbone.in_features:
        z_m = memory_features[level]
        has_memory = z_m.abs().sum(1)[0] > 0
        assert 0 < has_memory.float().mean() < 1, level
        diff = (captured[level] - base_features[level]).abs().sum(1)[0]
        assert torch.equal(diff > 1e-4, has_memory), level  # changed exactly where memory has features
        expected = base_features[level] + weight * model.backbone.memory_proj(z_m)
        torch.testing.assert_close(captured[level], expected, atol=1e-4, rtol=1e-4)
    # P6 is max-pooled from the enhanced P5, as the base FPN computes it
    torch.testing.assert_close(captured["p6"], torch.nn.functional.max_pool2d(captured["p5"], 1, 2))
    assert not torch.equal(with_memory.scores, plain.scores[: len(with_memory)]) or not torch.equal(
        with_memory.pred_boxes.tensor, plain.pred_boxes.tensor[: len(with_memory)]
    )


def test_empty_memory_gives_the_base_output_and_base_checkpoint_loads(tmp_path):
    cfg = faster_rcnn_cfg()
    torch.manual_seed(1)
    base = build_model(cfg).eval()
    path = str(tmp_path / "base.pth")
    DetectionCheckpointer(base, save_dir=str(tmp_path)).save("base")
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"
    torch.manual_seed(2)
    model = build_model(cfg).eval()
    checkpointer = DetectionCheckpointer(model)
    incompatible = checkpointer._load_model(checkpointer._load_file(path))
    assert incompatible.missing_keys == ["backbone.memory_proj.weight"]
    assert incompatible.unexpected_keys == []
    f = frame("x")
    with torch.no_grad():
        a = model([f])[0]["instances"]  # first frame: the memory is empty
        b = base([{k: f[k] for k in ("image", "height", "width")}])[0]["instances"]
    assert torch.equal(a.pred_boxes.tensor, b.pred_boxes.tensor)
    assert torch.equal(a.scores, b.scores)


@pytest.mark.slow
def test_persist_modes():
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg).eval()
    with torch.no_grad():
        model([frame("a", episode_id=0)])
        first = model.memory_store.get("a")
        model([frame("a", episode_id=1, theta=1.0)])
        assert model.memory_store.get("a") is first  # scene: persists across episodes
    cfg.MODEL.MEMORY.PERSIST = "episode"
    model = build_model(cfg).eval()
    with torch.no_grad():
        model([frame("a", episode_id=0)])
        cells_episode_0 = model.memory_store.get("a").num_cells
        model([frame("a", episode_id=0, frame_index=1)])
        assert model.memory_store.get("a").num_cells == cells_episode_0
        model([frame("a", episode_id=1, theta=np.pi)])  # new episode, opposite view: only the new cells
        state = model.memory_store.get("a")
    assert state.num_cells > 0 and int(state.state_dict()["counts"].max()) == 1


def test_training_batch_reads_each_streams_state():
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg)
    from detectron2.structures import Boxes, Instances
    from detectron2.utils.events import EventStorage

    seen = []
    original_read = model.memory.read_projected

    def spy_read(states, *args, **kwargs):
        seen.append(list(states))
        return original_read(states, *args, **kwargs)

    model.memory.read_projected = spy_read
    batch = []
    for sid in ("a", "b"):
        item = frame(sid)
        inst = Instances((H, W))
        inst.gt_boxes = Boxes(torch.tensor([[10.0, 10.0, 50.0, 60.0]]))
        inst.gt_classes = torch.tensor([1])
        item["instances"] = inst
        batch.append(item)
    model.train()
    with EventStorage(0):
        losses = model(batch)
    assert all(torch.isfinite(v) for v in losses.values())
    assert seen[0][0] is model.memory_store.get("a") and seen[0][1] is model.memory_store.get("b")


@pytest.mark.parametrize(
    "key,value,message",
    [
        ("depth", None, "has no 'depth'"),
        ("depth", torch.ones(H // 2, W), f"'depth' is {W} x {H // 2} .W x H., the image {W} x {H}"),
        ("intrinsics", torch.eye(4), "'intrinsics' are not 3 x 3"),
        ("intrinsics", torch.tensor([[50.0, 0, 32], [0, 50, 24], [0.1, 0, 1]]), "'intrinsics' have the last row"),
        ("pose", torch.diag(torch.tensor([2.0, 1.0, 1.0, 1.0])), "'pose' is not rigid: its rotation is not orthonormal"),
        ("pose", torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0])), "'pose' is not rigid: .* determinant -1"),
        ("pose", torch.full((4, 4), float("nan")), "'pose' has non-finite values"),
        ("stream_id", None, "has no 'stream_id'"),
    ],
)
def test_bad_geometry_gives_a_clear_error(key, value, message):
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg).eval()
    f = frame("a")
    if value is None:
        del f[key]
    else:
        f[key] = value
    with pytest.raises((KeyError, ValueError), match=message.replace("(", r"\(")):
        model([f])
    assert "a" not in model.memory_store or model.memory_store.get("a").num_cells == 0


def test_zero_shot_classifier_with_real_clip_embeddings():
    from detic_memory.modeling import ZeroShotClassifier, load_text_embeddings

    names = json.load(open(os.path.join(METADATA, "classes.json")))["rows_of_npy_files"]
    embeddings = load_text_embeddings(os.path.join(METADATA, "mp3d_clip.npy"))
    assert embeddings.shape == (len(names), 512)
    classifier = ZeroShotClassifier(512, embeddings, temperature=50.0)
    with torch.no_grad():
        classifier.linear.weight.copy_(torch.eye(512))
        classifier.linear.bias.zero_()
        logits = classifier(embeddings * 3.0)  # any scale: cosine similarity
    assert logits[:, :-1].argmax(1).tolist() == list(range(len(names)))
    assert torch.all(logits[:, -1] == 0)  # background column
    unit = embeddings / embeddings.norm(dim=1, keepdim=True)
    torch.testing.assert_close(logits[:, :-1], 50.0 * unit @ unit.T, atol=1e-4, rtol=1e-4)
    # the diagonal is T * cos = 50: the probability sigmoid(50) of Eq. 3 before objectness
    torch.testing.assert_close(torch.sigmoid(logits.diagonal()), torch.ones(len(names)))


@pytest.mark.slow
def test_swapping_to_synonym_embeddings_needs_no_code_change():
    cfg = centernet2_cfg("Detic-C2_R50_FPN_MP3D15.yaml")
    rows = list(cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_ROWS)
    original = build_model(cfg).roi_heads.box_predictor[-1].cls_score.class_embeddings
    cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH = os.path.join(METADATA, "mp3d_clip_synonyms.npy")
    swapped = build_model(cfg).roi_heads.box_predictor[-1].cls_score.class_embeddings
    synonyms = torch.from_numpy(np.load(os.path.join(METADATA, "mp3d_clip_synonyms.npy")).astype(np.float32))[rows]
    torch.testing.assert_close(swapped, synonyms / synonyms.norm(dim=1, keepdim=True))
    info = json.load(open(os.path.join(METADATA, "classes.json")))
    names = [info["rows_of_npy_files"][r] for r in rows]
    for i, name in enumerate(names):
        same_word = info["synonyms"].get(name, name) == name
        assert torch.allclose(original[i], swapped[i]) == same_word, name


def test_a_resized_frame_writes_its_detections_at_the_input_resolution():
    # the predictor resizes 96x128 frames to 64x85: the memory writes against the resized depth, so the boxes it
    # writes are the detector's at 64x85, not the output's at 96x128 (which Detectron2's postprocessing scales in place)
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.INPUT.MIN_SIZE_TEST = 64
    torch.manual_seed(0)
    predictor = EmbodiedPredictor(cfg)
    written = []
    write = predictor.model.memory.write

    def spy(states, depth, intrinsics, pose, observations, camera=None):
        written.append((depth.shape[-2:], observations[0].boxes.clone()))
        return write(states, depth, intrinsics, pose, observations, camera=camera)

    predictor.model.memory.write = spy
    f = frame("kitchen")
    out = predictor(f["image"].permute(1, 2, 0).numpy().astype(np.uint8), f["depth"].numpy(), K.numpy(),
                    f["pose"].numpy(), stream_id="kitchen")
    (depth_size, boxes), = written
    assert tuple(depth_size) == (64, 96)  # 64 x 85, padded to the FPN's multiple of 32
    assert out.image_size == (H, W) and len(out) == len(boxes) > 0
    assert float(boxes[:, 2].max()) <= 85 + 1e-3 and float(boxes[:, 3].max()) <= 64 + 1e-3
    scale = torch.tensor([128 / 85, 96 / 64, 128 / 85, 96 / 64])  # the output is the input scaled back
    torch.testing.assert_close(boxes * scale, out.pred_boxes.tensor, atol=1e-3, rtol=1e-5)


@pytest.mark.parametrize("min_size", [H, 64])
def test_mask_writes_take_the_outputs_masks_only_where_they_are_what_the_write_pastes(min_size, monkeypatch):
    # Mask R-CNN (ResNet-18, random weights): the write's masks are the mask head's, pasted in the detections' boxes at
    # the depth's resolution. At scale 1 the output's masks are those (taken, not pasted again); resized (96x128 ->
    # 64x85) they are not, and the write pastes its own. Either way the memory equals one written from its own paste.
    from detic_memory.modeling import memory_writers

    cfg = faster_rcnn_cfg()
    cfg.merge_from_file(model_zoo.get_config_file("COCO-InstanceSegmentation/mask_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 18, 64
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.INPUT.MIN_SIZE_TEST = min_size
    torch.manual_seed(0)
    predictor = EmbodiedPredictor(cfg)
    f = frame("kitchen")
    args = (f["image"].permute(1, 2, 0).numpy().astype(np.uint8), f["depth"].numpy(), K.numpy(), f["pose"].numpy())
    taken = []
    original = memory_writers.output_masks
    monkeypatch.setattr(memory_writers, "output_masks", lambda *a: taken.append(original(*a)) or taken[-1])
    predictor(*args, stream_id="kitchen")
    assert len(taken) == 1 and (taken[0] is not None) == (min_size == H)
    monkeypatch.setattr(memory_writers, "output_masks", lambda *a: None)  # always paste
    predictor(*args, stream_id="pasted")
    got, want = predictor.model.memory_store.get("kitchen"), predictor.model.memory_store.get("pasted")
    assert torch.equal(got.cells(), want.cells())
    assert torch.equal(got.cell_values(normalise=False), want.cell_values(normalise=False))
    assert got.cell_values(normalise=False).abs().sum() > 0


@pytest.mark.slow
def test_embodied_predictor_save_load_predict_is_identical(tmp_path):
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"
    torch.manual_seed(3)
    weights = build_model(cfg).state_dict()
    weights_path = str(tmp_path / "model.pth")
    torch.save({"model": weights}, weights_path)
    cfg.MODEL.WEIGHTS = weights_path
    cfg.INPUT.MIN_SIZE_TEST = 64  # the predictor resizes 96x128 frames to 64x85
    cfg.MODEL.MEMORY.SCORE_THRESH = 0.0

    def robot_frame(i):
        f = frame("kitchen", frame_index=i, theta=0.2 * i, seed=i)
        rgb = f["image"].permute(1, 2, 0).numpy().astype(np.uint8)
        return rgb, f["depth"].numpy(), K.numpy(), f["pose"].numpy()

    first = EmbodiedPredictor(cfg)
    for i in range(2):
        first(*robot_frame(i), stream_id="kitchen")
    memory_file = str(tmp_path / "kitchen.pth")
    first.save_memory(memory_file)
    expected = first(*robot_frame(2), stream_id="kitchen")

    second = EmbodiedPredictor(cfg)
    fresh = second(*robot_frame(2), stream_id="kitchen")  # no memory yet
    second.reset()
    second.load_memory(memory_file)
    got = second(*robot_frame(2), stream_id="kitchen")
    assert got.image_size == (H, W)
    assert torch.equal(got.pred_boxes.tensor, expected.pred_boxes.tensor)
    assert torch.equal(got.scores, expected.scores)
    assert torch.equal(got.pred_embeddings, expected.pred_embeddings)
    assert not torch.equal(fresh.scores, expected.scores)  # the loaded memory matters


def test_memory_file_errors(tmp_path):
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    model = build_model(cfg)
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        model.load_memory(str(tmp_path / "missing.pth"))
    bad = tmp_path / "bad.pth"
    torch.save({"something": 1}, str(bad))
    with pytest.raises(ValueError, match="bad.pth: not a detic_memory memory file"):
        model.load_memory(str(bad))


@pytest.mark.slow
def test_registry_import_from_another_project():
    code = (
        "import detic_memory\n"
        "from detectron2.modeling import BACKBONE_REGISTRY, META_ARCH_REGISTRY, ROI_HEADS_REGISTRY\n"
        "print('EmbodiedDetector' in META_ARCH_REGISTRY, 'MemoryBackbone' in BACKBONE_REGISTRY)\n"
        "print(sorted(n for n in ('ZeroShotROIHeads', 'ZeroShotCascadeROIHeads') if n in ROI_HEADS_REGISTRY))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split("\n")[:2] == ["True True", "['ZeroShotCascadeROIHeads', 'ZeroShotROIHeads']"]


def test_implicit_pixel_memory_trains_end_to_end_inside_the_model():
    from detectron2.structures import Boxes, Instances
    from detectron2.utils.events import EventStorage

    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.TYPE = "implicit_pixel"
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"
    model = build_model(cfg)
    assert model.backbone.weight == 20.0  # the paper's lambda for the pixel memory
    assert model.memory.out_dim == 256 and model.backbone.memory_proj.in_channels == 256
    item = frame("p")
    inst = Instances((H, W))
    inst.gt_boxes = Boxes(torch.tensor([[10.0, 10.0, 50.0, 60.0]]))
    inst.gt_classes = torch.tensor([1])
    item["instances"] = inst
    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-8)  # tiny: random weights, but in-place updates
    with EventStorage(0):
        sum(model([item]).values()).backward()  # step 1: its write is deferred to the next step
        assert model.memory.gru.weight_ih.grad is None and model.memory_store.get("p").num_cells == 0
        optimizer.step()
        optimizer.zero_grad()
        losses = model([dict(item, frame_index=1)])  # step 2 writes step 1's features, then reads them
        assert model.memory_store.get("p").num_cells > 0
    sum(losses.values()).backward()
    grad = model.memory.gru.weight_ih.grad
    assert grad is not None and grad.abs().sum() > 0  # the GRU receives gradients through the read
    assert model.backbone.memory_proj.weight.grad.abs().sum() > 0
    optimizer.step()  # changes the GRU's weights in place
    optimizer.zero_grad()
    with EventStorage(1):  # a third step after an optimizer step: the history is cut, backward works
        sum(model([dict(item, frame_index=2)]).values()).backward()
    assert model.memory.gru.weight_ih.grad.abs().sum() > 0


def test_explicit_object_memory_uses_the_classifier_embeddings():
    cfg = centernet2_cfg("Detic-C2_R50_FPN_MP3D15.yaml")
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.TYPE = "explicit_object"
    model = build_model(cfg).eval()
    assert model.backbone.weight == 100.0  # the paper's lambda for the explicit memory
    classifier = model.roi_heads.box_predictor[-1].cls_score
    # a cell written with class 3's embedding reads back exactly that (normalised) embedding
    f = frame("e")
    state = model.memory_store.state("e", 0)
    obs = ObjectObservations(
        features=classifier.class_embeddings[3:4] * 7.0, scores=torch.tensor([0.9]), boxes=torch.tensor([[0.0, 0.0, 64.0, 96.0]])
    )
    model.memory.write([state], f["depth"][None], K[None], f["pose"][None], [obs])
    z_m = model.memory.read([state], f["depth"][None], K[None], f["pose"][None], [(H, W)])[0][0]
    torch.testing.assert_close(z_m[:, 48, 10], classifier.class_embeddings[3])
    assert torch.all(z_m[:, 48, 120] == 0)  # the right half holds no object
    with torch.no_grad():
        outputs = model([f])
    assert outputs[0]["instances"].pred_embeddings.shape[1] == 512


def test_the_predictor_hands_the_model_the_mappers_depth_and_intrinsics(tmp_path):
    """At a 3x downscale (72 -> 24 rows) the predictor and the test mapper resize depth and K by one rule: output
    pixel i takes input pixel floor((i + 0.5) * 3) = 3i + 1 (columns 1, 4, 7, ... ; not F.interpolate's 0, 3, 6)."""
    from detectron2.data import DatasetCatalog

    from detic_memory.data import register_embodied_dataset
    from detic_memory.data.format import read_depth, read_rgb
    from detic_memory.data.mapper import build_dataset_mapper
    from embodied_bench.synthetic.generate import generate_split

    folder = tmp_path / "split"
    generate_split(str(folder), "test", 1, 1, 1, (96, 72), seed=4, progress=False)
    register_embodied_dataset("predictor_vs_mapper", str(folder / "annotations.json"))
    record = DatasetCatalog.get("predictor_vs_mapper")[0]
    cfg = faster_rcnn_cfg()
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.INPUT.MIN_SIZE_TEST, cfg.INPUT.MAX_SIZE_TEST = 24, 1000
    mapped = build_dataset_mapper(cfg, False)(dict(record))

    predictor = EmbodiedPredictor(cfg)
    seen = []
    predictor.model = lambda batch: seen.append(batch[0]) or [{"instances": None}]
    depth = read_depth(record["depth_file_name"], record["depth_scale"])
    predictor(read_rgb(record["file_name"]), depth, np.array(record["intrinsics"]), np.array(record["pose"]))
    got = seen[0]
    assert got["depth"].shape == mapped["depth"].shape == (24, 32)
    assert torch.equal(got["depth"], mapped["depth"]) and torch.equal(got["intrinsics"], mapped["intrinsics"])
    assert torch.equal(got["depth"], torch.from_numpy(depth[1::3, 1::3]))  # the hand-computed rule
    K = np.array(record["intrinsics"])
    expected_K = torch.tensor([[K[0, 0] / 3, 0, (K[0, 2] + 0.5) / 3 - 0.5], [0, K[1, 1] / 3, (K[1, 2] + 0.5) / 3 - 0.5],
                               [0, 0, 1]], dtype=torch.float32)
    torch.testing.assert_close(got["intrinsics"], expected_K)


WALL_H, WALL_W = 479, 641  # not a multiple of 16 either way: 30 x 41 feature pixels at stride 16
WALL_K = torch.tensor([[300.0, 0.0, 320.0], [0.0, 300.0, 239.0], [0.0, 0.0, 1.0]])
WALL_POSE = pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0)


def stride_rule_memory(memory, state, depth, K, pose, stride, h, w):
    """z_m (d, h, w) of a stride-``stride`` level by the hand rule: feature pixel (v', u') is centred at image
    coordinate (s v' + (s - 1) / 2, s u' + (s - 1) / 2); with constant depth that is the full-resolution read at
    image pixel (s v' + s / 2, s u' + s / 2) with the principal point moved by +0.5 (the ray through the centre),
    and zeros where that pixel is past the image (no return)."""
    Hi, Wi = depth.shape[-2:]
    K_shift = K.clone()
    K_shift[0, 2] += 0.5
    K_shift[1, 2] += 0.5
    full = memory.read([state], depth.reshape(1, Hi, Wi), K_shift[None], pose[None], [(Hi, Wi)])[0][0]
    rows, cols = stride * torch.arange(h) + stride // 2, stride * torch.arange(w) + stride // 2
    inside_r, inside_c = rows < Hi, cols < Wi
    expected = torch.zeros(full.shape[0], h, w)
    expected[:, inside_r[:, None] & inside_c[None, :]] = full[:, rows[inside_r]][:, :, cols[inside_c]].reshape(
        full.shape[0], -1)
    return expected


def test_feature_pixels_are_centred_by_their_stride_on_any_image_size():
    """A stride-16 level without size divisibility (a C4 ResNet's res4) on a 479 x 641 image: 30 x 41 feature pixels,
    and 641 / 41 is not 16. Feature pixel (v', u') is centred at image coordinate (16 v' + 7.5, 16 u' + 7.5); on a
    wall at constant depth that is the full-resolution read at image pixel (16 v' + 8, 16 u' + 8) with the principal
    point moved by +0.5 (the ray through 16 u' + 7.5), and no return (zeros) where that pixel is past the image."""
    from detectron2.layers import ShapeSpec
    from detectron2.modeling import Backbone

    from detic_memory.memory import ImplicitObjectMemory
    from detic_memory.modeling.memory_backbone import MemoryContext

    Hi, Wi, K0, pose, stride = WALL_H, WALL_W, WALL_K, WALL_POSE, 16
    h, w = -(-Hi // stride), -(-Wi // stride)

    class Res4(Backbone):
        def output_shape(self):
            return {"res4": ShapeSpec(channels=4, stride=stride)}

        def forward(self, x):
            return {"res4": torch.zeros(x.shape[0], 4, -(-x.shape[-2] // stride), -(-x.shape[-1] // stride))}

    memory = ImplicitObjectMemory(feature_dim=3, cell_size=0.05)
    backbone = MemoryBackbone(base=Res4(), memory=memory, weight=1.0)
    depth = torch.full((1, Hi, Wi), 2.0)
    state = memory.init_state()
    left = torch.zeros(Hi, Wi, dtype=torch.bool)
    left[:, :300] = True  # two objects: the left columns and the rest
    obs = ObjectObservations(features=torch.tensor([[1.0, 2.0, 3.0], [-4.0, 5.0, 0.5]]), scores=torch.tensor([0.9, 0.9]),
                             masks=torch.stack([left, ~left]))
    memory.write([state], depth, K0[None], pose[None], [obs])

    with torch.no_grad():  # W_m: z_m in the first 3 of the 4 channels, so the enhanced res4 shows z_m itself
        backbone.memory_proj.weight.copy_(torch.eye(4, 3)[:, :, None, None])
    context = MemoryContext(states=[state], depth=depth.clone(), intrinsics=K0[None], pose=pose[None])
    with torch.no_grad(), backbone.memory_context(context):
        enhanced = backbone(torch.zeros(1, 3, Hi, Wi))["res4"][0]
    assert enhanced.shape == (4, h, w) == (4, 30, 41) and (enhanced[3] == 0).all()
    z_m = enhanced[:3]

    expected = stride_rule_memory(memory, state, depth, K0, pose, stride, h, w)
    assert (expected[:, :, 40] == 0).all()  # column 40 is centred at 647.5, past the image: no return
    torch.testing.assert_close(z_m, expected)
    assert (z_m[:, :, :40].abs().sum(0) > 0).all()  # both objects are read everywhere inside the image
    assert {tuple(z_m[:, 0, 0].tolist()), tuple(z_m[:, 0, 39].tolist())} == {(1.0, 2.0, 3.0), (-4.0, 5.0, 0.5)}


def stride16_model(zoo_config, *opts):
    """A Detectron2 model-zoo model with stride-16 features and no size divisibility (C4, DC5), memory on, random
    GroupNorm weights (they stay finite), 479-row test inputs; ``opts`` KEY VALUE pairs on top."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file(zoo_config))
    cfg.MODEL.DEVICE, cfg.MODEL.WEIGHTS = "cpu", ""
    cfg.MODEL.RESNETS.NORM = "GN"
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.RPN.POST_NMS_TOPK_TEST = 8
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"
    cfg.MODEL.MEMORY.CELL_SIZE = 0.05
    cfg.INPUT.MIN_SIZE_TEST, cfg.INPUT.MAX_SIZE_TEST = WALL_H, 1000
    cfg.merge_from_list(list(opts))
    torch.manual_seed(0)
    return build_model(cfg).eval()


def walk_up_to_the_wall(model, stream_id, level):
    """Two objects written by hand on a wall at 2 m (columns 0-299 and the rest, random features), then one frame
    of ``stream_id`` through the model. Returns (instances, enhanced ``level``, the base's ``level``, z_m of
    ``level`` by the hand rule)."""
    depth = torch.full((WALL_H, WALL_W), 2.0)
    state = model.memory_store.state(stream_id, 0)
    left = torch.zeros(WALL_H, WALL_W, dtype=torch.bool)
    left[:, :300] = True
    features = torch.randn(2, model.memory.feature_dim, generator=torch.Generator().manual_seed(3))
    model.memory.write([state], depth[None], WALL_K[None], WALL_POSE[None],
                       [ObjectObservations(features=features, scores=torch.tensor([0.9, 0.9]),
                                           masks=torch.stack([left, ~left]))])
    expected_z_m = stride_rule_memory(model.memory, state, depth, WALL_K, WALL_POSE, 16, 30, 41)
    image = torch.randint(0, 256, (3, WALL_H, WALL_W), generator=torch.Generator().manual_seed(4)).float()
    f = {"image": image, "height": WALL_H, "width": WALL_W, "depth": depth, "intrinsics": WALL_K, "pose": WALL_POSE,
         "stream_id": stream_id, "episode_id": 0, "frame_index": 0}
    captured = {}
    handle = model.backbone.register_forward_hook(lambda module, inputs, output: captured.update(output))
    with torch.no_grad():
        instances = model([f])[0]["instances"]
        base = model.backbone.base(((image - model.pixel_mean) / model.pixel_std)[None])[level]
    handle.remove()
    return instances, captured[level], base, expected_z_m


@pytest.mark.slow
def test_a_dc5_model_reads_memory_at_stride_centres_on_a_641x479_frame():
    """The same rule through the full model: Detectron2's Faster R-CNN R50-DC5 (res5 dilated, stride 16, no size
    divisibility) on a 479 x 641 frame; the enhanced res5 is the base's plus lambda W_m z_m, z_m by the hand rule."""
    model = stride16_model("COCO-Detection/faster_rcnn_R_50_DC5_1x.yaml")
    assert model.backbone.in_features == ["res5"] and model.backbone.size_divisibility == 0
    _, enhanced, base, expected_z_m = walk_up_to_the_wall(model, "dc5", "res5")
    with torch.no_grad():
        expected = base + model.backbone.weight * model.backbone.memory_proj(expected_z_m[None])
    assert enhanced.shape == (1, 2048, 30, 41)
    torch.testing.assert_close(enhanced, expected, atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(enhanced[..., 40], base[..., 40])  # the last column reads no memory


@pytest.mark.slow
def test_a_c4_model_is_embodied_reads_at_stride_centres_and_embeds_with_res5():
    """Detectron2's Faster R-CNN R50-C4 (Res5ROIHeads: pool + res5 shared, no box head; res4 at stride 16, no size
    divisibility) on a 479 x 641 frame: memory enhances res4 by the stride rule, and z_o of each final box is res5's
    output averaged over the box (the box predictor's input), as Res5ROIHeads computes it."""
    model = stride16_model("COCO-Detection/faster_rcnn_R_50_C4_1x.yaml", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                           "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.OBJECT_EMBEDDING", "final_box")
    assert model.backbone.in_features == ["res4"] and model.memory.feature_dim == 2048
    instances, enhanced, base, expected_z_m = walk_up_to_the_wall(model, "c4", "res4")
    with torch.no_grad():
        expected = base + model.backbone.weight * model.backbone.memory_proj(expected_z_m[None])
    torch.testing.assert_close(enhanced, expected, atol=1e-3, rtol=1e-4)
    assert len(instances) > 0 and instances.pred_embeddings.shape == (len(instances), 2048)
    # z_o by hand from Detectron2's parts: the final boxes pooled from the enhanced res4, through res5, averaged
    with torch.no_grad():
        pooled = model.roi_heads.pooler([enhanced], [instances.pred_boxes])
        by_hand = model.roi_heads.res5(pooled).mean(dim=[2, 3])
    torch.testing.assert_close(instances.pred_embeddings, by_hand, atol=1e-4, rtol=1e-4)
    # the default z_o: the feature each detection's proposal was scored on, so its softmax gives the detection's score
    scored = stride16_model("COCO-Detection/faster_rcnn_R_50_C4_1x.yaml", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                            "MODEL.MEMORY.SCORE_THRESH", "0.0")
    instances, _, _, _ = walk_up_to_the_wall(scored, "c4", "res4")
    with torch.no_grad():
        probs = torch.softmax(scored.roi_heads.box_predictor.cls_score(instances.pred_embeddings), dim=1)
    torch.testing.assert_close(probs.gather(1, instances.pred_classes[:, None])[:, 0], instances.scores,
                               atol=1e-6, rtol=1e-4)


@pytest.mark.slow
def test_the_pixel_memory_writes_feature_pixels_at_their_stride_centres():
    """The implicit pixel memory on a DC5 model (res5 at stride 16, no size divisibility), 479 x 641 frame: the
    30 x 41 res5 features are written as the pixels of a depth image padded (no return) to 480 x 656 = 16 x (30, 41),
    so feature pixel u' sits at image coordinate 16 u' + 7.5 -- not spread over the 641 columns."""
    from detic_memory.modeling.memory_backbone import MemoryContext

    model = stride16_model("COCO-Detection/faster_rcnn_R_50_DC5_1x.yaml", "MODEL.MEMORY.TYPE", "implicit_pixel",
                           "MODEL.MEMORY.PIXEL_HIDDEN_DIM", "8")
    Hi, Wi, K0, pose = WALL_H, WALL_W, WALL_K, WALL_POSE
    depth = torch.full((1, Hi, Wi), 2.0)
    features = torch.randn(1, 2048, 30, 41, generator=torch.Generator().manual_seed(5))
    state = model.memory.init_state()
    context = MemoryContext(states=[state], depth=depth, intrinsics=K0[None], pose=pose[None])
    context.base_features["res5"] = features
    with torch.no_grad():
        model.memory_writer.after_forward(model, context, None, None)
        padded = torch.zeros(1, 480, 656)
        padded[:, :Hi, :Wi] = 2.0
        by_hand, unpadded = model.memory.init_state(), model.memory.init_state()
        model.memory.write([by_hand], padded, K0[None], pose[None], features)
        model.memory.write([unpadded], depth, K0[None], pose[None], features)
    assert same_state(state_tensors(state), state_tensors(by_hand))
    assert not same_state(state_tensors(state), state_tensors(unpadded))  # the old spread over 641 columns
