"""StreamedAP50, image by image, against pycocotools' COCOeval on the same images (evaluate_ap50): equal floats."""
import math

import numpy as np

from detic_memory.evaluation.embodied_ap50 import evaluate_ap50
from detic_memory.evaluation.streamed_ap50 import StreamedAP50


def random_frames(seed, n_frames=30, num_classes=4):
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n_frames):
        m = int(rng.integers(0, 6)) if f % 7 else 0  # some images without ground truth
        xy = rng.uniform(0, 80, (m, 2))
        gt = np.concatenate([xy, xy + rng.uniform(4, 30, (m, 2))], axis=1)
        gt_classes = rng.integers(0, num_classes - 1, m)  # the last class never has ground truth
        boxes, classes = [], []
        for b, c in zip(gt, gt_classes):  # detections near the objects: IoUs around 0.5, some exactly equal
            for _ in range(int(rng.integers(0, 4))):
                boxes.append(b + rng.choice([0.0, 0.5, 2.0, 6.0], 4) * rng.choice([-1, 1], 4))
                classes.append(c if rng.random() < 0.8 else rng.integers(0, num_classes))
        k = int(rng.integers(0, 5)) if f % 5 else 130  # false positives; once over 100 of one class in an image
        xy = rng.uniform(0, 80, (k, 2))
        boxes += list(np.concatenate([xy, xy + rng.uniform(2, 20, (k, 2))], axis=1))
        classes += list(rng.integers(0, num_classes, k) if f % 5 else np.zeros(k, np.int64))
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2])  # a box's width and height are not negative
        scores = np.round(rng.uniform(0, 1, len(boxes)), 1)  # ties
        frames.append((boxes, scores, np.asarray(classes, np.int64), gt, gt_classes))
    return frames


def coco(frames, num_classes):
    images, detections = [], []
    for n, (boxes, scores, classes, gt, gt_classes) in enumerate(frames):
        images.append({"eval_id": n, "height": 1, "width": 1, "episode_number": 1, "annotations": [
            {"bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "category_id": int(c)} for b, c in zip(gt, gt_classes)]})
        detections += [{"eval_id": n, "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "score": float(s),
                        "category_id": int(c)} for b, s, c in zip(boxes, scores, classes)]
    return evaluate_ap50(images, detections, [str(k) for k in range(num_classes)], stages=())


def test_the_streamed_ap50_is_cocoevals_to_the_last_bit():
    for seed in range(12):
        frames = random_frames(seed)
        streamed = StreamedAP50(4)
        for frame in frames:
            streamed.add(*frame)
        reference = coco(frames, 4)
        assert streamed.ap50() == reference["AP50"], seed
        for mine, theirs in zip(streamed.per_class(), reference["per_class"].values()):
            assert (math.isnan(mine) and math.isnan(theirs)) or mine == theirs, seed
    assert 0 < reference["AP50"] < 100  # a case with both matches and misses


def test_what_a_streamed_ap50_keeps_and_its_edge_cases():
    ap = StreamedAP50(2)
    assert ap.ap50() is None  # no ground truth at all
    ap.add(np.zeros((0, 4)), [], [], [[0, 0, 10, 10]], [0])  # a missed object
    assert ap.ap50() == 0.0 and math.isnan(ap.per_class()[1])
    ap.add([[0, 0, 10, 10]], [0.9], [0], [[0, 0, 10, 10]], [0])  # found in the next image
    assert ap.summary() == {"AP50": ap.ap50(), "images": 2, "detections": 1}
    # recall reaches 0.5 at precision 1: 51 of the 101 recall thresholds read 1
    assert math.isclose(ap.ap50(), 100.0 * 51 / 101, rel_tol=1e-12)
