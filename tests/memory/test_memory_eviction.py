"""Bounded memory: a write past MAX_CELLS evicts the cells seen least recently (ON_FULL 'evict', the default) or
raises MemoryCapacityError with the state unchanged (ON_FULL 'error'); last_seen and the frame counter through
every state operation and memory files.

The "strip camera" (as in test_memory_implicit_object.py): heading 0 (looks along +x, z up), a 2 x 4 image,
fx = fy = 10, cx = 1.5, cy = 0.5, depth 2.1 m; at world (0, y0, 1) its columns u = 0, 1, 2, 3 land in the cells
(10, j) with j = floor((y0 + 0.315 - 0.21 u) / 0.2): for y0 = 0.4 t, j = 2t + 1, 2t, 2t - 1, 2t - 2 (both rows of a
column share a cell). A frame's cells are inserted in key order, which is ascending j.
"""
import io

import numpy as np
import pytest
import torch
from detectron2.config import get_cfg

from detic_memory import EmbodiedPredictor, add_detic_memory_config
from detic_memory.config import check_memory_config
from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import (
    ExplicitObjectMemory,
    ImplicitObjectMemory,
    ImplicitPixelMemory,
    MemoryCapacityError,
    MemoryState,
    ObjectObservations,
)
from detic_memory.memory.grid import cell_keys
from detic_memory.modeling import build_memory

from helpers import predictor_cfg

K1 = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
D = 4


def keys(*cells):
    return cell_keys(torch.tensor(cells, dtype=torch.int64).reshape(-1, 2))


def strip(j):
    """Key of cell (10, j)."""
    return keys((10, j))


def used(st):
    """The state's used rows, in row order: cells (as (i, j) tuples), V, last_seen, and M per cell (None: no row)."""
    n = st.num_cells
    fi = st.feature_index[:n]
    return {
        "cells": [tuple(c) for c in st.cells().tolist()],
        "counts": st.counts[:n].tolist(),
        "last_seen": st.last_seen[:n].tolist(),
        "feature_index": fi.tolist(),
    }


def check_tables(st):
    """The invariants of a state's tables: within max_cells (capacity too), the sorted lookup table the sorted keys
    with their rows, each used feature row held by exactly one cell."""
    n, m = st.num_cells, st.num_feature_rows
    assert n <= st.max_cells and st.keys.shape[0] <= st.max_cells
    assert st.keys.shape == st.counts.shape == st.feature_index.shape == st.last_seen.shape
    assert torch.equal(st.sorted_keys, torch.sort(st.keys[:n]).values)
    assert torch.equal(st.keys[st.sorted_rows], st.sorted_keys)
    fi = st.feature_index[:n]
    held = fi[fi >= 0]
    assert held.numel() == m and torch.equal(torch.sort(held).values, torch.arange(m))
    assert (int(st.last_seen[:n].max()) if n else 0) <= st.frame


def canonical(st):
    """The state's content sorted by key (row numbers left out): keys, V, last_seen, M and aux of the cells holding a
    feature row, and the frame counter."""
    n = st.num_cells
    order = torch.argsort(st.keys[:n])
    fi = st.feature_index[:n][order]
    has = fi >= 0
    out = {"keys": st.keys[:n][order], "counts": st.counts[:n][order], "last_seen": st.last_seen[:n][order],
           "has_feature": has, "features": st.features[fi[has]], "frame": st.frame}
    out.update({"aux." + k: v[fi[has]] for k, v in st.aux.items()})
    return out


def assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if torch.is_tensor(a[k]):
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
        else:
            assert a[k] == b[k], k


def tensors(sd):
    return {k: v.clone() if torch.is_tensor(v) else v for k, v in sd.items()}


