"""AP50 of embodied test walks (detic_memory.evaluation), against hand-computed values and plain pycocotools.

Hand values use COCO's 101-point interpolation: detections sorted by score give cumulative recall r_i and
precision p_i; the interpolated precision at i is max_{j >= i} p_j; for each recall threshold t in
{0, 0.01, ..., 1} the precision is the interpolated one at the first i with r_i >= t (0 if recall never
reaches t); AP is the mean of those 101 values.
"""
import contextlib
import copy
import io
import json
import math
import uuid

import numpy as np
import pytest
import torch
from detectron2.config import get_cfg
from detectron2.data import DatasetCatalog, MetadataCatalog
from detectron2.evaluation.testing import flatten_results_dict, print_csv_format
from detectron2.structures import Boxes, BoxMode, Instances
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from detic_memory.evaluation import (
    DEFAULT_STAGES,
    EVALUATOR_TYPE,
    EmbodiedAP50Evaluator,
    build_embodied_evaluator,
    evaluate_ap50,
    format_ap50_table,
    normalize_stages,
)

NAN = float("nan")


def approx(expected):
    """Equality within 1e-12: pycocotools' precision tp / (tp + fp + eps) makes a perfect class 100 - 2e-14."""
    return pytest.approx(expected, abs=1e-12)


def image(eval_id, annotations, episode=1, height=100, width=200):
    return {"eval_id": eval_id, "height": height, "width": width, "annotations": annotations,
            "episode_number": episode}


def gt(bbox, category=0, crowd=0):
    return {"bbox": list(bbox), "category_id": category, "iscrowd": crowd}


def det(eval_id, bbox, score, category=0):
    return {"eval_id": eval_id, "bbox": list(bbox), "score": score, "category_id": category}


def coco_ap50(images, detections, num_classes, tmp_path, img_ids=None, cat_ids=None):
    """pycocotools' stats[1] x 100, the plain way: a GT JSON file, loadRes of a result list, default params."""
    data = {
        "images": [{"id": im["eval_id"], "height": im["height"], "width": im["width"]} for im in images],
        "categories": [{"id": k + 1, "name": f"c{k}"} for k in range(num_classes)],
        "annotations": [],
    }
    for im in images:
        for a in im["annotations"]:
            data["annotations"].append({"id": len(data["annotations"]) + 1, "image_id": im["eval_id"],
                                        "category_id": a["category_id"] + 1, "bbox": a["bbox"],
                                        "area": a["bbox"][2] * a["bbox"][3], "iscrowd": a["iscrowd"]})
    path = tmp_path / f"gt_{uuid.uuid4().hex}.json"
    path.write_text(json.dumps(data))
    results = [{"image_id": d["eval_id"], "category_id": d["category_id"] + 1, "bbox": list(d["bbox"]),
                "score": d["score"]} for d in detections]
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO(str(path))
        ev = COCOeval(coco_gt, coco_gt.loadRes(results), "bbox")
        if img_ids is not None:
            ev.params.imgIds = sorted(img_ids)
        if cat_ids is not None:
            ev.params.catIds = [k + 1 for k in cat_ids]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return 100.0 * ev.stats[1] if ev.stats[1] > -1 else NAN


def same(a, b, tol=1e-12):
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol


def check_hand_and_coco(result, hand, images, detections, num_classes, tmp_path):
    assert result["AP50"] == approx(hand)
    assert same(result["AP50"], coco_ap50(images, detections, num_classes, tmp_path))


# ----------------------------------------------------------------------------------------------- metric


def test_perfect_detections_score_100_everywhere():
    images, dets = [], []
    rng = np.random.default_rng(1)
    for i, episode in enumerate([1, 5, 10, 11, 20, 30, 50, 60, 100]):
        anns = [gt([10 * j, 5 * j, 20 + j, 15 + j], category=(i + j) % 3) for j in range(1 + i % 3)]
        images.append(image(i + 1, anns, episode))
        dets += [det(i + 1, a["bbox"], 1.0, a["category_id"]) for a in anns]
    images.append(image(99, [], 3))  # an image without ground truth (and without detections)
    rng.shuffle(dets)
    r = evaluate_ap50(images, dets, ["a", "b", "c"])
    assert r["AP50"] == approx(100)
    assert r["per_class"] == approx({"a": 100, "b": 100, "c": 100})
    assert r["per_stage"] == approx({"1-10": 100, "11-25": 100, "26-50": 100, "51-100": 100})
    assert (r["num_images"], r["num_detections"]) == (10, len(dets))


