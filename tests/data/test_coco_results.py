"""run_stream's detections_coco.json (detic_memory.data.coco_results) and its overlays (detectron2's Visualizer), with a
stub detector whose detections are known."""
import copy
import os
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from detectron2.structures import Boxes, Instances
from pycocotools import mask as mask_util
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from detic_memory.data.coco_results import CocoDetections
from detic_memory.data.format import load_json
from detic_memory.data.streams import RecordedStream, StreamFrame
from detic_memory.runtime.stream_runner import run_stream

CLASSES = ["chair", "table", "plant"]


def _stream(sizes):
    """A stream of grey frames of the given (height, width) sizes, one scene, no ground truth."""
    frames = []
    for k, (h, w) in enumerate(sizes):
        rgb = np.full((h, w, 3), 90, dtype=np.uint8)
        depth = np.full((h, w), 2.0, dtype=np.float32)
        frames.append(StreamFrame(name=f"rgb/{k:03d}.png", scene_id="room", episode_id=0, frame_index=k,
                                  intrinsics=np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]]), pose=np.eye(4),
                                  loader=lambda rgb=rgb, depth=depth: (rgb, depth)))
    return RecordedStream(kind="tum", source="stub", frames=frames, classes=list(CLASSES))


class StubDetector:
    """Returns, for every frame, three detections: a chair (0.9), a table (0.2, under run_stream's 0.3 for a model
    without memory) and a plant (0.6); with ``masks``, each a hand-made rectangle inside its box."""

    BOXES = [[20.0, 10.0, 35.0, 20.0], [2.0, 3.0, 12.0, 30.0], [40.0, 25.0, 60.0, 45.0]]
    CLASSES = [0, 1, 2]
    SCORES = [0.9, 0.2, 0.6]
    RECTANGLES = [(slice(10, 20), slice(20, 35)), (slice(5, 25), slice(4, 10)), (slice(30, 40), slice(45, 55))]

    def __init__(self, masks=False):
        self.masks = masks
        self.cfg = SimpleNamespace(MODEL=SimpleNamespace(ROI_HEADS=SimpleNamespace(NUM_CLASSES=len(CLASSES))))

    def mask(self, k, h, w):
        mask = np.zeros((h, w), dtype=bool)
        mask[self.RECTANGLES[k]] = True
        return mask

    def __call__(self, rgb, depth, intrinsics, pose, stream_id=None, episode_id=None):
        h, w = rgb.shape[:2]
        instances = Instances((h, w))
        instances.pred_boxes = Boxes(torch.tensor(self.BOXES))
        instances.scores = torch.tensor(self.SCORES)
        instances.pred_classes = torch.tensor(self.CLASSES)
        if self.masks:
            instances.pred_masks = torch.from_numpy(np.stack([self.mask(k, h, w) for k in range(3)]))
        return instances


def _evaluate(gt: COCO, annotations, kind):
    """COCO AP (IoU 0.5:0.95) of ``annotations`` as detections on ``gt``."""
    evaluation = COCOeval(gt, gt.loadRes(copy.deepcopy(annotations)), kind)
    evaluation.evaluate()
    evaluation.accumulate()
    evaluation.summarize()
    return evaluation.stats[0]