# ------------------------------------------------------------------------------------------------ by hand, state level
def four_frames(**kwargs):
    """MAX_CELLS 10; frames (cells in insertion order):
    1: A0 A1 A2   2: B0 B1 B2   3: A0 C0 C1 (A0 again)   4: D0
    -> 9 cells, rows A0 A1 A2 B0 B1 B2 C0 C1 D0, last_seen 3 1 1 2 2 2 3 3 4, V 2 1 1 1 1 1 1 1 1.
    Feature rows (in this order) on A1, A0, B1, C0 with label aux 11, 10, 21, 30."""
    st = MemoryState(feature_dim=2, max_cells=10, aux_fields={"label": torch.int64}, **kwargs)
    A, B, C, Dc = 0, 1, 2, 3
    st.observe(keys((A, 0), (A, 1), (A, 2)))
    st.observe(keys((B, 0), (B, 1), (B, 2)))
    st.observe(keys((A, 0), (C, 0), (C, 1)))
    st.observe(keys((Dc, 0)))
    cells = keys((A, 1), (A, 0), (B, 1), (C, 0))
    frows = st.ensure_feature_rows(st.lookup(cells))
    assert frows.tolist() == [0, 1, 2, 3]
    st.features[frows] = torch.tensor([[1.5, -2.0], [0.1, 0.2], [3.0, 4.0], [-7.25, 1e-8]])
    st.aux["label"][frows] = torch.tensor([11, 10, 21, 30])
    return st


def test_the_cells_seen_least_recently_go_first_ties_by_row():
    st = four_frames(evict_fraction=0.2)  # headroom round(0.2 x 10) = 2
    assert used(st)["last_seen"] == [3, 1, 1, 2, 2, 2, 3, 3, 4] and st.frame == 4
    before = {"features": st.features[:4].clone(), "label": st.aux["label"][:4].clone()}
    # frame 5 views B0 (seen) and E0 E1 E2 (new): 9 + 3 = 12 > 10, shortfall 2, plus 2 -> 4 cells go, chosen among
    # all but B0: A1, A2 (last_seen 1), then of B1, B2 (2, tied) by row: B1 and B2 (B0 is protected)
    rows = st.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    got = used(st)
    assert got["cells"] == [(0, 0), (1, 0), (2, 0), (2, 1), (3, 0), (4, 0), (4, 1), (4, 2)]
    assert rows.tolist() == [1, 5, 6, 7]
    assert got["counts"] == [2, 2, 1, 1, 1, 1, 1, 1]
    assert got["last_seen"] == [3, 5, 3, 3, 4, 5, 5, 5] and st.frame == 5
    # feature rows of A1 (0) and B1 (2) freed; A0's (1) and C0's (3) compacted in order to 0 and 1
    assert got["feature_index"] == [0, -1, 1, -1, -1, -1, -1, -1] and st.num_feature_rows == 2
    assert torch.equal(st.features[:2], before["features"][[1, 3]])
    assert torch.equal(st.aux["label"][:2], before["label"][[1, 3]])
    assert st.lookup(keys((0, 1), (0, 2), (1, 1), (1, 2))).tolist() == [-1] * 4
    check_tables(st)
    # the eviction left room: two more new cells need none
    st.observe(keys((5, 0), (5, 1)))
    assert st.num_cells == 10 and used(st)["cells"][:8] == got["cells"]
    # one more: shortfall 1 + 2 -> 3 go: C0, C1 (3) and A0 (3, the lowest row); D0 (4) stays
    st.observe(keys((6, 0)))
    assert used(st)["cells"] == [(1, 0), (3, 0), (4, 0), (4, 1), (4, 2), (5, 0), (5, 1), (6, 0)]
    assert st.num_feature_rows == 0 and used(st)["feature_index"] == [-1] * 8
    check_tables(st)


