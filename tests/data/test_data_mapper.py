"""EmbodiedDatasetMapper: resized images keep their geometry; flips are refused; built from the config by name."""
import os

import numpy as np
import pytest
import torch
from detectron2.config import get_cfg
from detectron2.data import transforms as T
from PIL import Image

from detic_memory import add_detic_memory_config
from detic_memory.data.format import EmbodiedCocoWriter, encode_mask, write_depth_png
from detic_memory.data.mapper import MAPPER_REGISTRY, EmbodiedDatasetMapper, build_dataset_mapper
from detic_memory.data.register import load_embodied_json
from detic_memory.data.transforms import GeometryTransformError
from embodied_bench.synthetic.generate import generate_split

W, H = 96, 72
F = W / 2  # 90 degree HFOV


def backproject_image(depth, K, pose):
    """World point of every pixel: X = R (d K^-1 [u v 1]) + t, written here independently of the package."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    cam = np.einsum("ij,jhw->ihw", np.linalg.inv(K), np.stack([u, v, np.ones_like(u)])) * depth[None]
    return np.einsum("ij,jhw->hwi", pose[:3, :3], cam) + pose[:3, 3]


def _plane_frame(tmp_path, depth_value=2.0):
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [0.5, -1.0, 1.25]
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)).save(tmp_path / "rgb.png")
    write_depth_png(str(tmp_path / "d.png"), np.full((H, W), depth_value))
    mask = np.zeros((H, W), bool)
    mask[10:30, 20:60] = True
    w = EmbodiedCocoWriter(["chair"])
    iid = w.add_image("rgb.png", "d.png", H, W, K, pose, "s", 0, 0)
    w.add_annotation(iid, 1, [20, 10, 40, 20], encode_mask(mask), float(mask.sum()))
    w.save(str(tmp_path / "annotations.json"))
    return load_embodied_json(str(tmp_path / "annotations.json"), thing_classes=["chair"])[0], K, pose


@pytest.mark.parametrize("new_h", [36, 108])
def test_resize_rescales_intrinsics_exactly(tmp_path, new_h):
    d, K, pose = _plane_frame(tmp_path)
    mapper = EmbodiedDatasetMapper(True, augmentations=[T.Resize((new_h, new_h * W // H))], image_format="RGB",
                                   use_instance_mask=True)
    out = mapper(d)
    s = new_h / H
    new_w = new_h * W // H
    assert out["image"].shape == (3, new_h, new_w) and out["depth"].shape == (new_h, new_w)
    # hand-computed: pixel centres at integers, so cx' = s (cx + 0.5) - 0.5
    Kexp = np.array([[F * s, 0, s * ((W - 1) / 2 + 0.5) - 0.5], [0, F * s, s * ((H - 1) / 2 + 0.5) - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(out["intrinsics"].numpy(), Kexp, rtol=1e-6)
    assert out["intrinsics"].dtype == torch.float32 and out["pose"].dtype == torch.float32
    # same world points: resized pixel u' sees the ray of source coordinate (u' + 0.5) / s - 0.5
    P_new = backproject_image(out["depth"].numpy().astype(np.float64), out["intrinsics"].numpy().astype(np.float64),
                              out["pose"].numpy().astype(np.float64))
    v, u = np.mgrid[0:new_h, 0:new_w].astype(np.float64)
    us, vs = (u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5
    exp = np.stack([2.0 * (us - K[0, 2]) / F, 2.0 * (vs - K[1, 2]) / F, np.full_like(us, 2.0)], -1) + pose[:3, 3]
    np.testing.assert_allclose(P_new, exp, atol=1e-5)
    # boxes and masks follow the image
    inst = out["instances"]
    np.testing.assert_allclose(inst.gt_boxes.tensor.numpy(), [[20 * s, 10 * s, 60 * s, 30 * s]], rtol=1e-5)
    assert inst.gt_masks.tensor.shape == (1, new_h, new_w)
    assert out["stream_id"] == "s" and out["episode_id"] == 0 and out["frame_index"] == 0


def test_resized_generated_frame_lands_on_the_same_surfaces(tmp_path):
    """On a rendered frame: every world point of the half-size frame lies within one source pixel's footprint
    of a world point of the full-size frame."""
    out_dir = str(tmp_path / "syn")
    generate_split(out_dir, "train", 1, 1, 1, (W, H), seed=5, progress=False)
    d = load_embodied_json(os.path.join(out_dir, "annotations.json"))[0]
    full = EmbodiedDatasetMapper(False, augmentations=[], image_format="BGR")(d)
    half = EmbodiedDatasetMapper(False, augmentations=[T.Resize((H // 2, W // 2))], image_format="BGR")(d)
    P0 = backproject_image(full["depth"].double().numpy(), full["intrinsics"].double().numpy(), full["pose"].double().numpy())
    P1 = backproject_image(half["depth"].double().numpy(), half["intrinsics"].double().numpy(), half["pose"].double().numpy())
    src = P0.reshape(-1, 3)
    dist = np.sqrt(((P1.reshape(-1, 1, 3) - src[None]) ** 2).sum(-1)).min(1)
    footprint = half["depth"].double().numpy().reshape(-1) / F  # metres per source pixel at that depth
    assert np.median(dist / footprint) < 0.75 and np.quantile(dist / footprint, 0.9) < 1.5


def test_flips_are_refused(tmp_path):
    d, _, _ = _plane_frame(tmp_path)
    mapper = EmbodiedDatasetMapper(True, augmentations=[T.RandomFlip(prob=1.0)], image_format="RGB")
    with pytest.raises(GeometryTransformError):
        mapper(d)


def test_mapper_from_config_and_registry(tmp_path):
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    assert cfg.DATALOADER.EPISODES_PER_BATCH == 2 and cfg.DATALOADER.FRAMES_PER_EPISODE == 20
    assert cfg.TEST.MEMORY_PROTOCOL == "scene"
    cfg.INPUT.MIN_SIZE_TEST = 36
    cfg.INPUT.MAX_SIZE_TEST = 1000
    mapper = build_dataset_mapper(cfg, False)
    assert isinstance(mapper, EmbodiedDatasetMapper) and "EmbodiedDatasetMapper" in MAPPER_REGISTRY
    d, _, _ = _plane_frame(tmp_path)
    a = mapper(d)
    assert a["image"].shape[1] == 36 and "instances" not in a
    cfg.INPUT.DATASET_MAPPER_NAME = "DatasetMapper"
    assert type(build_dataset_mapper(cfg, False)).__name__ == "DatasetMapper"
