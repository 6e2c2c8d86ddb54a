"""A run's detections as a full COCO file (``images``, ``categories``, ``annotations``), which
``pycocotools.coco.COCO`` loads and COCO tools (``COCO.loadRes``, ``COCOeval``, dataset viewers) read.

Each frame is one image (its ``id`` given by the caller); each detection one annotation with its ``score``, its
``bbox`` (XYWH, pixels), ``iscrowd`` 0 and, when the instances have ``pred_masks``, its mask as a COCO RLE
``segmentation`` (:func:`~detic_memory.data.format.encode_mask`); ``area`` is then the mask's pixel count, else the
box's area. Category ids are class index + 1.
"""
import json
from typing import Callable, Dict, Iterable, List, Sequence, Tuple

import numpy as np

from ..io import atomic_write, atomic_write_json
from .format import encode_mask

__all__ = ["CocoDetections", "frame_records", "write_coco_file", "write_json_list"]


class CocoDetections:
    """Accumulates frames and their detections (:meth:`add`) into a COCO dataset (:meth:`as_dict`, :meth:`write`).

    ``names``: the class names, in class-index order (category ``k + 1`` is ``names[k]``)."""

    def __init__(self, names: Sequence[str], description: str = ""):
        self.names = list(names)
        self.description = description
        self.images: List[Dict] = []
        self.annotations: List[Dict] = []

    def add(self, image_id: int, file_name: str, height: int, width: int, instances) -> None:
        """One frame (``height`` x ``width`` pixels) and its detections (detectron2 ``Instances``: ``pred_boxes``
        XYXY, ``scores``, ``pred_classes``, and ``pred_masks`` where the model predicts masks)."""
        image, annotations = frame_records(image_id, file_name, height, width, instances, len(self.annotations) + 1)
        self.images.append(image)
        self.annotations += annotations

    def as_dict(self) -> Dict:
        return {"info": {"description": self.description},
                "images": list(self.images),
                "categories": [{"id": k + 1, "name": name} for k, name in enumerate(self.names)],
                "annotations": list(self.annotations)}

    def write(self, path: str) -> None:
        """The COCO file at ``path``, written atomically."""
        atomic_write_json(path, self.as_dict())


def frame_records(image_id: int, file_name: str, height: int, width: int, instances,
                  first_id: int) -> Tuple[Dict, List[Dict]]:
    """One frame's COCO image and its detections' annotations (ids from ``first_id``): what
    :meth:`CocoDetections.add` adds, for a writer that keeps them on disk (:func:`write_coco_file`)."""
    image = {"id": int(image_id), "file_name": file_name, "height": int(height), "width": int(width)}
    annotations = []
    instances = instances.to("cpu")
    boxes = instances.pred_boxes.tensor.numpy().astype(np.float64).reshape(-1, 4)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
    scores = instances.scores.numpy().astype(np.float64).reshape(-1)
    classes = instances.pred_classes.numpy().astype(np.int64).reshape(-1)
    areas, segmentations = xywh[:, 2] * xywh[:, 3], None
    if instances.has("pred_masks"):
        masks = instances.pred_masks.numpy()
        masks = masks if masks.dtype == bool else masks >= 0.5  # probabilities: the mask is where >= 0.5
        segmentations = [encode_mask(m) for m in masks]
        areas = masks.sum(axis=(1, 2))
    for k, (box, score, cls) in enumerate(zip(xywh, scores, classes)):
        annotation = {"id": first_id + k, "image_id": int(image_id), "category_id": int(cls) + 1,
                      "bbox": [round(float(v), 2) for v in box], "area": round(float(areas[k]), 2), "iscrowd": 0,
                      "score": round(float(score), 5)}
        if segmentations is not None:
            annotation["segmentation"] = segmentations[k]
        annotations.append(annotation)
    return image, annotations


def write_json_list(f, items: Iterable) -> None:
    """``items`` as a JSON list into the binary file ``f``, one item a line, never all in memory."""
    f.write(b"[")
    for k, item in enumerate(items):
        f.write((",\n" if k else "\n").encode() + json.dumps(item).encode())
    f.write(b"\n]")


def write_coco_file(path: str, names: Sequence[str], description: str, images: Callable[[], Iterable[Dict]],
                    annotations: Callable[[], Iterable[Dict]]) -> None:
    """The COCO file of :meth:`CocoDetections.write` from ``images()`` and ``annotations()``, iterables read once
    each and written as they come (a long run's records, read back from disk), atomically."""
    def write(f):
        f.write(b'{"info": ' + json.dumps({"description": description}).encode() + b', "images": ')
        write_json_list(f, images())
        categories = [{"id": k + 1, "name": name} for k, name in enumerate(names)]
        f.write(b', "categories": ' + json.dumps(categories).encode() + b', "annotations": ')
        write_json_list(f, annotations())
        f.write(b"}")

    atomic_write(path, write)