def test_tp_fp_tp_hand_value(tmp_path):
    # 2 GT in 2 images; sorted detections TP(0.9), FP(0.8), TP(0.7):
    # recall 1/2, 1/2, 1; precision 1, 1/2, 2/3 -> interpolated 1, 2/3, 2/3.
    # Thresholds 0.00..0.50 (51) -> 1; 0.51..1.00 (50) -> 2/3.  AP = (51 + 50 * 2/3) / 101 = 253/303.
    images = [image(1, [gt([10, 10, 50, 50])]), image(2, [gt([100, 20, 40, 60])])]
    dets = [det(1, [10, 10, 50, 50], 0.9), det(1, [150, 50, 30, 30], 0.8), det(2, [100, 20, 40, 60], 0.7)]
    r = evaluate_ap50(images, dets, ["chair"])
    check_hand_and_coco(r, 100 * 253 / 303, images, dets, 1, tmp_path)
    assert r["per_class"]["chair"] == r["AP50"]


def test_iou_just_below_and_above_half(tmp_path):
    # GT [0, 0, 10, 10]: a box [0, 0, 10, 4.9] has IoU 0.49 (FP), [0, 0, 10, 5.1] IoU 0.51 (TP).
    # Sorted FP(0.9), TP(0.8): recall 0, 1; precision 0, 1/2 -> interpolated 1/2, 1/2; every threshold -> 1/2.
    images = [image(1, [gt([0, 0, 10, 10])])]
    dets = [det(1, [0, 0, 10, 4.9], 0.9), det(1, [0, 0, 10, 5.1], 0.8)]
    check_hand_and_coco(evaluate_ap50(images, dets, ["cup"]), 50.0, images, dets, 1, tmp_path)


@pytest.mark.parametrize("height, hand", [(4.9, 0.0), (5.0, 100.0), (5.1, 100.0)])
def test_single_detection_at_the_iou_threshold(tmp_path, height, hand):
    # IoU = height / 10: a match needs IoU >= 0.5 (exactly 0.5 matches, as in pycocotools).
    images = [image(1, [gt([0, 0, 10, 10])])]
    dets = [det(1, [0, 0, 10, height], 0.9)]
    check_hand_and_coco(evaluate_ap50(images, dets, ["cup"]), hand, images, dets, 1, tmp_path)


def test_wrong_class_detection(tmp_path):
    # Class a: GT in image 1, its TP (0.9) -> AP 100.  Class b: GT in image 2; a b-detection on a's box in image 1
    # (0.95, FP) then b's TP (0.6): recall 0, 1; precision 0, 1/2 -> AP 50.  Mean 75.
    images = [image(1, [gt([10, 10, 30, 30], 0)]), image(2, [gt([60, 40, 30, 20], 1)])]
    dets = [det(1, [10, 10, 30, 30], 0.9, 0), det(1, [10, 10, 30, 30], 0.95, 1), det(2, [60, 40, 30, 20], 0.6, 1)]
    r = evaluate_ap50(images, dets, ["a", "b"])
    check_hand_and_coco(r, 75.0, images, dets, 2, tmp_path)
    assert r["per_class"] == approx({"a": 100, "b": 50})


