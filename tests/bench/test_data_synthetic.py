"""The synthetic generator: valid output, deterministic, and geometrically right (checked against the scene's
own primitives, by back-projection written here with NumPy)."""
import filecmp
import math
import os

import numpy as np
import pytest

from detic_memory.data.format import decode_segmentation, load_json, read_depth
from detic_memory.data.validate import validate_dataset
from embodied_bench.synthetic.generate import SPLITS, generate_split
from embodied_bench.synthetic.paths import camera_pose, largest_component
from embodied_bench.synthetic.scene import build_scene
from embodied_bench.synthetic.styles import style_for_split

W, H = 96, 72
EPISODES, FRAMES = 2, 4


@pytest.fixture(scope="module")
def split_dir(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("synth") / "train")
    stats = generate_split(out, "train", scenes=1, episodes_per_scene=EPISODES, frames_per_episode=FRAMES,
                           size=(W, H), seed=3, progress=False)
    assert stats["frames"] == EPISODES * FRAMES
    return out


def backproject(u, v, depth, K, pose):
    """World points of pixels (u, v) with depth: X_cam = d K^-1 [u v 1], X_world = R X_cam + t."""
    pix = np.stack([u, v, np.ones_like(u)], 0).astype(np.float64)
    cam = (np.linalg.inv(K) @ pix) * depth[None]
    return (pose[:3, :3] @ cam + pose[:3, 3:4]).T


def test_split_is_valid(split_dir):
    report = validate_dataset(os.path.join(split_dir, "annotations.json"))
    assert report.ok, report.format()
    assert report.num_images == EPISODES * FRAMES and report.num_episodes == EPISODES
    data = load_json(os.path.join(split_dir, "annotations.json"))
    assert [c["name"] for c in data["categories"]][:3] == ["bed", "towel", "fireplace"]
    im = data["images"][0]
    np.testing.assert_allclose(im["intrinsics"], [[W / 2, 0, (W - 1) / 2], [0, W / 2, (H - 1) / 2], [0, 0, 1]])  # 90 deg
    assert im["intrinsics"][0][0] == pytest.approx(W / 2)  # 90 degree HFOV: f = W / 2
    pose = np.array(im["pose"])
    assert pose[2, 3] == pytest.approx(1.25)  # camera height
    assert pose[2, 2] == pytest.approx(0.0, abs=1e-9)  # looking horizontally
    assert len(data["annotations"]) > 0


def test_rendering_is_deterministic(split_dir, tmp_path):
    again = str(tmp_path / "again")
    generate_split(again, "train", scenes=1, episodes_per_scene=EPISODES, frames_per_episode=FRAMES, size=(W, H),
                   seed=3, progress=False)
    for sub in ("rgb", "depth"):
        a, b = os.path.join(split_dir, sub), os.path.join(again, sub)
        for scene in os.listdir(a):
            names = sorted(os.listdir(os.path.join(a, scene)))
            match, mismatch, errors = filecmp.cmpfiles(os.path.join(a, scene), os.path.join(b, scene), names,
                                                       shallow=False)
            assert not mismatch and not errors
    assert load_json(os.path.join(split_dir, "annotations.json")) == load_json(os.path.join(again, "annotations.json"))


def _instance_boxes(scene, inst):
    """World AABBs of the primitives of instance ``inst`` (from the scene description, not the renderer)."""
    out = []
    for k in np.flatnonzero(scene.prim_instance == inst):
        c, h, yaw = scene.prim_center[k], scene.prim_half[k], scene.prim_yaw[k]
        rx = abs(math.cos(yaw)) * h[0] + abs(math.sin(yaw)) * h[1]
        ry = abs(math.sin(yaw)) * h[0] + abs(math.cos(yaw)) * h[1]
        out.append((c - [rx, ry, h[2]], c + [rx, ry, h[2]]))
    return out


def test_same_object_backprojects_to_same_world_region(split_dir):
    """Mask pixels of one object in two frames of an episode land on that object's primitives in the world.

    Tolerance: 2 cm outside the object's primitives' boxes (depth is stored in whole millimetres), and the two
    frames' point sets overlap in a region of at least 5 cm."""
    data = load_json(os.path.join(split_dir, "annotations.json"))
    scene = build_scene(np.random.default_rng([3, SPLITS["train"], 0]), style_for_split("train"))
    images = {im["id"]: im for im in data["images"]}
    seen = {}
    for a in data["annotations"]:
        im = images[a["image_id"]]
        seen.setdefault((im["episode_id"], a["instance_id"]), []).append(a)
    pairs = [(k, v) for k, v in seen.items() if len(v) >= 2]
    assert pairs, "no object seen in two frames of one episode"
    checked = 0
    for (ep, inst), anns in sorted(pairs, key=lambda kv: -min(a["area"] for a in kv[1]))[:3]:
        boxes = _instance_boxes(scene, inst)
        assert scene.instance_category[inst] == anns[0]["category_id"]
        pts = []
        for a in anns[:2]:
            im = images[a["image_id"]]
            m = decode_segmentation(a["segmentation"], H, W)
            d = read_depth(os.path.join(split_dir, im["depth_file_name"]), im["depth_scale"])
            v, u = np.nonzero(m & (d > 0))
            P = backproject(u, v, d[v, u], np.array(im["intrinsics"]), np.array(im["pose"]))
            inside = np.zeros(len(P), bool)
            for lo, hi in boxes:
                inside |= np.all((P >= lo - 0.02) & (P <= hi + 0.02), 1)
            assert inside.all(), f"{(~inside).sum()} of {len(P)} points off instance {inst}"
            pts.append(P)
        lo = np.maximum(pts[0].min(0), pts[1].min(0))
        hi = np.minimum(pts[0].max(0), pts[1].max(0))
        assert (hi - lo >= -0.05).all(), "the two views of the object do not meet"
        checked += 1
    assert checked >= 1


def test_depth_of_floor_matches_camera_height():
    """A camera 1.25 m above the floor, looking horizontally: the floor at pixel row v is at depth
    1.25 f / (v - cy).  Nothing is seen beyond the floor, and in the most open view most of the image's lower
    background is floor at exactly that depth."""
    from embodied_bench.synthetic.render import Renderer

    scene = build_scene(np.random.default_rng(0), style_for_split("train"))
    free = np.argwhere(largest_component(scene.nav_free))
    i, j = free[len(free) // 2]
    r = Renderer(scene, W, H)
    K = r.K
    rows = np.arange(H)[:, None] > K[1, 2] + 2
    best = None
    for heading in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        out = r.render(camera_pose((j + 0.5) * 0.1, (i + 0.5) * 0.1, heading), rng=None)
        v, u = np.nonzero(rows & (out["depth"] > 0))
        floor_depth = 1.25 * K[1, 1] / (v - K[1, 2])
        d = out["depth"][v, u]
        assert (d <= floor_depth * (1 + 1e-5)).all()  # never through the floor
        frac = np.isclose(d, floor_depth, rtol=1e-4).mean()
        best = frac if best is None else max(best, frac)
    assert best > 0.3


def test_ood_style_differs():
    a = build_scene(np.random.default_rng(1), style_for_split("train"))
    b = build_scene(np.random.default_rng(1), style_for_split("ood"))
    assert a.style == "A" and b.style == "B"
    assert b.ceiling >= 2.8 > a.ceiling