def test_evict_fraction_zero_drops_only_the_shortfall_and_one_drops_all_outside_the_frame():
    st = four_frames(evict_fraction=0.0)
    st.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))  # shortfall 2: A1, A2
    assert used(st)["cells"] == [(0, 0), (1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (3, 0), (4, 0), (4, 1), (4, 2)]
    assert st.num_cells == 10
    check_tables(st)
    st = four_frames(evict_fraction=1.0)  # 2 + 10: every one of the 8 cells outside the frame
    st.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    assert used(st)["cells"] == [(1, 0), (4, 0), (4, 1), (4, 2)] and st.num_feature_rows == 0
    check_tables(st)


def test_on_full_error_raises_and_leaves_the_state_unchanged():
    st = four_frames(on_full="error")
    before = tensors(st.state_dict())
    with pytest.raises(MemoryCapacityError, match="max_cells=10") as err:
        st.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    assert "Raise MODEL.MEMORY.MAX_CELLS" in str(err.value)
    assert_same(tensors(st.state_dict()), before)
    check_tables(st)
    st.observe(keys((4, 0)))  # what fits is written
    assert st.num_cells == 10 and st.frame == 5


def test_a_frame_viewing_more_than_max_cells_raises_even_when_evicting():
    st = four_frames()
    before = tensors(st.state_dict())
    frame = keys(*[(9, j) for j in range(11)])
    with pytest.raises(MemoryCapacityError, match="max_cells=10.*the frame alone views 11 cells"):
        st.observe(frame)
    assert_same(tensors(st.state_dict()), before)
    st.observe(frame[:10])  # exactly max_cells: every other cell goes
    assert st.num_cells == 10 and torch.equal(st.keys[:10], frame[:10]) and st.num_feature_rows == 0
    check_tables(st)


# ------------------------------------------------------------------------------------------------ through the memories
def frame_obs(t, feature_dim=D):
    """Frame t's detections: two objects, A on column 0 (both rows) and (row 0, column 1), B on (row 1, column 1)
    and column 2; features depending on t."""
    g = torch.Generator().manual_seed(100 + t)
    feats = torch.randn(2, feature_dim, generator=g)
    m = torch.zeros(2, 2, 4, dtype=torch.bool)
    m[0, :, 0] = True
    m[0, 0, 1] = True
    m[1, 1, 1] = True
    m[1, :, 2] = True
    return ObjectObservations(feats, torch.tensor([0.9, 0.8]), masks=m)


def pose(t_y):
    return pose_from_xyz_theta(0.0, 0.4 * t_y, 1.0, 0.0)[None]


#: the walk: each frame's position y0 / 0.4 and the cells (10, j) it views
WALK = [0, 2, 1, 4, 5, 7]
VIEWS = {0: [-2, -1, 0, 1], 2: [2, 3, 4, 5], 1: [0, 1, 2, 3], 4: [6, 7, 8, 9], 5: [8, 9, 10, 11],
         7: [12, 13, 14, 15]}


def write(mem, st, t, depth=None):
    mem.write([st], torch.full((1, 2, 4), 2.1) if depth is None else depth, K1, pose(t), [frame_obs(t, mem.feature_dim)])


def masked_depth(mem, t, dropped):
    """Frame t's depth with no return at the pixels landing in the cells ``dropped`` (keys)."""
    depth = torch.full((1, 2, 4), 2.1)
    pixel_keys, valid = mem.pixel_cells(depth, K1, pose(t))
    assert bool(valid.all())
    return torch.where(torch.isin(pixel_keys, dropped), torch.zeros_like(depth), depth)


def memories(max_cells, **kwargs):
    classes = torch.randn(5, D, generator=torch.Generator().manual_seed(1))
    return [ImplicitObjectMemory(feature_dim=D, max_cells=max_cells, **kwargs),
            ExplicitObjectMemory(classes, max_cells=max_cells, **kwargs)]


@pytest.mark.parametrize("which", [0, 1], ids=["implicit", "explicit"])
def test_a_walk_past_max_cells_equals_the_walk_that_never_saw_the_evicted_cells(which):
    """MAX_CELLS 10, headroom 2. Frames 0, 2, 1 view j = -2..5 (8 cells; last_seen -2, -1: 1; 4, 5: 2; 0..3: 3).
    Frame 4 (4 new): 12 > 10, 2 + 2 go: -2, -1, 4, 5. Frame 5 (8, 9 again, 10, 11 new): 10 cells, no eviction.
    Frame 7 (4 new): 4 + 2 go: 0..3 (last_seen 3), 6, 7 (4). The state after each frame equals a memory that never
    held the evicted cells: the same walk with their pixels masked out, in a memory without the limit (where a frame
    whose cells were all evicted sees nothing and counts no frame)."""
    mem = memories(10, evict_fraction=0.2)[which]
    big = memories(1000)[which]
    st = mem.init_state()
    dropped_after = {3: [-2, -1, 4, 5], 5: [-2, -1, 4, 5, 0, 1, 2, 3, 6, 7]}
    for step, t in enumerate(WALK):
        before = st.clone()
        write(mem, st, t)
        check_tables(st)
        assert st.frame == step + 1
        # the frame's cells are all there, seen now
        rows = st.lookup(cell_keys(torch.tensor([(10, j) for j in VIEWS[t]])))
        assert bool((rows >= 0).all()) and st.last_seen[rows].tolist() == [step + 1] * 4
        dropped = dropped_after.get(step, dropped_after[3] if step > 3 else [])
        alive = sorted(set(j for u in WALK[:step + 1] for j in VIEWS[u]) - set(dropped))
        assert sorted(j for _, j in used(st)["cells"]) == alive
        # the cells kept that this frame did not view: bit for bit what they were
        others = cell_keys(torch.tensor([(10, j) for j in alive if j not in VIEWS[t]], dtype=torch.int64)
                           .reshape(-1, 2))
        for name in ("counts", "last_seen"):
            assert torch.equal(getattr(st, name)[st.lookup(others)], getattr(before, name)[before.lookup(others)])
        fa, fb = st.feature_index[st.lookup(others)], before.feature_index[before.lookup(others)]
        assert torch.equal(fa >= 0, fb >= 0)
        assert torch.equal(st.features[fa[fa >= 0]], before.features[fb[fb >= 0]])
        for k in st.aux:
            assert torch.equal(st.aux[k][fa[fa >= 0]], before.aux[k][fb[fb >= 0]])
        # the reference: the walk so far, without the pixels of the cells dropped
        ref = big.init_state()
        gone = cell_keys(torch.tensor([(10, j) for j in dropped], dtype=torch.int64).reshape(-1, 2))
        for u in WALK[:step + 1]:
            write(big, ref, u, masked_depth(big, u, gone))
        got, want = canonical(st), canonical(ref)
        blind = sum(1 for u in WALK[:step + 1] if set(VIEWS[u]) <= set(dropped))  # frames the reference saw nothing in
        assert ref.frame == st.frame - blind
        if blind:  # its frame numbers differ (last_seen is checked above: this frame's cells, the others unchanged)
            for k in ("last_seen", "frame"):
                del got[k], want[k]
        assert_same(got, want)
        # read back alike
        with torch.no_grad():
            a = mem.read([st], torch.full((1, 2, 4), 2.1), K1, pose(t), [(2, 4)])[0]
            b = big.read([ref], torch.full((1, 2, 4), 2.1), K1, pose(t), [(2, 4)])[0]
        assert torch.equal(a, b)
    assert sorted(j for _, j in used(st)["cells"]) == list(range(8, 16)) and st.keys.shape[0] <= 10


@pytest.mark.parametrize("which", [0, 1], ids=["implicit", "explicit"])
def test_memories_with_on_full_error_raise_and_keep_the_state(which):
    mem = memories(10, on_full="error")[which]
    st = mem.init_state()
    for t in WALK[:3]:
        write(mem, st, t)
    before = tensors(st.state_dict())
    with pytest.raises(MemoryCapacityError, match="max_cells=10"):
        write(mem, st, WALK[3])
    assert_same(tensors(st.state_dict()), before)


def test_the_pixel_memory_evicts_differentiably():
    torch.manual_seed(0)
    mem = ImplicitPixelMemory(pixel_dim=3, hidden_dim=4, max_cells=10, evict_fraction=0.2)
    st = mem.init_state()
    feats = torch.randn(len(WALK), 1, 3, 2, 4, requires_grad=True)
    for step, t in enumerate(WALK[:4]):
        if step == 3:
            kept = cell_keys(torch.tensor([(10, j) for j in (0, 1, 2, 3)]))
            kept_before = st.features[st.feature_index[st.lookup(kept)]].detach().clone()
        mem.write([st], torch.full((1, 2, 4), 2.1), K1, pose(t), feats[step])
    check_tables(st)
    assert sorted(j for _, j in used(st)["cells"]) == [0, 1, 2, 3, 6, 7, 8, 9] and st.num_feature_rows == 8
    assert torch.equal(st.features[st.feature_index[st.lookup(kept)]].detach(), kept_before)
    z = mem.read([st], torch.full((1, 2, 4), 2.1), K1, pose(1), [(2, 4)])[0]
    z.sum().backward()
    assert feats.grad is not None and feats.grad[2].abs().sum() > 0  # frame 1 (step 2) wrote the cells read
    assert mem.gru.weight_ih.grad is not None


# ------------------------------------------------------------------------------------------------ state operations
def test_save_and_load_keep_last_seen_and_the_frame_counter():
    st = four_frames()
    buf = io.BytesIO()
    torch.save(st.state_dict(), buf)
    buf.seek(0)
    sd = torch.load(buf, weights_only=True)
    assert sd["last_seen"].tolist() == [3, 1, 1, 2, 2, 2, 3, 3, 4] and sd["frame"] == 4
    t = MemoryState(feature_dim=2, max_cells=10, aux_fields={"label": torch.int64}).load_state_dict(sd)
    assert_same(canonical(t), canonical(st))
    assert used(t) == used(st)
    check_tables(t)
    # a loaded state evicts as the original would
    t.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    st.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    assert_same(canonical(t), canonical(st))


def test_a_file_saved_without_last_seen_loads():
    st = four_frames()
    sd = st.state_dict()
    no_frame = dict(sd)
    del no_frame["frame"]
    t = MemoryState(feature_dim=2, max_cells=10, aux_fields={"label": torch.int64}).load_state_dict(no_frame)
    assert t.frame == 4 and used(t) == used(st)  # the counter from the cells' last_seen
    old = dict(no_frame)
    del old["last_seen"]
    t = MemoryState(feature_dim=2, max_cells=10, aux_fields={"label": torch.int64}).load_state_dict(old)
    assert t.frame == 0 and used(t)["last_seen"] == [0] * 9
    assert used(t)["counts"] == used(st)["counts"] and torch.equal(t.features[:4], st.features[:4])
    check_tables(t)
    # every cell equally old: the next eviction goes by row: shortfall 2 + round(0.1 x 10) = 3 of the cells outside
    # the frame (all but B0): A0, A1, A2
    t.observe(keys((1, 0), (4, 0), (4, 1), (4, 2)))
    assert used(t)["cells"] == [(1, 0), (1, 1), (1, 2), (2, 0), (2, 1), (3, 0), (4, 0), (4, 1), (4, 2)]
    assert used(t)["last_seen"] == [1, 0, 0, 0, 0, 0, 1, 1, 1] and t.frame == 1
    assert t.num_feature_rows == 2 and torch.equal(t.features[:2], st.features[2:4])  # B1's and C0's
    # a last_seen of the wrong length is refused
    bad = dict(sd)
    bad["last_seen"] = sd["last_seen"][:3]
    with pytest.raises(ValueError, match="last_seen"):
        MemoryState(feature_dim=2, max_cells=10, aux_fields={"label": torch.int64}).load_state_dict(bad)


def test_clone_to_reset_and_decay_keep_last_seen_consistent():
    st = four_frames()
    c = st.clone()
    c.observe(keys((0, 1)))
    assert c.frame == 5 and st.frame == 4 and used(st)["last_seen"] == [3, 1, 1, 2, 2, 2, 3, 3, 4]
    moved = st.clone().to("cpu", dtype=torch.float64)
    assert torch.equal(moved.last_seen, st.last_seen) and moved.frame == 4
    st.decay_views_(0.5)  # forgets weight, not recency
    assert used(st)["last_seen"] == [3, 1, 1, 2, 2, 2, 3, 3, 4] and st.frame == 4
    st.reset()
    assert st.frame == 0 and st.num_cells == 0 and not bool(st.last_seen.any())
    st.observe(keys((7, 7)))
    assert st.last_seen[:1].tolist() == [1]


def test_the_tables_grow_with_last_seen():
    st = MemoryState(feature_dim=1, max_cells=100_000)
    i = torch.arange(600)
    st.observe(cell_keys(torch.stack([i, i], 1)))
    st.observe(cell_keys(torch.stack([i + 1000, i], 1)))
    assert st.keys.shape[0] >= 1200 and st.last_seen.shape == st.keys.shape
    assert st.last_seen[:1200].tolist() == [1] * 600 + [2] * 600
    check_tables(st)


def test_difference_and_subtract_carry_last_seen():
    mem = ImplicitObjectMemory(feature_dim=D, max_cells=1000)
    st = mem.init_state()
    write(mem, st, 0)  # frame 1: j -2..1
    start = st.clone()
    write(mem, st, 1)  # frame 2: j 0..3
    part = st.difference(start)
    assert sorted(j for _, j in used(part)["cells"]) == [0, 1, 2, 3]
    assert part.frame == 2 and used(part)["last_seen"] == [2, 2, 2, 2]
    assert used(part)["counts"] == [1, 1, 1, 1]
    without = st.subtract(part)
    got = {c: (v, s) for c, v, s in zip(used(without)["cells"], used(without)["counts"], used(without)["last_seen"])}
    # j 0, 1: still viewed once (frame 1), last_seen 2 kept; j 2, 3: no view left, last_seen 0
    assert got == {(10, -2): (1, 1), (10, -1): (1, 1), (10, 0): (1, 2), (10, 1): (1, 2), (10, 2): (0, 0),
                   (10, 3): (0, 0)}
    assert without.frame == 2


def test_difference_across_an_eviction_is_refused():
    mem = ImplicitObjectMemory(feature_dim=D, max_cells=10, evict_fraction=0.2)
    st = mem.init_state()
    for t in WALK[:3]:
        write(mem, st, t)
    start = st.clone()
    write(mem, st, WALK[3])  # evicts
    with pytest.raises(ValueError, match="not an earlier copy"):
        st.difference(start)


# ------------------------------------------------------------------------------------------------ config and model
def test_config_keys_defaults_checks_and_build_memory():
    cfg = add_detic_memory_config(get_cfg())
    assert cfg.MODEL.MEMORY.ON_FULL == "evict" and cfg.MODEL.MEMORY.EVICT_FRACTION == 0.1
    cfg.MODEL.MEMORY.MAX_CELLS = 50
    cfg.MODEL.MEMORY.EVICT_FRACTION = 0.3
    mem = build_memory(cfg, pixel_dim=8, feature_dim=4)
    st = mem.init_state()
    assert (mem.on_full, mem.evict_fraction) == (st.on_full, st.evict_fraction) == ("evict", 0.3)
    assert st.evict_headroom == 15
    cfg.MODEL.MEMORY.ON_FULL = "error"
    cfg.MODEL.MEMORY.TYPE = "implicit_pixel"
    assert build_memory(cfg, pixel_dim=8).init_state().on_full == "error"
    for key, value in (("ON_FULL", "drop"), ("EVICT_FRACTION", 1.5), ("EVICT_FRACTION", -0.1),
                       ("EVICT_FRACTION", True)):
        bad = cfg.clone()
        bad.MODEL.MEMORY[key] = value
        with pytest.raises(ValueError, match=f"MODEL.MEMORY.{key}"):
            check_memory_config(bad)


def walk_frames(n, H=48, W=64):
    """n frames of a robot 5 m further along +y at each, looking along +x at a wall 1.5 m ahead."""
    K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 40.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    rgb = np.full((H, W, 3), 90, dtype=np.uint8)
    depth = np.full((H, W), 1.5, dtype=np.float32)
    for t in range(n):
        pose = np.array([[0, 0, 1, 0], [-1, 0, 0, 5.0 * t], [0, -1, 0, 1.25], [0, 0, 0, 1.0]])
        yield rgb, depth, K, pose


@pytest.mark.slow
def test_a_predictor_with_a_small_memory_keeps_detecting_in_a_long_walk():
    torch.manual_seed(0)
    p = EmbodiedPredictor(predictor_cfg(max_cells=40))
    seen = []
    for rgb, depth, K, pose in walk_frames(12):
        out = p(rgb, depth, K, pose, stream_id="corridor")
        assert torch.isfinite(out.scores).all()
        st = p.memory_store.get("corridor")
        check_tables(st)
        seen.append(st.num_cells)
    assert st.frame == 12 and max(seen) <= 40 and seen[0] * 12 > 40  # the walk views more cells than fit
    last = p.model.memory.pixel_cells(*[torch.as_tensor(x, dtype=torch.float32)[None] for x in (depth, K, pose)])
    assert bool((st.lookup(last[0][last[1]].unique()) >= 0).all())  # the last frame's cells are all kept
    # with ON_FULL error the same walk stops with MemoryCapacityError at the frame past the limit
    torch.manual_seed(0)
    p = EmbodiedPredictor(predictor_cfg(max_cells=40, on_full="error"))
    with pytest.raises(MemoryCapacityError, match="max_cells=40"):
        for rgb, depth, K, pose in walk_frames(12):
            p(rgb, depth, K, pose, stream_id="corridor")