def test_crowd_ground_truth_is_ignored(tmp_path):
    # Class a: one GT and one crowd region [50, 50, 40, 40].  A detection inside the crowd region (0.95; crowd
    # IoU = intersection / detection area = 1) is ignored, not a FP; the TP (0.5) alone gives AP 100 (50 if the
    # crowd detection were a FP).  Class b has only crowd ground truth: no AP (nan), left out of the mean.
    images = [image(1, [gt([0, 0, 10, 10], 0), gt([50, 50, 40, 40], 0, crowd=1), gt([120, 0, 50, 50], 1, crowd=1)])]
    dets = [det(1, [55, 55, 10, 10], 0.95, 0), det(1, [0, 0, 10, 10], 0.5, 0), det(1, [125, 5, 20, 20], 0.7, 1)]
    r = evaluate_ap50(images, dets, ["a", "b"])
    check_hand_and_coco(r, 100.0, images, dets, 2, tmp_path)
    assert r["per_class"]["a"] == approx(100) and math.isnan(r["per_class"]["b"])


def test_duplicate_detections_are_false_positives(tmp_path):
    # 2 GT in one image; sorted g1 (0.9, TP), g1 again (0.85, FP), g1 again (0.8, FP), g2 (0.7, TP):
    # recall 1/2, 1/2, 1/2, 1; precision 1, 1/2, 1/3, 1/2 -> interpolated 1, 1/2, 1/2, 1/2.
    # Thresholds 0.00..0.50 (51) -> 1; 0.51..1.00 (50) -> 1/2.  AP = (51 + 25) / 101 = 76/101.
    g1, g2 = [10, 10, 40, 40], [100, 30, 50, 40]
    images = [image(1, [gt(g1), gt(g2)])]
    dets = [det(1, g1, 0.9), det(1, [11, 10, 40, 40], 0.85), det(1, g1, 0.8), det(1, g2, 0.7)]
    check_hand_and_coco(evaluate_ap50(images, dets, ["box"]), 100 * 76 / 101, images, dets, 1, tmp_path)


def test_image_without_ground_truth_contributes_false_positives(tmp_path):
    # Image 2 has no GT; its detection (0.9) is a FP before image 1's TP (0.5): AP 50.
    images = [image(1, [gt([10, 10, 20, 20])]), image(2, [])]
    dets = [det(1, [10, 10, 20, 20], 0.5), det(2, [10, 10, 20, 20], 0.9)]
    check_hand_and_coco(evaluate_ap50(images, dets, ["box"]), 50.0, images, dets, 1, tmp_path)


def test_per_stage_split():
    # Episode 1: perfect (TP 1.0).  Episode 12: only a FP (0.5).  Episode 101: perfect (TP 0.9), in no stage.
    # Stage 1-10: 100.  Stage 11-25: 0.  Stages 26-50, 51-100: no images -> nan.
    # Overall, 3 GT, sorted TP, TP, FP: recall 1/3, 2/3, 2/3; precision 1, 1, 2/3 -> interpolated 1, 1, 2/3.
    # Thresholds 0.00..0.66 (67) -> 1; 0.67..1.00 -> recall never reached, 0.  AP = 67/101.
    images = [image(1, [gt([0, 0, 20, 20])], episode=1), image(2, [gt([0, 0, 20, 20])], episode=12),
              image(3, [gt([50, 50, 20, 20])], episode=101)]
    dets = [det(1, [0, 0, 20, 20], 1.0), det(2, [100, 60, 20, 20], 0.5), det(3, [50, 50, 20, 20], 0.9)]
    r = evaluate_ap50(images, dets, ["box"])
    assert r["AP50"] == approx(100 * 67 / 101)
    assert r["per_stage"]["1-10"] == approx(100) and r["per_stage"]["11-25"] == 0.0
    assert list(r["per_stage"]) == ["1-10", "11-25", "26-50", "51-100"]
    assert math.isnan(r["per_stage"]["26-50"]) and math.isnan(r["per_stage"]["51-100"])
    r = evaluate_ap50(images, dets, ["box"], stages=[[1, 1], [2, 200]])
    assert r["per_stage"] == approx({"1-1": 100, "2-200": 100 * 51 / 101})


