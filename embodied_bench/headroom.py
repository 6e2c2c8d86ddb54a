"""What a memory written from the detector's own detections can at most recover, measured on a test walk.

A memory of detections holds only what the detector saw confidently before: an object it missed in every earlier
frame of the walk is not in it. For each ground-truth object of each frame, in walk order (the memory protocol's
order: a scene's episodes one after another under ``scene``, each episode alone under ``episode``):

- **found**: a detection of its class with score > ``score_thresh`` (tau_s, the memory's write threshold) and IoU
  >= ``iou_thresh`` with it; split into *found, seen before* (it was found in an earlier frame of the walk: memory
  can confirm it) and *found first time*;
- **recoverable**: not found in this frame, found in an earlier one: the misses a memory of detections can fix;
- **never seen**: not found in this frame nor in any earlier one: only a memory of something else (ground truth,
  as the oracle bound writes it) could help.

An object is identified by ``(walk, instance_id)``. Fractions are of all (frame, object) pairs. AP50 counts
detections at every score, so a "missed" object may still add to AP50 at a lower score: the fractions bound what
memory can add at the write threshold, they are not AP50.
"""
import itertools
from collections import OrderedDict
from typing import Any, Dict, Hashable, Iterable, List

import torch
from detectron2.data import DatasetCatalog
from detectron2.evaluation import DatasetEvaluator
from detectron2.structures import Boxes, BoxMode, pairwise_iou
from detectron2.utils import comm

__all__ = ["detection_headroom", "HeadroomEvaluator", "HEADROOM_KEYS"]

HEADROOM_KEYS = ("found_seen_before", "found_first_time", "recoverable", "never_seen")


def _found(gt_boxes: torch.Tensor, gt_classes: torch.Tensor, boxes: torch.Tensor, scores: torch.Tensor,
           classes: torch.Tensor, score_thresh: float, iou_thresh: float) -> torch.Tensor:
    """(G,) bool: ground-truth object g has a detection of its class above the score threshold at IoU >= thresh."""
    keep = scores > score_thresh
    if gt_boxes.numel() == 0 or not bool(keep.any()):
        return torch.zeros(len(gt_boxes), dtype=torch.bool)
    iou = pairwise_iou(Boxes(gt_boxes), Boxes(boxes[keep]))  # (G, N)
    same_class = gt_classes[:, None] == classes[keep][None, :]
    return ((iou >= iou_thresh) & same_class).any(dim=1)


def detection_headroom(frames: Iterable[Dict[str, Any]], score_thresh: float = 0.3,
                       iou_thresh: float = 0.5) -> Dict[str, Any]:
    """Counts and fractions of :data:`HEADROOM_KEYS` over ``frames``, given in walk order.

    Each frame: ``walk`` (hashable: the memory's stream under the protocol), ``gt_boxes`` (G, 4) XYXY,
    ``gt_classes`` (G,), ``gt_ids`` (G,) instance ids (unique within a walk), ``boxes`` (N, 4) XYXY, ``scores``
    (N,), ``classes`` (N,).
    """
    seen: set = set()
    counts = dict.fromkeys(HEADROOM_KEYS, 0)
    for f in frames:
        gt_ids = [(f["walk"], int(i)) for i in torch.as_tensor(f["gt_ids"]).tolist()]
        found = _found(torch.as_tensor(f["gt_boxes"], dtype=torch.float32).reshape(-1, 4),
                       torch.as_tensor(f["gt_classes"], dtype=torch.long),
                       torch.as_tensor(f["boxes"], dtype=torch.float32).reshape(-1, 4),
                       torch.as_tensor(f["scores"], dtype=torch.float32),
                       torch.as_tensor(f["classes"], dtype=torch.long), score_thresh, iou_thresh).tolist()
        before = [key in seen for key in gt_ids]
        for hit, was_seen in zip(found, before):
            key = ("found_seen_before" if was_seen else "found_first_time") if hit else (
                "recoverable" if was_seen else "never_seen")
            counts[key] += 1
        seen.update(key for key, hit in zip(gt_ids, found) if hit)
    total = sum(counts.values())
    return {"objects": total, "counts": counts,
            "fractions": {k: (v / total if total else None) for k, v in counts.items()},
            "score_thresh": float(score_thresh), "iou_thresh": float(iou_thresh)}


class HeadroomEvaluator(DatasetEvaluator):
    """:func:`detection_headroom` of a test walk (one process, or gathered to the main one), in the order the frames
    were processed. The dataset's annotations need ``instance_id`` (the synthetic splits have it). ``evaluate``
    returns the fractions in percent, Detectron2's way (``{"headroom": {key: percent}}``); :attr:`result` holds the
    whole :func:`detection_headroom` dict."""

    def __init__(self, dataset_name: str, protocol: str = "scene", score_thresh: float = 0.3,
                 iou_thresh: float = 0.5):
        if protocol not in ("scene", "episode"):
            raise ValueError(f"protocol={protocol!r}: the headroom is defined for 'scene' and 'episode' walks")
        self._protocol, self._score_thresh, self._iou_thresh = protocol, score_thresh, iou_thresh
        self._gt: "OrderedDict[Hashable, Dict]" = OrderedDict()
        for d in DatasetCatalog.get(dataset_name):
            anns = d.get("annotations", [])
            missing = [i for i, a in enumerate(anns) if "instance_id" not in a]
            if missing:
                raise ValueError(f"dataset {dataset_name!r}, image {d['image_id']!r}: annotations {missing[:5]} have "
                                 "no instance_id (needed to follow an object through the walk)")
            walk = d["scene_id"] if protocol == "scene" else (d["scene_id"], d["episode_id"])
            boxes = [BoxMode.convert(list(a["bbox"]), a["bbox_mode"], BoxMode.XYXY_ABS) for a in anns]
            self._gt[d["image_id"]] = {"walk": walk, "gt_boxes": boxes,
                                       "gt_classes": [a["category_id"] for a in anns],
                                       "gt_ids": [a["instance_id"] for a in anns]}
        self._records: List[Dict] = []
        self.result: Dict[str, Any] = {}

    def reset(self):
        self._records = []

    def process(self, inputs, outputs):
        for inp, out in zip(inputs, outputs):
            instances = out["instances"].to("cpu")
            self._records.append(dict(self._gt[inp["image_id"]], boxes=instances.pred_boxes.tensor,
                                      scores=instances.scores, classes=instances.pred_classes))

    def evaluate(self):
        comm.synchronize()
        records = list(itertools.chain(*comm.gather(self._records, dst=0)))
        if not comm.is_main_process():
            return {}
        self.result = detection_headroom(records, self._score_thresh, self._iou_thresh)
        # Detectron2's result format (task -> metric -> number): the fractions in percent; counts in self.result
        return {"headroom": {k: (100.0 * v if v is not None else float("nan"))
                             for k, v in self.result["fractions"].items()}}
