"""EmbodiedPredictor called from several threads (a ROS node's callbacks): calls are serialised by the predictor's
lock, streams stay independent, and every detection and memory is what the same calls made one after another give."""
import os
import threading

import numpy as np
import pytest
import torch

from detic_memory import EmbodiedPredictor
from detic_memory.config import load_config
from detic_memory.geometry import pose_from_xyz_theta

from helpers import REPO

CONFIG = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])
THREADS, STREAMS_PER_THREAD, FRAMES = 4, 2, 3


def predictor():
    cfg = load_config(CONFIG, ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                               "MODEL.MEMORY.SCORE_THRESH", "0.0", "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST",
                               "64", "MODEL.MEMORY.PROJ_INIT", "xavier"])
    torch.manual_seed(0)
    return EmbodiedPredictor(cfg)


def frame(stream, index):
    rng = np.random.default_rng(100 * stream + index)
    depth = rng.uniform(1.0, 3.0, (48, 64)).astype(np.float32)
    pose = pose_from_xyz_theta(0.3 * stream, 0.0, 1.25, 0.4 * index).numpy()
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), depth, K, pose


def calls_of(thread):
    """The thread's calls: its streams' frames interleaved, each stream's in order."""
    streams = [thread * STREAMS_PER_THREAD + s for s in range(STREAMS_PER_THREAD)]
    return [(s, k) for k in range(FRAMES) for s in streams]


def outputs(instances):
    return {k: v.clone() for k, v in [("boxes", instances.pred_boxes.tensor), ("scores", instances.scores),
                                       ("classes", instances.pred_classes), ("z", instances.pred_embeddings)]}


def memories(p):
    return {sid: {k: v.clone() for k, v in p.memory_store.get(sid).state_dict().items() if torch.is_tensor(v)}
            for sid in p.memory_store.stream_ids}


@pytest.mark.slow
def test_four_threads_two_streams_each_equal_the_same_calls_one_after_another():
    threaded, results, errors = predictor(), {}, []
    start = threading.Barrier(THREADS)

    def work(thread):
        try:
            start.wait()
            for s, k in calls_of(thread):
                results[(s, k)] = outputs(threaded(*frame(s, k), stream_id=f"robot{s}"))
        except Exception as e:  # reported by the main thread
            errors.append(e)

    workers = [threading.Thread(target=work, args=(t,)) for t in range(THREADS)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert not errors, errors
    sequential = predictor()
    expected = {}
    for thread in range(THREADS):
        for s, k in calls_of(thread):
            expected[(s, k)] = outputs(sequential(*frame(s, k), stream_id=f"robot{s}"))
    assert sorted(results) == sorted(expected) and len(results) == THREADS * STREAMS_PER_THREAD * FRAMES
    for key in expected:
        for name in expected[key]:
            assert torch.equal(results[key][name], expected[key][name]), (key, name)
    assert any(len(v["boxes"]) for v in expected.values())
    got, want = memories(threaded), memories(sequential)
    assert sorted(got) == sorted(want) == sorted(f"robot{s}" for s in range(THREADS * STREAMS_PER_THREAD))
    for sid in want:
        assert want[sid]["features"].numel() > 0
        for name in want[sid]:
            assert torch.equal(got[sid][name], want[sid][name]), (sid, name)
