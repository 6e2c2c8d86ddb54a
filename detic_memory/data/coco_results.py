"""A run's detections as a full COCO file (``images``, ``categories``, ``annotations``), which
``pycocotools.coco.COCO`` loads and COCO tools (``COCO.loadRes``, ``COCOeval``, dataset viewers) read.

Each frame is one image (its ``id`` given by the caller); each detection one annotation with its ``score``, its
``bbox`` (XYWH, pixels), ``iscrowd`` 0 and, when the instances have ``pred_masks``, its mask as a COCO RLE
``segmentation`` (:func:`~detic_memory.data.format.encode_mask`); ``area`` is then the mask's pixel count, else the
box's area. Category ids are class index + 1.
"""
from typing import Dict, List, Sequence

import numpy as np

from ..io import atomic_write_json
from .format import encode_mask

__all__ = ["CocoDetections"]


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
        self.images.append({"id": int(image_id), "file_name": file_name, "height": int(height), "width": int(width)})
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
        first = len(self.annotations) + 1
        for k, (box, score, cls) in enumerate(zip(xywh, scores, classes)):
            annotation = {"id": first + k, "image_id": int(image_id), "category_id": int(cls) + 1,
                          "bbox": [round(float(v), 2) for v in box], "area": round(float(areas[k]), 2), "iscrowd": 0,
                          "score": round(float(score), 5)}
            if segmentations is not None:
                annotation["segmentation"] = segmentations[k]
            self.annotations.append(annotation)

    def as_dict(self) -> Dict:
        return {"info": {"description": self.description},
                "images": list(self.images),
                "categories": [{"id": k + 1, "name": name} for k, name in enumerate(self.names)],
                "annotations": list(self.annotations)}

    def write(self, path: str) -> None:
        """The COCO file at ``path``, written atomically."""
        atomic_write_json(path, self.as_dict())