def test_random_case_matches_pycocotools(tmp_path):
    rng = np.random.default_rng(1234)
    images, dets = [], []
    for i in range(1, 21):
        anns = []
        for _ in range(rng.integers(0, 6)):
            x, y = rng.uniform(0, 150, 2)
            w, h = rng.uniform(5, 60, 2)
            anns.append(gt([x, y, w, h], int(rng.integers(3)), int(rng.random() < 0.1)))
        images.append(image(i, anns, episode=int(rng.integers(1, 120)), height=240, width=320))
        for a in anns:
            for _ in range(rng.integers(0, 3)):  # 0, 1 or 2 (a duplicate) jittered copies
                x, y, w, h = a["bbox"]
                box = [x + rng.normal(0, 0.2 * w), y + rng.normal(0, 0.2 * h), w * rng.uniform(0.6, 1.4),
                       h * rng.uniform(0.6, 1.4)]
                cat = a["category_id"] if rng.random() < 0.85 else int(rng.integers(3))
                dets.append(det(i, box, float(rng.random()), cat))
        for _ in range(rng.integers(0, 4)):
            dets.append(det(i, [*rng.uniform(0, 250, 2), *rng.uniform(5, 60, 2)], float(rng.random()),
                            int(rng.integers(3))))
    r = evaluate_ap50(images, copy.deepcopy(dets), ["a", "b", "c"])
    assert 0 < r["AP50"] < 100
    assert same(r["AP50"], coco_ap50(images, dets, 3, tmp_path), 1e-9)
    for k, name in enumerate("abc"):
        assert same(r["per_class"][name], coco_ap50(images, dets, 3, tmp_path, cat_ids=[k]), 1e-9)
    for first, last in DEFAULT_STAGES:
        ids = [im["eval_id"] for im in images if first <= im["episode_number"] <= last]
        expected = coco_ap50(images, dets, 3, tmp_path, img_ids=ids) if ids else NAN
        assert same(r["per_stage"][f"{first}-{last}"], expected, 1e-9)


def test_no_detections_and_no_ground_truth():
    images = [image(1, [gt([0, 0, 10, 10], 0)]), image(2, [])]
    r = evaluate_ap50(images, [], ["a", "b"])
    assert r["AP50"] == 0.0 and r["per_class"]["a"] == 0.0 and math.isnan(r["per_class"]["b"])
    assert r["per_stage"]["1-10"] == 0.0 and r["num_detections"] == 0
    r = evaluate_ap50([image(1, [])], [det(1, [0, 0, 5, 5], 0.5)], ["a"])
    assert math.isnan(r["AP50"]) and math.isnan(r["per_class"]["a"])


def test_invalid_inputs():
    images = [image(1, [gt([0, 0, 10, 10])])]
    with pytest.raises(ValueError, match="eval_id 7"):
        evaluate_ap50(images, [det(7, [0, 0, 10, 10], 0.5)], ["a"])
    with pytest.raises(ValueError, match="category_id 3"):
        evaluate_ap50(images, [det(1, [0, 0, 10, 10], 0.5, 3)], ["a"])
    with pytest.raises(ValueError, match="two images"):
        evaluate_ap50(images + images, [], ["a"])
    assert normalize_stages([[1, 10], (11, 25)]) == ((1, 10), (11, 25))
    for bad in ([[0, 5]], [[5, 4]], [[1, 2, 3]], [[1, 2], [1, 2]], [[1.5, 3]]):
        with pytest.raises(ValueError):
            normalize_stages(bad)


def test_format_ap50_table():
    r = evaluate_ap50([image(1, [gt([0, 0, 10, 10])], episode=3)], [det(1, [0, 0, 10, 10], 0.5)], ["mug", "lamp"])
    text = format_ap50_table(r)
    assert "AP50 = 100.00" in text and "mug" in text and "lamp" in text and "11-25" in text
    entry = json.loads(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v)
                                   for k, v in dict(r, per_class={"mug": 100.0, "lamp": None}).items()}))
    text = format_ap50_table(entry)
    lamp_row = next(line for line in text.splitlines() if "lamp" in line)
    assert lamp_row.replace(" ", "") == "|lamp|-|" and "nan" not in text
    assert "AP50 = -" in format_ap50_table(dict(entry, AP50=None))


# -------------------------------------------------------------------------------------------- evaluator


CLASSES = ["chair", "table", "plant"]


