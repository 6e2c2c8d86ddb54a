"""The paper's object-recall task (Table 4 rules), on streams built by hand."""
import numpy as np
import pytest

from detic_memory.evaluation.object_recall import box_iou, encountered_classes, object_recall

A = [10.0, 10.0, 50.0, 50.0]
FAR = [200.0, 200.0, 240.0, 240.0]


def frame(dets=(), gts=()):
    """dets: (class, score, box); gts: (class, box)."""
    return {"boxes": np.array([d[2] for d in dets]).reshape(-1, 4), "scores": np.array([d[1] for d in dets]),
            "classes": np.array([d[0] for d in dets], dtype=np.int64),
            "gt_boxes": np.array([g[1] for g in gts]).reshape(-1, 4),
            "gt_classes": np.array([g[0] for g in gts], dtype=np.int64)}


def shifted(box, dx):
    return [box[0] + dx, box[1], box[2] + dx, box[3]]


def test_box_iou_by_hand():
    # 40x40 boxes shifted by 10 px: overlap 30x40 = 1200, union 1600 + 1600 - 1200 = 2000
    assert box_iou(np.array([A]), np.array([shifted(A, 10)]))[0, 0] == pytest.approx(0.6)
    assert box_iou(np.array([A]), np.array([FAR]))[0, 0] == 0.0
    assert box_iou(np.zeros((0, 4)), np.array([A])).shape == (0, 1)


def test_encountered_needs_five_linked_frames_above_the_threshold():
    five = [frame([(0, 0.9, A)]) for _ in range(5)]
    assert encountered_classes(five) == {0}
    assert encountered_classes(five[:4]) == set()
    # a score of exactly 0.3 is not above it: the chain breaks there (2 + 2)
    broken = five[:2] + [frame([(0, 0.3, A)])] + five[:2]
    assert encountered_classes(broken) == set()
    # a gap frame with no detection breaks it too
    assert encountered_classes(five[:3] + [frame()] + five[:3]) == set()
    # IoU 0.6 between consecutive boxes links (10 px steps), 0.5 does not (13.33 px: overlap 26.67 x 40)
    drifting = [frame([(0, 0.9, shifted(A, 10 * k))]) for k in range(5)]
    assert encountered_classes(drifting) == {0}
    jumping = [frame([(0, 0.9, shifted(A, 40 / 3 * k))]) for k in range(5)]
    assert box_iou(np.array([A]), np.array([shifted(A, 40 / 3)]))[0, 0] == pytest.approx(0.5)
    assert encountered_classes(jumping) == set()
    # links need the same class: alternating classes on one box never chain
    alternating = [frame([(k % 2, 0.9, A)]) for k in range(6)]
    assert encountered_classes(alternating) == set()
    # two objects of one class: each chain counted on its own, a chain may hop between overlapping detections
    pair = [frame([(1, 0.9, A), (1, 0.9, FAR)]) for _ in range(5)]
    assert encountered_classes(pair) == {1}


def test_object_recall_counts_by_hand():
    n = 10
    frames = [frame() for _ in range(n)]
    for f in range(5):  # class 0: 5 frames on its ground truth -> encountered, correct box
        frames[f] = {"_d": [(0, 0.9, A)]}
    for f in range(5):  # class 3: 5 frames, no ground truth of it anywhere -> a false positive
        frames[f]["_d"].append((3, 0.5, FAR))
    for f in (0, 1, 2, 3, 5):  # class 1: never 5 in a row -> missing, though present -> a false negative
        frames[f].setdefault("_d", []).append((1, 0.8, shifted(A, 100)))
    for f in range(2, 7):  # class 2: five frames, but frames 3 -> 4 jump (IoU 0) -> missing; not present: true negative
        frames[f].setdefault("_d", []).append((2, 0.9, A if f < 4 else FAR))
    for f in range(n):
        frames[f] = frame(frames[f].get("_d", []), [(0, A), (1, shifted(A, 100))])
    result = object_recall(frames, num_classes=4, episode_length=n)
    ep = result["episodes"][0]
    assert ep["present"] == [0, 1] and ep["encountered"] == [0, 3] and ep["correct"] == [0]
    assert (ep["tp"], ep["fp"], ep["fn"], ep["tn"]) == (1, 1, 1, 1)
    assert (ep["precision"], ep["recall"], ep["accuracy"]) == (0.5, 0.5, 0.5)


def test_the_returned_box_is_the_highest_scoring_one_of_the_episode():
    frames = [frame([(0, 0.9, A)], [(0, A)]) for _ in range(5)]
    frames.append(frame([(0, 0.95, FAR)], [(0, A)]))  # a stronger detection of the class, off its object
    result = object_recall(frames, num_classes=2, episode_length=100)["overall"]
    # encountered but the returned box is wrong: one false positive and the present class a false negative; of the
    # two classes' decisions, class 1's (missing, not present) is right
    assert (result["tp"], result["fp"], result["fn"], result["tn"]) == (0, 1, 1, 1)
    assert result["precision"] == 0.0 and result["recall"] == 0.0 and result["accuracy"] == 0.5


def test_episodes_of_100_images_and_overall_sums():
    hit = [frame([(0, 0.9, A)], [(0, A)]) for _ in range(100)]
    miss = [frame([], [(1, A)]) for _ in range(100)]
    result = object_recall(hit + miss + hit[:7], num_classes=3)
    assert [e["first_frame"] for e in result["episodes"]] == [0, 100, 200]
    assert [e["frames"] for e in result["episodes"]] == [100, 100, 7]
    assert [(e["tp"], e["fp"], e["fn"], e["tn"]) for e in result["episodes"]] == [(1, 0, 0, 2), (0, 0, 1, 2),
                                                                                     (1, 0, 0, 2)]
    overall = result["overall"]
    assert (overall["tp"], overall["fp"], overall["fn"], overall["tn"]) == (2, 0, 1, 6)
    assert overall["precision"] == 1.0 and overall["recall"] == pytest.approx(2 / 3)
    assert overall["accuracy"] == pytest.approx(8 / 9)
    # an episode with nothing encountered has no precision
    assert result["episodes"][1]["precision"] is None


def test_malformed_frames_are_refused():
    bad = frame([(0, 0.9, A)])
    bad["scores"] = np.array([0.9, 0.8])
    with pytest.raises(ValueError, match="1 boxes but 2 scores"):
        object_recall([bad], num_classes=2)
    with pytest.raises(ValueError, match="episode_length must be >= 1"):
        object_recall([], num_classes=2, episode_length=0)
