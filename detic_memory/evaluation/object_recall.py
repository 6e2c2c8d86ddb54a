"""The paper's object-recall task (Section VI, Table 4): which classes did the robot encounter in each episode, and
can it show one correct box of each?

Rules (the paper's, with the counting it leaves implicit made explicit):

- The stream is cut into episodes of ``episode_length`` (100) consecutive images.
- A class is **encountered** in an episode when a detection of that class scoring above ``score_thresh`` (0.3)
  appears in ``consecutive`` (5) consecutive images, detections of consecutive images being associated when they
  have the same class and an IoU of at least ``link_iou`` (0.6). Otherwise the class is *missing*.
- For each encountered class the robot returns one box: its highest-scoring detection of that class in the episode.
  The box is **correct** when it overlaps a ground-truth object of that class in its image with IoU >= ``box_iou``
  (0.5).
- A class is **present** in an episode when a ground-truth object of it is in any of its images.

Per episode, over the vocabulary of ``num_classes`` classes:

- true positive: encountered with a correct box (it is then present);
- false positive: encountered, box not correct (a class not present, or a wrong box);
- false negative: present, not a true positive;
- true negative: neither present nor encountered.

precision = TP / (TP + FP), recall = TP / (TP + FN), accuracy = (TP + TN) / num_classes. The overall figures sum the
counts over episodes (``None`` where a denominator is 0). A class encountered with a wrong box while present is
both a false positive and a false negative, and one wrong decision for the accuracy.
"""
import itertools
from typing import Dict, Iterable, List, Optional, Sequence

import numpy as np

__all__ = ["box_iou", "encountered_classes", "object_recall"]


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of XYXY boxes, (N, 4) x (M, 4) -> (N, M)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(axis=2)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(axis=1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _frame_arrays(frame: Dict, prefix: str = ""):
    boxes = np.asarray(frame.get(prefix + "boxes", np.zeros((0, 4))), dtype=np.float64).reshape(-1, 4)
    classes = np.asarray(frame.get(prefix + "classes", np.zeros(0)), dtype=np.int64).reshape(-1)
    if len(boxes) != len(classes):
        raise ValueError(f"{len(boxes)} {prefix}boxes but {len(classes)} {prefix}classes in one frame")
    return boxes, classes


def _detections(frame: Dict):
    boxes, classes = _frame_arrays(frame)
    scores = np.asarray(frame.get("scores", np.zeros(0)), dtype=np.float64).reshape(-1)
    if len(scores) != len(boxes):
        raise ValueError(f"{len(boxes)} boxes but {len(scores)} scores in one frame")
    return boxes, scores, classes


def encountered_classes(frames: Sequence[Dict], score_thresh: float = 0.3, consecutive: int = 5,
                        link_iou: float = 0.6) -> set:
    """The classes of the detections (``boxes``, ``scores``, ``classes`` per frame, in order) that form a chain of
    ``consecutive`` frames: each link the same class, IoU >= ``link_iou``, every score > ``score_thresh``."""
    found = set()
    prev_boxes, prev_classes, prev_run = np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    for frame in frames:
        boxes, scores, classes = _detections(frame)
        keep = scores > score_thresh
        boxes, classes = boxes[keep], classes[keep]
        # the longest chain each detection ends: 1 + the longest chain of a linked detection of the previous frame
        linked = (box_iou(prev_boxes, boxes) >= link_iou) & (prev_classes[:, None] == classes[None, :])
        run = 1 + np.where(linked, prev_run[:, None], 0).max(axis=0, initial=0)
        found.update(int(c) for c in classes[run >= consecutive])
        prev_boxes, prev_classes, prev_run = boxes, classes, run
    return found


def _ratio(num: int, den: int) -> Optional[float]:
    return num / den if den > 0 else None


def _scores(tp: int, fp: int, fn: int, tn: int, decisions: int) -> Dict:
    """``decisions``: classes x episodes (a class encountered with a wrong box while present is both a false
    positive and a false negative, but one wrong decision)."""
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn, "precision": _ratio(tp, tp + fp), "recall": _ratio(tp, tp + fn),
            "accuracy": _ratio(tp + tn, decisions)}


def object_recall(frames: Iterable[Dict], num_classes: int, episode_length: int = 100, score_thresh: float = 0.3,
                  consecutive: int = 5, link_iou: float = 0.6, box_iou_thresh: float = 0.5) -> Dict:
    """The object-recall task over a stream.

    Args:
        frames: one dict per image, in stream order (a sequence, or an iterable read one episode at a time): ``boxes`` (N x 4 XYXY), ``scores`` (N,), ``classes`` (N,
            0-based) of the detections; ``gt_boxes`` (M x 4), ``gt_classes`` (M,) of the ground truth.
        num_classes: the vocabulary's size (for the true negatives).

    Returns ``{"overall": {...}, "episodes": [{...}, ...], "rules": {...}}``; each with tp, fp, fn, tn, precision,
    recall, accuracy, and per episode its first frame and its present / encountered / correct classes.
    """
    if episode_length < 1:
        raise ValueError(f"episode_length must be >= 1, got {episode_length}")
    episodes: List[Dict] = []
    totals = np.zeros(4, dtype=np.int64)
    frames, start = iter(frames), 0
    while True:
        chunk = list(itertools.islice(frames, episode_length))  # one episode at a time: frames may be streamed
        if not chunk:
            break
        present = set()
        best: Dict[int, tuple] = {}  # class -> (score, frame in chunk, box)
        for f, frame in enumerate(chunk):
            _, gt_classes = _frame_arrays(frame, "gt_")
            present.update(int(c) for c in gt_classes)
            boxes, scores, classes = _detections(frame)
            for c in np.unique(classes):  # the frame's best detection of each class it has
                i = int(np.flatnonzero(classes == c)[np.argmax(scores[classes == c])])
                if int(c) not in best or scores[i] > best[int(c)][0]:
                    best[int(c)] = (float(scores[i]), f, boxes[i])
        encountered = encountered_classes(chunk, score_thresh, consecutive, link_iou)
        correct = set()
        for c in encountered:
            _, f, box = best[c]
            gt_boxes, gt_classes = _frame_arrays(chunk[f], "gt_")
            if (box_iou(box[None], gt_boxes[gt_classes == c]) >= box_iou_thresh).any():
                correct.add(c)
        tp = len(correct)
        fp = len(encountered) - tp
        fn = len(present - correct)
        tn = num_classes - len(present | encountered)
        counts = np.array([tp, fp, fn, tn])
        totals += counts
        episodes.append({"first_frame": start, "frames": len(chunk), "present": sorted(present),
                         "encountered": sorted(encountered), "correct": sorted(correct), **_scores(*counts.tolist(), num_classes)})
        start += len(chunk)
    return {"overall": {"episodes": len(episodes),
                        **_scores(*totals.tolist(), num_classes * len(episodes))}, "episodes": episodes,
            "rules": {"episode_length": episode_length, "score_thresh": score_thresh, "consecutive": consecutive,
                      "link_iou": link_iou, "box_iou": box_iou_thresh, "num_classes": num_classes}}