@pytest.fixture
def dataset():
    """A registered 3-image dataset (removed afterwards); plant has no ground truth; image 12 is never walked."""
    name = f"test_ap50_{uuid.uuid4().hex[:8]}"
    dicts = [
        {"image_id": 10, "height": 100, "width": 200, "annotations": [
            {"bbox": [10, 10, 30, 40], "bbox_mode": BoxMode.XYWH_ABS, "category_id": 0, "iscrowd": 0},
            {"bbox": [50, 20, 90, 60], "bbox_mode": BoxMode.XYXY_ABS, "category_id": 1, "iscrowd": 0}]},
        {"image_id": 11, "height": 100, "width": 200, "annotations": [
            {"bbox": [0, 0, 20, 20], "bbox_mode": BoxMode.XYWH_ABS, "category_id": 0}]},
        {"image_id": 12, "height": 100, "width": 200, "annotations": [
            {"bbox": [5, 5, 10, 10], "bbox_mode": BoxMode.XYWH_ABS, "category_id": 1, "iscrowd": 0}]},
    ]
    DatasetCatalog.register(name, lambda: copy.deepcopy(dicts))
    MetadataCatalog.get(name).set(thing_classes=CLASSES, evaluator_type=EVALUATOR_TYPE)
    yield name
    DatasetCatalog.remove(name)
    MetadataCatalog.remove(name)


def outputs(boxes_xyxy, scores, classes, size=(100, 200)):
    inst = Instances(size)
    inst.pred_boxes = Boxes(torch.tensor(boxes_xyxy, dtype=torch.float32).reshape(-1, 4))
    inst.scores = torch.tensor(scores, dtype=torch.float32)
    inst.pred_classes = torch.tensor(classes, dtype=torch.int64)
    return [{"instances": inst}]


def walk_input(image_id, pass_index, stream_step):
    return [{"image_id": image_id, "height": 100, "width": 200, "pass_index": pass_index,
             "stream_step": stream_step, "stream_id": "scene0", "episode_id": stream_step % 12}]


def test_evaluator_end_to_end_scene_x2(dataset, tmp_path):
    results_file = tmp_path / "results.json"
    results_file.write_text(json.dumps({"other_dataset": {"AP50": 12.5}, dataset: {"AP50": 1.0, "stale": True}}))
    ev = EmbodiedAP50Evaluator(dataset, output_dir=str(tmp_path), protocol="scene_x2")
    ev.reset()
    # Pass 0 (episodes 1, 2): perfect.  Pass 1 (episodes 13, 14): frame 10 gets one chair FP, frame 11 nothing.
    ev.process(walk_input(10, 0, 0), outputs([[10, 10, 40, 50], [50, 20, 90, 60]], [0.9, 0.8], [0, 1]))
    ev.process(walk_input(11, 0, 1), outputs([[0, 0, 20, 20]], [0.7], [0]))
    ev.process(walk_input(10, 1, 12), outputs([[150, 60, 190, 95]], [0.95], [0]))
    ev.process(walk_input(11, 1, 13), outputs([], [], []))
    res = ev.evaluate()
    # chair: 4 GT, sorted FP(0.95), TP(0.9), TP(0.7): recall 0, 1/4, 1/2; precision 0, 1/2, 2/3
    #   -> interpolated 2/3 up to recall 1/2 (51 thresholds), then 0: AP = 51/101 * 2/3 = 34/101.
    # table: 2 GT (frame 10 in both passes), TP(0.8): recall 1/2 at precision 1 -> 51/101.  plant: no GT.
    # Overall (34/101 + 51/101) / 2 = 85/202.  Stage 1-10 perfect: 100; stage 11-25 (no TP): 0.
    m = res["bbox"]
    assert list(res) == ["bbox"]
    assert list(m) == ["AP50", "AP50-chair", "AP50-table", "AP50-plant", "AP50-stage-1-10", "AP50-stage-11-25",
                       "AP50-stage-26-50", "AP50-stage-51-100"]
    assert m["AP50"] == approx(100 * 85 / 202)
    assert m["AP50-chair"] == approx(100 * 34 / 101)
    assert m["AP50-table"] == approx(100 * 51 / 101)
    assert math.isnan(m["AP50-plant"]) and math.isnan(m["AP50-stage-26-50"])
    assert m["AP50-stage-1-10"] == approx(100) and m["AP50-stage-11-25"] == 0.0
    print_csv_format(res)
    assert all(isinstance(float(v), float) for v in flatten_results_dict(res).values())

    def no_nan(token):
        raise AssertionError(f"non-JSON constant {token} in results.json")

    data = json.loads(results_file.read_text(), parse_constant=no_nan)
    assert data["other_dataset"] == {"AP50": 12.5}
    entry = data[dataset]
    assert set(entry) == {"AP50", "per_class", "per_stage", "num_images", "num_detections", "protocol"}
    assert entry["AP50"] == approx(100 * 85 / 202)
    assert entry["per_class"]["plant"] is None and entry["per_stage"]["51-100"] is None
    assert entry["per_stage"]["1-10"] == approx(100)
    assert (entry["num_images"], entry["num_detections"], entry["protocol"]) == (4, 4, "scene_x2")
    assert "AP50 = 42.08" in format_ap50_table(entry)


