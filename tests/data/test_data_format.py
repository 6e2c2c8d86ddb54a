"""Format helpers and the validator, checked against hand-made cases."""
import copy
import json
import os

import numpy as np
import pytest
from PIL import Image

import detic_memory.data.format as fmt
from detic_memory.data.format import (
    EmbodiedCocoWriter,
    decode_segmentation,
    encode_mask,
    mask_to_xywh,
    read_depth,
    write_depth,
    write_depth_png,
)
from detic_memory.data.validate import validate_dataset, validate_dict


def test_depth_png_roundtrip_mm_and_invalid(tmp_path):
    d = np.array([[1.2344, 0.0, -1.0], [np.nan, np.inf, 70.0]], dtype=np.float32)
    p = str(tmp_path / "d.png")
    write_depth_png(p, d, 1000.0)
    with Image.open(p) as im:
        assert im.mode.startswith("I")  # a 16-bit PNG
        raw = np.asarray(im)
    assert raw[0, 0] == 1234  # millimetres, rounded
    assert raw[1, 2] == 0  # 70 m does not fit 16 bits at mm scale: no return, not clipped
    back = read_depth(p, 1000.0)
    assert back.dtype == np.float32
    assert back[0, 0] == pytest.approx(1.234)
    assert (back.ravel()[1:] == 0).all()


def test_depth_npy_invalid_becomes_zero(tmp_path):
    p = str(tmp_path / "d.npy")
    write_depth(p, np.array([[2.5, np.nan], [-3.0, 4.0]]))
    np.testing.assert_array_equal(read_depth(p), np.array([[2.5, 0.0], [0.0, 4.0]], dtype=np.float32))


def test_mask_box_and_rle_roundtrip(monkeypatch):
    m = np.zeros((5, 7), dtype=bool)
    m[1:3, 2:6] = True
    m[4, 6] = True
    assert mask_to_xywh(m) == [2.0, 1.0, 5.0, 4.0]
    assert mask_to_xywh(np.zeros((3, 3), bool)) is None
    np.testing.assert_array_equal(decode_segmentation(encode_mask(m), 5, 7), m)
    # without pycocotools: uncompressed COCO RLE, column-major runs starting with zeros
    monkeypatch.setattr(fmt, "_mask_util", None)
    tiny = np.array([[1, 0], [1, 1]], dtype=bool)  # column-major: 1 1 0 1
    rle = fmt.encode_mask(tiny)
    assert rle == {"size": [2, 2], "counts": [0, 2, 1, 1]}
    np.testing.assert_array_equal(fmt.decode_segmentation(rle, 2, 2), tiny)


def _tiny_dataset(root):
    """Two frames of one episode, valid by construction."""
    os.makedirs(root, exist_ok=True)
    w = EmbodiedCocoWriter(["chair", "table"])
    K = np.array([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]])
    for f in range(2):
        Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(os.path.join(root, f"{f}.png"))
        write_depth_png(os.path.join(root, f"{f}_d.png"), np.full((6, 8), 2.0))
        iid = w.add_image(f"{f}.png", f"{f}_d.png", 6, 8, K, np.eye(4), "s0", 0, f)
        w.add_annotation(iid, 1, [1, 1, 3, 2])
    w.save(os.path.join(root, "annotations.json"))
    return os.path.join(root, "annotations.json")


def test_validator_accepts_valid(tmp_path):
    report = validate_dataset(_tiny_dataset(str(tmp_path)))
    assert report.ok, report.format()
    assert (report.num_images, report.num_annotations, report.num_scenes, report.num_episodes) == (2, 2, 1, 1)


def test_validator_reports_every_problem_with_field(tmp_path):
    jf = _tiny_dataset(str(tmp_path))
    data = json.load(open(jf))
    bad = copy.deepcopy(data)
    im0, im1 = bad["images"]
    im0["depth_file_name"] = "missing.png"
    im0["pose"] = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # scaled: not rigid
    im1["intrinsics"] = [[10, 0, 3.5], [0, 10, 2.5]]  # 2 x 3
    im1["frame_index"] = 3  # frames 1, 2 missing
    bad["annotations"][1]["id"] = 1  # duplicate annotation id
    bad["annotations"][0]["bbox"] = [6, 4, 5, 5]  # beyond the 8 x 6 image
    bad["images"].append(dict(im1, id=1, file_name="x.png", depth_file_name="y.png"))  # duplicate image id
    report = validate_dict(bad, str(tmp_path), "bad.json")
    found = {(p.field, p.where.split(" ")[0]) for p in report.errors}
    msgs = "\n".join(str(p) for p in report.problems)
    assert ("depth_file_name", "images[0]") in found, msgs
    assert any(p.field == "pose" and "not rigid" in p.message for p in report.errors), msgs
    assert ("intrinsics", "images[1]") in found, msgs
    assert any(p.field == "frame_index" and "missing" in p.message and "[1, 2]" in p.message for p in report.errors), msgs
    assert any(p.field == "id" and "duplicate annotation" in p.message for p in report.errors), msgs
    assert any(p.field == "id" and "duplicate image" in p.message for p in report.errors), msgs
    assert any(p.field == "bbox" and "outside" in p.message for p in report.errors), msgs
    assert all(p.file for p in report.problems)
    # a reflection is not rigid either; frames listed out of order are a warning
    refl = copy.deepcopy(data)
    refl["images"][0]["pose"] = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()
    refl["images"].reverse()
    r2 = validate_dict(refl, str(tmp_path))
    assert any("reflection" in p.message for p in r2.errors)
    assert any(p.severity == "warning" and "out of order" in p.message for p in r2.problems)