@pytest.mark.parametrize("masks", [False, True])
def test_run_stream_writes_a_coco_file_of_its_detections(tmp_path, masks):
    sizes = [(48, 64), (48, 64), (50, 70)]
    output = str(tmp_path / "run")
    summary = run_stream(StubDetector(masks), _stream(sizes), output, video=False, overlays=False, progress=False)
    assert summary["written"]["detections_coco"] == "detections_coco.json"
    path = os.path.join(output, "detections_coco.json")
    coco = COCO(path)
    assert [(c["id"], c["name"]) for c in coco.dataset["categories"]] == [(1, "chair"), (2, "table"), (3, "plant")]
    assert [(im["id"], im["file_name"], im["height"], im["width"]) for im in coco.dataset["images"]] == [
        (1, "rgb/000.png", 48, 64), (2, "rgb/001.png", 48, 64), (3, "rgb/002.png", 50, 70)]
    results = load_json(os.path.join(output, "detections.json"))
    annotations = coco.dataset["annotations"]
    assert len(annotations) == len(results) == 9 == summary["detections"]
    assert [a["id"] for a in annotations] == list(range(1, 10))
    for a, r in zip(annotations, results):  # the same detections as the results list, in the same order
        assert (a["image_id"], a["category_id"], a["bbox"], a["score"]) == (
            r["image_id"], r["category_id"], r["bbox"], r["score"])
        assert a["iscrowd"] == 0
    assert [a["bbox"] for a in annotations[:3]] == [[20, 10, 15, 10], [2, 3, 10, 27], [40, 25, 20, 20]]
    assert [a["category_id"] for a in annotations[:3]] == [1, 2, 3] and annotations[2]["score"] == 0.6
    stub = StubDetector()
    if masks:
        for a in annotations:
            image = coco.imgs[a["image_id"]]
            k = a["category_id"] - 1
            truth = stub.mask(k, image["height"], image["width"])
            decoded = mask_util.decode(a["segmentation"])
            assert decoded.shape == truth.shape and np.array_equal(decoded.astype(bool), truth)
            assert a["area"] == truth.sum() == [150, 120, 100][k]
            assert np.array_equal(coco.annToMask(a).astype(bool), truth)
        assert all(isinstance(a["segmentation"]["counts"], str) for a in load_json(path)["annotations"])
        assert _evaluate(coco, annotations, "segm") == pytest.approx(1.0)
    else:
        assert all("segmentation" not in a for a in annotations)
        assert [a["area"] for a in annotations[:3]] == [150, 270, 400]  # the boxes' areas
    # the file's own detections, as results on the file as ground truth: every one matched exactly
    # (COCOeval marks the ground truth's annotations, so after the checks above)
    assert _evaluate(coco, annotations, "bbox") == pytest.approx(1.0)


def test_coco_detections_of_a_frame_without_detections():
    coco = CocoDetections(["a", "b"])
    empty = Instances((10, 20))
    empty.pred_boxes = Boxes(torch.zeros(0, 4))
    empty.scores = torch.zeros(0)
    empty.pred_classes = torch.zeros(0, dtype=torch.long)
    empty.pred_masks = torch.zeros(0, 10, 20, dtype=torch.bool)
    coco.add(7, "x.png", 10, 20, empty)
    assert coco.as_dict()["images"] == [{"id": 7, "file_name": "x.png", "height": 10, "width": 20}]
    assert coco.as_dict()["annotations"] == []
    assert coco.as_dict()["categories"] == [{"id": 1, "name": "a"}, {"id": 2, "name": "b"}]


def test_run_stream_overlays_are_drawn_by_the_visualizer(tmp_path, monkeypatch):
    from detectron2.utils.visualizer import Visualizer

    calls = []
    draw = Visualizer.draw_instance_predictions

    def spy(self, predictions):
        calls.append({"classes": predictions.pred_classes.tolist(), "scores": predictions.scores.tolist(),
                      "masks": predictions.has("pred_masks"), "names": list(self.metadata.thing_classes),
                      "size": (self.output.height, self.output.width), "scale": self.output.scale})
        return draw(self, predictions)

    monkeypatch.setattr(Visualizer, "draw_instance_predictions", spy)
    output = str(tmp_path / "run")
    summary = run_stream(StubDetector(masks=True), _stream([(48, 64)] * 3), output, progress=False)
    # one call a frame (the overlay file and the video panel are one picture), with the detections above 0.3
    assert len(calls) == 3
    for call in calls:
        assert call["classes"] == [0, 2] and call["scores"] == pytest.approx([0.9, 0.6]) and call["masks"]
        assert call["names"] == CLASSES
        assert call["size"] == (48, 64) and call["scale"] == 10  # enlarged to a 480-pixel short side
    assert sorted(os.listdir(os.path.join(output, "overlays"))) == ["000000.jpg", "000001.jpg", "000002.jpg"]
    from PIL import Image

    overlay = np.asarray(Image.open(os.path.join(output, "overlays", "000000.jpg")))
    assert overlay.shape == (480, 640, 3)
    inside = overlay[120:180, 220:330].reshape(-1, 3).astype(float)  # the chair's mask (rows 10-19, columns 20-34)
    tint = 0.8 * np.array([230, 25, 75]) + 0.2 * 90  # class 0's palette colour at alpha 0.8 over the grey
    assert np.abs(np.median(inside, axis=0) - tint).max() <= 6
    assert summary["written"]["video"] in ("run.mp4", "run.gif")