def test_evaluator_no_detections_defaults_and_errors(dataset, tmp_path):
    ev = EmbodiedAP50Evaluator(dataset, distributed=False)
    ev.reset()
    ev.process([{"image_id": 11, "height": 100, "width": 200}], outputs([], [], []))  # pass 0, episode 1
    m = ev.evaluate()["bbox"]
    assert m["AP50"] == 0.0 and m["AP50-chair"] == 0.0 and math.isnan(m["AP50-table"])
    assert m["AP50-stage-1-10"] == 0.0 and math.isnan(m["AP50-stage-11-25"])
    ev.reset()
    assert ev.evaluate() == {}
    with pytest.raises(KeyError, match="image_id 999"):
        ev.process([{"image_id": 999, "height": 100, "width": 200}], outputs([], [], []))
    ev.process([{"image_id": 11}], outputs([], [], []))
    ev.process([{"image_id": 11}], outputs([], [], []))
    with pytest.raises(ValueError, match="processed twice"):
        ev.evaluate()
    with pytest.raises(KeyError, match="no_such_dataset"):
        EmbodiedAP50Evaluator("no_such_dataset")


def test_corrupt_results_json_is_kept_and_named(dataset, tmp_path):
    results_file = tmp_path / "results.json"
    results_file.write_text("{not json")
    ev = EmbodiedAP50Evaluator(dataset, output_dir=str(tmp_path))
    ev.process(walk_input(11, 0, 0), outputs([[0, 0, 20, 20]], [0.7], [0]))
    with pytest.raises(ValueError, match="results.json"):
        ev.evaluate()
    assert results_file.read_text() == "{not json"


def test_build_embodied_evaluator(dataset, tmp_path):
    from detic_memory import add_detic_memory_config

    cfg = add_detic_memory_config(get_cfg())
    cfg.OUTPUT_DIR = str(tmp_path)
    cfg.TEST.AP50_STAGES = [[1, 5], [6, 10]]
    ev = build_embodied_evaluator(cfg, dataset)
    assert isinstance(ev, EmbodiedAP50Evaluator)
    ev.process(walk_input(11, 0, 6), outputs([[0, 0, 20, 20]], [0.7], [0]))
    assert list(ev.evaluate()["bbox"])[-2:] == ["AP50-stage-1-5", "AP50-stage-6-10"]
    entry = json.loads((tmp_path / "results.json").read_text())[dataset]
    assert entry["per_stage"]["1-5"] is None and entry["per_stage"]["6-10"] == approx(100)
    assert entry["protocol"] == "scene"
    other = f"{dataset}_coco"
    MetadataCatalog.get(other).set(thing_classes=CLASSES, evaluator_type="coco")
    try:
        with pytest.raises(NotImplementedError, match=f"'coco'.*{other}"):
            build_embodied_evaluator(cfg, other)
    finally:
        MetadataCatalog.remove(other)
