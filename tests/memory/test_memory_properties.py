"""Property-based: whatever the depth, pose, features and scores, no NaN/inf ever enters the memories."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from detic_memory.geometry import quaternion_xyzw_to_matrix, valid_depth_mask
from detic_memory.memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory, ObjectObservations

SPECIAL = [0.0, -1.0, float("nan"), float("inf"), float("-inf"), 1e6]
floats_or_special = st.one_of(st.floats(0.01, 20.0), st.sampled_from(SPECIAL))
feature_value = st.one_of(st.floats(-5.0, 5.0), st.sampled_from([float("nan"), float("inf")]))


@st.composite
def frame(draw):
    H, W = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    fx, fy = draw(st.floats(1.0, 500.0)), draw(st.floats(1.0, 500.0))
    K = torch.tensor([[fx, 0.0, draw(st.floats(-1.0, W))], [0.0, fy, draw(st.floats(-1.0, H))], [0.0, 0.0, 1.0]])
    q = draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: sum(a * a for a in v) > 0.1))
    T = torch.eye(4)
    T[:3, :3] = quaternion_xyzw_to_matrix(torch.tensor(q))
    T[:3, 3] = torch.tensor(draw(st.lists(st.one_of(st.floats(-1e3, 1e3), st.just(float("nan"))), min_size=3, max_size=3)))
    depth = torch.tensor(draw(st.lists(floats_or_special, min_size=H * W, max_size=H * W))).view(H, W)
    N = draw(st.integers(0, 3))
    feats = torch.tensor(draw(st.lists(feature_value, min_size=N * 4, max_size=N * 4))).view(N, 4)
    scores = torch.tensor(draw(st.lists(st.one_of(st.floats(0.0, 1.0), st.just(float("nan"))), min_size=N, max_size=N)))
    use_boxes = draw(st.booleans())
    if use_boxes:
        boxes = torch.tensor(draw(st.lists(st.floats(-2.0, 8.0), min_size=N * 4, max_size=N * 4))).view(N, 4)
        o = ObjectObservations(feats, scores.view(N), boxes=boxes)
    else:
        masks = torch.tensor(draw(st.lists(st.booleans(), min_size=N * H * W, max_size=N * H * W))).view(N, H, W)
        o = ObjectObservations(feats, scores.view(N), masks=masks)
    pix = torch.tensor(draw(st.lists(feature_value, min_size=3 * H * W, max_size=3 * H * W))).view(1, 3, H, W)
    return depth, K, T, o, pix


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(st.lists(frame(), min_size=1, max_size=3))
def test_no_nan_enters_memory(frames):
    imp = ImplicitObjectMemory(feature_dim=4, max_depth=10.0)
    exp = ExplicitObjectMemory(torch.eye(4)[:3], max_depth=10.0)
    pixm = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4, max_depth=10.0)
    states = [imp.init_state(), exp.init_state(), pixm.init_state()]
    any_valid = False
    for depth, K, T, o, pix in frames:
        args = (depth[None], K[None], T[None])
        any_valid |= bool(valid_depth_mask(depth, 10.0).any()) and bool(torch.isfinite(T).all())
        imp.write([states[0]], *args, [o])
        exp.write([states[1]], *args, [o])
        with torch.no_grad():
            pixm.write([states[2]], *args, pix)
        for s in states:
            assert torch.isfinite(s.features).all()
            assert (s.counts[: s.num_cells] >= 1).all()
        assert torch.isfinite(states[1].aux["norm"]).all()
        H, W = depth.shape
        with torch.no_grad():
            for mem, s in zip((imp, exp, pixm), states):
                for z in mem.read([s], *args, [(H, W), (1, 1)]):
                    assert torch.isfinite(z).all()
    if not any_valid:
        assert all(s.num_cells == 0 for s in states)
