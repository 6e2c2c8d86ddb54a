"""Property-based: EmbodiedPredictor (and through it the embodied model's forward) under hostile robot frames.

Every call either returns finite detections or raises ValueError / KeyError / TypeError naming the input at
fault; no stream's memory ever holds NaN or inf; with MODEL.MEMORY.ON_FULL 'error', a frame that would overflow
MODEL.MEMORY.MAX_CELLS raises MemoryCapacityError and leaves that stream's memory exactly as it was.
"""
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from detic_memory import EmbodiedPredictor
from detic_memory.memory import MemoryCapacityError

from helpers import predictor_cfg

INPUT_NAMES = ("rgb", "depth", "intrinsics", "pose", "image", "stream")
SPECIAL_DEPTH = [0.0, -1.0, -1e9, float("nan"), float("inf"), float("-inf"), 1e30, 1e-30]
_PREDICTOR = {}


def predictor(max_cells=4_000_000, on_full="evict"):
    if (max_cells, on_full) not in _PREDICTOR:
        torch.manual_seed(0)
        _PREDICTOR[max_cells, on_full] = EmbodiedPredictor(predictor_cfg(max_cells, on_full))
    return _PREDICTOR[max_cells, on_full]


def rotation(draw):
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@st.composite
def hostile_frame(draw):
    kind = draw(st.sampled_from(["tiny", "small", "large"]))
    if kind == "tiny":
        H, W = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    elif kind == "small":
        H, W = draw(st.integers(5, 64)), draw(st.integers(5, 64))
    else:
        H, W = draw(st.integers(1, 1500)), draw(st.integers(1, 2000))
    rgb = np.full((H, W, 3), draw(st.integers(0, 255)), dtype=np.uint8)
    depth_kind = draw(st.sampled_from(["normal", "special", "all_invalid", "mixed"]))
    if depth_kind == "normal":
        depth = np.full((H, W), draw(st.floats(0.05, 12.0)), dtype=np.float32)
        depth[: H // 2] = draw(st.floats(0.05, 12.0))
    elif depth_kind == "special":
        depth = np.full((H, W), draw(st.sampled_from(SPECIAL_DEPTH)), dtype=np.float32)
    elif depth_kind == "all_invalid":
        depth = np.full((H, W), draw(st.sampled_from([0.0, float("nan"), -3.0, float("inf")])), dtype=np.float32)
    else:
        values = np.array(SPECIAL_DEPTH + [1.0, 2.5, 7.0], dtype=np.float32)
        depth = values[np.random.default_rng(draw(st.integers(0, 2 ** 16))).integers(0, len(values), (H, W))]
    K_kind = draw(st.sampled_from(["good", "good", "far_principal", "degenerate", "nan", "not_pinhole", "shape"]))
    f = draw(st.floats(0.5, 5000.0))
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    if K_kind == "far_principal":
        K[0, 2], K[1, 2] = draw(st.floats(-1e5, 1e5)), draw(st.floats(-1e5, 1e5))
    elif K_kind == "degenerate":
        K[0, 0] = draw(st.sampled_from([0.0, -f, 1e-30]))
    elif K_kind == "nan":
        K[draw(st.integers(0, 2)), draw(st.integers(0, 2))] = draw(st.sampled_from([float("nan"), float("inf")]))
    elif K_kind == "not_pinhole":
        K[2] = [0.1, 0.0, 1.0]
    elif K_kind == "shape":
        K = K[:2]
    pose_kind = draw(st.sampled_from(["rigid", "rigid", "far", "scaled", "reflected", "nan", "bad_last_row"]))
    pose = np.eye(4)
    pose[:3, :3] = rotation(draw)
    pose[:3, 3] = draw(st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3))
    if pose_kind == "far":
        pose[:3, 3] = draw(st.lists(st.floats(-1e5, 1e5), min_size=3, max_size=3))
    elif pose_kind == "scaled":
        pose[:3, :3] *= draw(st.sampled_from([0.0, 0.5, 2.0]))
    elif pose_kind == "reflected":
        pose[:3, 0] *= -1
    elif pose_kind == "nan":
        pose[draw(st.integers(0, 2)), 3] = float("nan")
    elif pose_kind == "bad_last_row":
        pose[3, 0] = 1.0
    stream = draw(st.sampled_from(["kitchen", "hall", "lab", 7]))
    event(f"image {kind}, depth {depth_kind}, K {K_kind}, pose {pose_kind}")
    return rgb, depth, K, pose, stream


def assert_memories_finite(p):
    store = p.memory_store
    for sid in store.stream_ids:
        state = store.get(sid)
        assert torch.isfinite(state.features[: state.num_feature_rows]).all(), sid
        assert bool((state.counts[: state.num_cells] >= 0).all()), sid


def hostile_frame_gives_finite_detections_or_a_named_error(frame):
    rgb, depth, K, pose, stream = frame
    p = predictor()
    try:
        out = p(rgb, depth, K, pose, stream_id=stream)
    except (ValueError, KeyError, TypeError) as e:
        assert any(name in str(e) for name in INPUT_NAMES), str(e)
        event(f"-> {type(e).__name__}: {str(e).split(':')[0][:60]}")
    else:
        event(f"-> {len(out)} detections")
        assert out.image_size == rgb.shape[:2]
        assert torch.isfinite(out.pred_boxes.tensor).all() and torch.isfinite(out.scores).all()
        assert torch.isfinite(out.pred_embeddings).all()
    assert_memories_finite(p)


HOSTILE = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], derandomize=True)


@settings(max_examples=100, **HOSTILE)
@given(hostile_frame())
def test_hostile_frames_give_finite_detections_or_a_named_error(frame):
    hostile_frame_gives_finite_detections_or_a_named_error(frame)


@pytest.mark.slow  # with the 100 above, 2000 hostile frames in make test
@settings(max_examples=1900, **HOSTILE)
@given(hostile_frame())
def test_many_hostile_frames_give_finite_detections_or_a_named_error(frame):
    hostile_frame_gives_finite_detections_or_a_named_error(frame)


def test_a_frame_past_max_cells_raises_and_leaves_the_memory_as_it_was():
    p = predictor(max_cells=300, on_full="error")
    H, W = 48, 64
    K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 40.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    level = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.25], [0, 0, 0, 1.0]])  # looks along +x, z up
    rgb = np.full((H, W, 3), 90, dtype=np.uint8)
    near = np.full((H, W), 1.5, dtype=np.float32)
    p(rgb, near, K, level, stream_id="room")  # a small patch of floor: well under 300 cells
    state = p.memory_store.get("room")
    before = {k: v.clone() for k, v in state.state_dict().items() if torch.is_tensor(v)}
    far = np.repeat(np.linspace(0.5, 9.5, H, dtype=np.float32)[:, None], W, axis=1)  # rows from 0.5 m to 9.5 m
    far = far + np.linspace(0.0, 0.4, W, dtype=np.float32)[None]
    moved = level.copy()
    moved[:3, 3] = [30.0, 30.0, 1.25]
    with pytest.raises(MemoryCapacityError, match="max_cells=300"):
        p(rgb, far, K, moved, stream_id="room")
    after = p.memory_store.get("room").state_dict()
    for k, v in before.items():
        assert torch.equal(after[k], v), k
    assert not math.isnan(float(after["features"].sum()))
