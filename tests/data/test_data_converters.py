"""Converters on small files written in the paper's HDF5 layout and in the TUM RGB-D layout."""
import math
import os

import numpy as np
import pytest
from PIL import Image

from detic_memory.data.converters.conventions import habitat_to_opencv_pose, quat_xyzw_to_matrix
from detic_memory.data.converters.paper_hdf5 import convert_paper_hdf5, parse_detection_literal
from detic_memory.data.converters.rgbd_folder import convert_rgbd_folder
from detic_memory.data.format import decode_segmentation, load_json, read_depth
from detic_memory.data.validate import validate_dataset

from helpers import write_paper_hdf5_episode


def test_detection_literal_is_parsed_without_eval():
    d = parse_detection_literal(b"{'gt_boxes': tensor([[10., 5., 30.5, 25.]]), 'gt_classes': tensor([3, -1])}")
    assert d == {"gt_boxes": [[10.0, 5.0, 30.5, 25.0]], "gt_classes": [3, -1]}
    d = parse_detection_literal("{'gt_boxes': np.array([[1, 2, 3, 4]], dtype=np.float32), 'gt_classes': [0]}")
    assert d["gt_boxes"] == [[1, 2, 3, 4]]
    for evil in ("__import__('os').system('echo pwned')", "{'a': open('/etc/passwd').read()}", "[1, 2]"):
        with pytest.raises(ValueError):
            parse_detection_literal(evil)


def test_habitat_pose_conversion_hand_computed():
    # identity rotation: Habitat camera looks along world -z (y up) -> our world +y, camera down = world -z
    T = habitat_to_opencv_pose([1.0, 1.25, -2.0], [0, 0, 0, 1])
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.0, 1.25])
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # forward
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image down
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)  # image right
    # +90 degrees about Habitat's up axis (a left turn): forward becomes world -x
    q = [0, math.sin(math.pi / 4), 0, math.cos(math.pi / 4)]
    T = habitat_to_opencv_pose([0, 0, 0], q)
    np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_convert_paper_hdf5(tmp_path):
    os.makedirs(tmp_path / "raw" / "sceneA")
    rgb = write_paper_hdf5_episode(str(tmp_path / "raw" / "sceneA" / "ep7.h5"))
    out = str(tmp_path / "out")
    stats = convert_paper_hdf5([str(tmp_path / "raw" / "sceneA" / "ep7.h5")], out)
    assert stats["images"] == 3 and stats["annotations"] == 3
    assert validate_dataset(os.path.join(out, "annotations.json")).ok
    data = load_json(os.path.join(out, "annotations.json"))
    im = data["images"][1]
    assert (im["scene_id"], im["episode_id"], im["frame_index"]) == ("sceneA", "ep7", 1)
    np.testing.assert_allclose(np.array(im["intrinsics"]), [[32, 0, 31.5], [0, 32, 23.5], [0, 0, 1]])  # 90 deg HFOV
    np.testing.assert_allclose(np.array(im["pose"])[:3, 3], [1.0, 2.0, 1.25])
    d = read_depth(os.path.join(out, im["depth_file_name"]), im["depth_scale"])
    assert d[1, 1] == pytest.approx(2.0) and d[0, 0] == 0.0
    a = [a for a in data["annotations"] if a["image_id"] == im["id"]][0]
    assert a["category_id"] == 4 and a["bbox"] == [10.0, 5.0, 20.0, 20.0]
    m = decode_segmentation(a["segmentation"], 48, 64)
    assert m.sum() == 20 * 10 and m[5:25, 10:20].all()
    back = np.asarray(Image.open(os.path.join(out, im["file_name"])))
    assert np.abs(back.astype(int) - rgb[1]).mean() < 3  # JPEG of the same image


def test_convert_tum_folder(tmp_path):
    root = tmp_path / "rec"
    os.makedirs(root / "rgb")
    os.makedirs(root / "depth")
    stamps = [1.00, 1.10, 1.20]
    for t in stamps:
        Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(root / "rgb" / f"{t:.6f}.png")
        Image.fromarray(np.full((6, 8), 10000, np.uint16)).save(root / "depth" / f"{t + 0.005:.6f}.png")
    with open(root / "groundtruth.txt", "w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for k, t in enumerate(stamps):
            f.write(f"{t + 0.003:.4f} {k} 0 1.5 0 0 0 1\n")
        f.write("5.0 9 9 9 0 0 0 1\n")  # no frame near this pose
    out = str(tmp_path / "ds" / "rec.json")
    stats = convert_rgbd_folder(str(root), out, (10, 10, 3.5, 2.5), 5000.0, frames_per_episode=2)
    assert stats["frames"] == 3 and stats["episodes"] == 2
    report = validate_dataset(out)
    assert report.ok, report.format()
    data = load_json(out)
    assert [(i["episode_id"], i["frame_index"]) for i in data["images"]] == [(0, 0), (0, 1), (1, 0)]
    np.testing.assert_allclose(np.array(data["images"][2]["pose"]), [[1, 0, 0, 2], [0, 1, 0, 0], [0, 0, 1, 1.5],
                                                                      [0, 0, 0, 1]])
    d = read_depth(os.path.join(tmp_path / "ds", data["images"][0]["depth_file_name"]), 5000.0)
    assert d[0, 0] == pytest.approx(2.0)
    # a y-up world with an OpenGL camera: identity there looks along -z_world -> our +y
    out2 = str(tmp_path / "ds" / "rec2.json")
    convert_rgbd_folder(str(root), out2, (10, 10, 3.5, 2.5), world_up="y", camera="opengl")
    T = np.array(load_json(out2)["images"][0]["pose"])
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0, -1.5, 0], atol=1e-12)  # (x, y_up, z) -> (x, -z, y)
    np.testing.assert_allclose(quat_xyzw_to_matrix([0, 0, 0, 2.0]), np.eye(3))
