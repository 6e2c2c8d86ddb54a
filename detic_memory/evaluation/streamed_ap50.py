"""AP50 of a stream accumulated image by image, for runs too long to hold: :class:`StreamedAP50` takes one image's
detections and ground truth at a time (:meth:`~StreamedAP50.add`) and keeps, per detection, only its score and
whether it matched; :meth:`~StreamedAP50.ap50` is then what pycocotools' ``COCOeval`` gives for the same images in
the same order (the ``bbox`` evaluation at IoU 0.5, area ``all``, 100 detections an image, as
:func:`~detic_memory.evaluation.embodied_ap50.evaluate_ap50` runs it), to the last bit.

COCOeval's rules, followed step for step: per image and class the detections sorted by score (a stable sort, the
first 100 kept), the ground truth's IoU with them computed from XYWH boxes as pycocotools computes it, each detection
in turn matched to the unmatched ground truth of highest IoU at least 0.5 (of equal IoUs the last); over the images,
in order, the detections of a class sorted by score (stable), precision made non-increasing, read at the 101 recall
thresholds 0, 0.01, ..., 1; a class without ground truth left out of the mean.
"""
import math
from typing import Dict, List, Optional

import numpy as np

__all__ = ["StreamedAP50"]

_RECALL_THRESHOLDS = np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True)  # COCOeval's
_MAX_DETECTIONS = 100
_IOU = 0.5


def _coco_iou(dt: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(D, G) IoU of XYWH boxes as pycocotools' ``bbIou`` computes it (float64, the same operations)."""
    if len(dt) == 0 or len(gt) == 0:
        return np.zeros((len(dt), len(gt)))
    d, g = dt[:, None, :], gt[None, :, :]
    w = np.minimum(d[..., 2] + d[..., 0], g[..., 2] + g[..., 0]) - np.maximum(d[..., 0], g[..., 0])
    h = np.minimum(d[..., 3] + d[..., 1], g[..., 3] + g[..., 1]) - np.maximum(d[..., 1], g[..., 1])
    inter = w * h
    union = d[..., 2] * d[..., 3] + g[..., 2] * g[..., 3] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = inter / union
    return np.where((w > 0) & (h > 0), iou, 0.0)


class StreamedAP50:
    """AP50 over ``num_classes`` classes, one image at a time (see the module's documentation). Memory: a score and
    a flag per detection kept (at most 100 an image and class), and a count per class."""

    def __init__(self, num_classes: int):
        self.num_classes = int(num_classes)
        self._scores: List[List[np.ndarray]] = [[] for _ in range(self.num_classes)]
        self._matched: List[List[np.ndarray]] = [[] for _ in range(self.num_classes)]
        self._ground_truth = np.zeros(self.num_classes, dtype=np.int64)
        self.images = 0

    def add(self, boxes, scores, classes, gt_boxes, gt_classes) -> None:
        """One image: its detections (XYXY ``boxes`` N x 4, ``scores`` N, ``classes`` N, 0-based) and ground truth
        (XYXY ``gt_boxes`` M x 4, ``gt_classes`` M)."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        classes = np.asarray(classes, dtype=np.int64).reshape(-1)
        gt_boxes = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
        gt_classes = np.asarray(gt_classes, dtype=np.int64).reshape(-1)
        # XYWH as the evaluator is given them: w = x1 - x0
        dt_xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1)
        gt_xywh = np.concatenate([gt_boxes[:, :2], gt_boxes[:, 2:] - gt_boxes[:, :2]], axis=1)
        self.images += 1
        for c in np.union1d(np.unique(classes), np.unique(gt_classes)):
            c = int(c)
            if not 0 <= c < self.num_classes:
                continue
            gt = gt_xywh[gt_classes == c]
            self._ground_truth[c] += len(gt)
            mine = np.flatnonzero(classes == c)
            if len(mine) == 0:
                continue
            order = mine[np.argsort(-scores[mine], kind="mergesort")][:_MAX_DETECTIONS]
            iou = _coco_iou(dt_xywh[order], gt)
            taken = np.zeros(len(gt), dtype=bool)
            matched = np.zeros(len(order), dtype=bool)
            for d in range(len(order)):  # greedy, in score order: one image's detections of one class
                best, m = min(_IOU, 1 - 1e-10), -1
                for g in range(len(gt)):
                    if taken[g] or iou[d, g] < best:
                        continue
                    best, m = iou[d, g], g
                if m >= 0:
                    taken[m], matched[d] = True, True
            self._scores[c].append(scores[order])
            self._matched[c].append(matched)

    def _precision(self) -> np.ndarray:
        """(101 recall thresholds, classes) interpolated precision; -1 in the column of a class without ground
        truth (COCOeval's ``eval["precision"]`` at IoU 0.5, area all, 100 detections)."""
        table = np.full((len(_RECALL_THRESHOLDS), self.num_classes), -1.0)
        for c in range(self.num_classes):
            positives = int(self._ground_truth[c])
            if positives == 0:
                continue
            scores = np.concatenate(self._scores[c]) if self._scores[c] else np.zeros(0)
            matched = np.concatenate(self._matched[c]) if self._matched[c] else np.zeros(0, dtype=bool)
            order = np.argsort(-scores, kind="mergesort")
            tp = np.cumsum(matched[order]).astype(float)
            fp = np.cumsum(~matched[order]).astype(float)
            recall = tp / positives
            precision = (tp / (fp + tp + np.spacing(1))).tolist()
            for i in range(len(precision) - 1, 0, -1):  # made non-increasing
                if precision[i] > precision[i - 1]:
                    precision[i - 1] = precision[i]
            at = np.searchsorted(recall, _RECALL_THRESHOLDS, side="left")
            q = np.zeros(len(_RECALL_THRESHOLDS))
            valid = at < len(precision)
            if valid.any():
                q[valid] = np.asarray(precision, dtype=float)[at[valid]]
            table[:, c] = q
        return table

    def per_class(self) -> List[float]:
        """AP50 (percent) of each class, nan for a class without ground truth."""
        table = self._precision()
        valid = table > -1
        return [100.0 * float(np.mean(table[valid[:, c], c])) if valid[:, c].any() else math.nan
                for c in range(self.num_classes)]

    def ap50(self) -> Optional[float]:
        """AP50 (percent) over the classes with ground truth (the mean of their precision table, in COCOeval's
        order); None when no class has any."""
        table = self._precision()
        valid = table > -1
        return 100.0 * float(np.mean(table[valid])) if valid.any() else None

    def summary(self) -> Dict:
        return {"AP50": self.ap50(), "images": self.images,
                "detections": int(sum(len(s) for scores in self._scores for s in scores))}
