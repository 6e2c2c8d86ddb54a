"""detection_headroom against a hand-made walk."""
import pytest

from embodied_bench.headroom import detection_headroom

A, B = [0.0, 0.0, 10.0, 10.0], [20.0, 20.0, 30.0, 30.0]


def frame(walk, gt, dets):
    """gt: [(id, class, box)]; dets: [(box, score, class)]."""
    return {"walk": walk, "gt_ids": [g[0] for g in gt], "gt_classes": [g[1] for g in gt],
            "gt_boxes": [g[2] for g in gt], "boxes": [d[0] for d in dets], "scores": [d[1] for d in dets],
            "classes": [d[2] for d in dets]}


def test_objects_are_followed_through_the_walk():
    frames = [
        # object 1 found (first time); object 2 detected with the wrong class: not found, never seen
        frame("s", [(1, 0, A), (2, 1, B)], [(A, 0.9, 0), (B, 0.9, 0)]),
        # object 1 at exactly tau_s (not > 0.3): missed, but found before -> recoverable; object 2 found at IoU
        # 90 / 110 = 0.82 with its class -> found, first time
        frame("s", [(1, 0, A), (2, 1, B)], [(A, 0.3, 0), ([21.0, 20.0, 31.0, 30.0], 0.5, 1)]),
        # another walk: its object 1 is another object, never found before there
        frame("t", [(1, 0, A)], []),
        # back in walk s: object 1 found again (seen before); object 2 missed (IoU 25 / 175 < 0.5) -> recoverable
        frame("s", [(1, 0, A), (2, 1, B)], [(A, 0.8, 0), ([25.0, 25.0, 35.0, 35.0], 0.9, 1)]),
        # a frame without objects counts nothing
        frame("s", [], [(A, 0.9, 0)]),
    ]
    h = detection_headroom(frames, score_thresh=0.3, iou_thresh=0.5)
    assert h["counts"] == {"found_seen_before": 1, "found_first_time": 2, "recoverable": 2, "never_seen": 2}
    assert h["objects"] == 7
    assert h["fractions"]["recoverable"] == pytest.approx(2 / 7)


def test_the_thresholds_are_the_arguments():
    frames = [frame("s", [(1, 0, A)], [(A, 0.9, 0)]), frame("s", [(1, 0, A)], [([0.0, 0.0, 10.0, 5.0], 0.9, 0)])]
    # the second detection has IoU 0.5 exactly: found at iou_thresh 0.5, missed at 0.6
    assert detection_headroom(frames, 0.3, 0.5)["counts"]["found_seen_before"] == 1
    assert detection_headroom(frames, 0.3, 0.6)["counts"]["recoverable"] == 1
    assert detection_headroom(frames, 0.95, 0.5)["counts"]["never_seen"] == 2
