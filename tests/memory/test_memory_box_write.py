"""The box-only write of the implicit object memory against its definitions computed the slow way: every pixel
tested against every box in Python, each box's depths fully sorted.

- the pixels it selects and the object depths: ``object_pixels``, ``box_median_depths``, ``kth_smallest_per_group``
  and ``lower_median_per_group`` (``memory/observations.py``);
- the per-(object, cell) counts without an (objects x pixels) pass, and the band limits that replace the float test
  (``memory/box_write.py``);
- the write through the memory, which must equal the write of the definition.
"""
import numpy as np
import pytest
import torch

from detic_memory.geometry import pose_from_xyz_theta, valid_depth_mask
from detic_memory.memory import ImplicitObjectMemory, ObjectObservations, box_write
from detic_memory.memory.box_write import (
    band_limits,
    box_cell_counts,
    box_cell_counts_dense,
    box_median_depths_on_grid,
)
from detic_memory.memory.devices import runs_as_on
from detic_memory.memory.observations import (
    box_median_depths,
    box_spans,
    kth_smallest_per_group,
    lower_median_per_group,
    object_pixel_weights,
    object_pixels,
)

# --- the pixels and depths of the box-only write (memory/observations.py) ---------------------------------------

def lower_median_by_sorting(values, groups, n_groups):
    out = np.zeros(n_groups, dtype=np.float32)
    for k in range(n_groups):
        v = np.sort(values[groups == k])
        if v.size:
            out[k] = v[(v.size - 1) // 2]
    return out


def dense_box_pairs(boxes, H, W):
    """Every pixel (u, v) tested against every box: x0 <= u + 0.5 <= x1 and y0 <= v + 0.5 <= y1."""
    obj, pix = [], []
    for k, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        for v in range(H):
            for u in range(W):
                if x0 <= u + 0.5 <= x1 and y0 <= v + 0.5 <= y1:
                    obj.append(k)
                    pix.append(v * W + u)
    return torch.tensor(obj, dtype=torch.int64), torch.tensor(pix, dtype=torch.int64)


def box_pixels(boxes, H, W):
    """The write's pixels of box-only detections on a frame of one depth everywhere (every box pixel within the
    tolerance of its box's median): exactly the pixels inside each box."""
    obs = ObjectObservations(torch.zeros(len(boxes), 2), torch.ones(len(boxes)), boxes=boxes)
    return object_pixels(obs, torch.arange(len(boxes)), torch.full((H, W), 2.0), torch.ones(H, W, dtype=torch.bool),
                         0.5)


def test_box_pixels_are_the_pixels_whose_centre_is_inside():
    H, W = 7, 9
    boxes = torch.tensor([
        [0.0, 0.0, 9.0, 7.0],      # the whole image
        [0.5, 0.5, 0.5, 0.5],      # a point on pixel (0, 0)'s centre: that pixel
        [0.6, 0.6, 1.4, 1.4],      # between centres: nothing
        [-5.0, -3.0, 2.5, 1.0],    # outside at the top left, clipped: columns 0-2, row 0
        [3.2, 2.5, 7.5, 6.49],     # centres 3.5..7.5, 2.5..5.5
        [8.5, 6.5, 20.0, 20.0],    # the bottom-right pixel only
        [4.0, 4.0, 3.0, 5.0],      # x1 < x0: empty
    ])
    obj, pix = box_pixels(boxes, H, W)
    want_obj, want_pix = dense_box_pairs(boxes, H, W)
    assert torch.equal(obj, want_obj) and torch.equal(pix, want_pix)
    assert (obj == 1).sum() == 1 and (obj == 2).sum() == 0 and (obj == 6).sum() == 0
    assert pix[obj == 5].tolist() == [H * W - 1]


def test_box_pixels_of_random_boxes():
    gen = torch.Generator().manual_seed(3)
    H, W = 13, 17
    corners = torch.rand(40, 2, 2, generator=gen) * torch.tensor([W + 4.0, H + 4.0]) - 2.0
    boxes = torch.cat([corners.min(dim=1).values, corners.max(dim=1).values], dim=1)
    obj, pix = box_pixels(boxes, H, W)
    want_obj, want_pix = dense_box_pairs(boxes, H, W)
    assert torch.equal(obj, want_obj) and torch.equal(pix, want_pix)


def test_lower_median_small_cases_by_hand():
    values = torch.tensor([2.1, 5.1, 2.1, 5.1, 7.0, 3.0, 1.0, 4.0])
    groups = torch.tensor([0, 0, 0, 0, 1, 2, 2, 2])
    # group 0: 2.1 2.1 5.1 5.1 -> the lower median 2.1; group 1: 7; group 2: 1 3 4 -> 3; group 3: empty -> 0
    med = lower_median_per_group(values, groups, 4, exact_below=0)
    assert torch.allclose(med, torch.tensor([2.1, 7.0, 3.0, 0.0]))


@pytest.mark.parametrize("case", ["uniform", "clustered", "equal", "two_values", "tiny", "outlier", "many_groups"])
def test_lower_median_equals_a_full_sort(case):
    gen = torch.Generator().manual_seed(hash(case) % 1000)
    n_groups = 200 if case == "many_groups" else 5
    q = 60_000
    groups = torch.randint(0, n_groups, (q,), generator=gen)
    if case == "uniform":
        values = torch.rand(q, generator=gen) * 10
    elif case == "clustered":  # an object at 2 m, the wall behind at 6 m: most values in a few bins
        values = torch.where(torch.rand(q, generator=gen) < 0.7, 2.0 + 0.01 * torch.rand(q, generator=gen),
                             6.0 + torch.rand(q, generator=gen))
    elif case == "equal":  # a wall facing the camera: one depth
        values = torch.full((q,), 3.25)
    elif case == "two_values":
        values = torch.where(torch.rand(q, generator=gen) < 0.5, torch.tensor(1.0), torch.tensor(1.0 + 2 ** -20))
    elif case == "tiny":  # depths of 1e-30 m (valid returns a hostile frame may hold)
        values = 1e-30 * (1 + torch.randint(0, 4, (q,), generator=gen).float())
    elif case == "outlier":
        values = 2.0 + 1e-4 * torch.rand(q, generator=gen)
        values[::1000] = 1e6
    else:
        values = torch.rand(q, generator=gen) * 10
    groups[groups == 1] = 0  # group 1 empty
    med = lower_median_per_group(values, groups, n_groups)
    want = lower_median_by_sorting(values.numpy(), groups.numpy(), n_groups)
    assert np.array_equal(med.numpy(), want)


@pytest.mark.parametrize("case", ["uniform", "clustered", "equal", "tiny"])
def test_box_median_depths_equal_a_full_sort(case):
    gen = torch.Generator().manual_seed(7)
    P, K = 50_000, 12
    inside = torch.rand(K, P, generator=gen) < torch.linspace(0.0, 0.9, K)[:, None]  # row 0 empty, others 8-90 %
    if case == "uniform":
        depth = 0.5 + 9.5 * torch.rand(P, generator=gen)
    elif case == "clustered":
        depth = torch.where(torch.rand(P, generator=gen) < 0.8, 3.0 + 1e-3 * torch.rand(P, generator=gen),
                            1.0 + 8.0 * torch.rand(P, generator=gen))
    elif case == "equal":
        depth = torch.full((P,), 4.5)
    else:
        depth = 1e-30 * (1 + torch.randint(0, 3, (P,), generator=gen).float())
    med = box_median_depths(depth, inside)
    k, p = inside.nonzero(as_tuple=True)
    want = lower_median_by_sorting(depth[p].numpy(), k.numpy(), K)
    assert np.array_equal(med.numpy(), want) and med[0] == 0
    # the same rows as floats 1 / 0, and rows that also hold non-candidates (pixels without a return, depth +inf):
    # those are not counted
    assert np.array_equal(box_median_depths(depth, inside.float()).numpy(), want)
    returns = torch.rand(P, generator=gen) < 0.7
    k, p = (inside & returns).nonzero(as_tuple=True)
    want = lower_median_by_sorting(depth[p].numpy(), k.numpy(), K)
    no_return = torch.where(returns, depth, torch.tensor(float("inf")))
    for rows in (inside, inside.float()):
        assert np.array_equal(box_median_depths(no_return, rows, returns).numpy(), want)


def test_kth_smallest_by_hand():
    values = torch.tensor([5.0, 1.0, 4.0, 2.0, 3.0, 9.0, 8.0])
    groups = torch.tensor([0, 0, 0, 0, 0, 1, 1])
    assert kth_smallest_per_group(values, groups, 2, torch.tensor([0, 1]), exact_below=0).tolist() == [1.0, 9.0]
    assert kth_smallest_per_group(values, groups, 2, torch.tensor([4, 0]), exact_below=0).tolist() == [5.0, 8.0]


def write_by_definition(mem, depth, K, pose, feats, scores, boxes):
    """The implicit object write of box-only detections, its pixels chosen the slow way (dense test of every pixel,
    each object's depth median by a full sort), written as masks: the memory the fast path must equal."""
    H, W = depth.shape[-2:]
    valid = valid_depth_mask(depth[0], mem.max_depth)
    obj, pix = dense_box_pairs(boxes, H, W)
    ok = valid.reshape(-1)[pix]
    obj, pix = obj[ok], pix[ok]
    d = depth[0].reshape(-1)[pix]
    med = torch.from_numpy(lower_median_by_sorting(d.numpy(), obj.numpy(), len(boxes)))
    ok = (d - med[obj]).abs() <= mem.depth_tolerance
    masks = torch.zeros(len(boxes), H * W, dtype=torch.bool)
    masks[obj[ok], pix[ok]] = True
    state = mem.init_state()
    mem.write([state], depth, K, pose, [ObjectObservations(feats, scores, masks=masks.view(-1, H, W))])
    return state


@pytest.mark.parametrize("algorithm", ["grid", "dense"])
def test_box_write_equals_the_write_of_the_definition_on_random_frames(algorithm):
    gen = torch.Generator().manual_seed(0)
    H, W = 48, 64
    K = torch.tensor([[[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]])
    mem = ImplicitObjectMemory(feature_dim=8, depth_tolerance=0.5, box_write=algorithm)
    assert box_write.algorithm("cpu", mem.box_write) == algorithm
    for frame in range(4):
        depth = (1.0 + 6.0 * torch.rand(1, H, W, generator=gen)).round(decimals=1)  # many equal depths
        depth[0, :5] = 0.0  # no return
        depth[0, 10:20, 20:40] = 2.0 + 0.3 * torch.rand(10, 20, generator=gen)  # an object
        pose = pose_from_xyz_theta(0.3 * frame, 0.1, 1.0, 0.2 * frame)[None]
        corners = torch.rand(12, 2, 2, generator=gen) * torch.tensor([W + 6.0, H + 6.0]) - 3.0
        boxes = torch.cat([corners.min(dim=1).values, corners.max(dim=1).values], dim=1)
        feats = torch.randn(12, 8, generator=gen)
        scores = torch.full((12,), 0.9)
        fast = mem.init_state()
        mem.write([fast], depth, K, pose, [ObjectObservations(feats, scores, boxes=boxes)])
        slow = write_by_definition(mem, depth, K, pose, feats, scores, boxes)
        assert torch.equal(fast.cells(), slow.cells())
        assert torch.equal(fast.cell_values(normalise=False), slow.cell_values(normalise=False))


# --- the per-(object, cell) counts (memory/box_write.py) ------------------------------------------------------

def dense_counts(boxes, depth, valid, cell_index, n_cells, tolerance):
    """The definition: the dense (objects, pixels) weights summed per cell."""
    obs = ObjectObservations(torch.zeros(len(boxes), 1), torch.ones(len(boxes)), boxes=boxes)
    owned = object_pixel_weights(obs, torch.arange(len(boxes)), depth, valid, tolerance)
    return torch.zeros(len(boxes), n_cells).index_add_(1, cell_index.clamp(min=0), owned)


def sorted_lower_medians(boxes, depth, valid):
    H, W = depth.shape
    out = []
    for x0, y0, x1, y1 in boxes.tolist():
        vals = [float(depth[v, u]) for v in range(H) for u in range(W)
                if valid[v, u] and x0 <= u + 0.5 <= x1 and y0 <= v + 0.5 <= y1]
        vals.sort()
        out.append(vals[(len(vals) - 1) // 2] if vals else 0.0)
    return torch.tensor(out, dtype=torch.float32)


def test_counts_by_hand():
    # a 2 x 4 image; cells: column u // 2 (two cells per row), rows share cells: cell = u // 2
    depth = torch.tensor([[1.0, 1.2, 3.0, 3.1],
                          [1.1, 9.0, 3.0, 0.0]])
    valid = depth > 0
    cell_index = torch.tensor([0, 0, 1, 1, 0, 0, 1, -1])
    boxes = torch.tensor([
        [0.0, 0.0, 2.0, 2.0],  # columns 0-1, both rows: depths 1.0 1.2 1.1 9.0, lower median 1.1; band 0.6..1.6
        [0.0, 0.0, 4.0, 1.0],  # the top row: 1.0 1.2 3.0 3.1, lower median 1.2; band 0.7..1.7: 1.0 and 1.2
        [1.6, 0.0, 4.0, 2.0],  # columns 2-3: 3.0 3.1 3.0 (and no return), median 3.0: all three
        [3.4, 1.4, 4.0, 2.0],  # the pixel without a return only: no depth, owns nothing
    ])
    want = torch.tensor([[3.0, 0.0],   # 1.0 1.2 1.1 in cell 0; 9.0 out of the band
                         [2.0, 0.0],
                         [0.0, 3.0],
                         [0.0, 0.0]])
    got = box_cell_counts(boxes, depth, valid, cell_index, 2, 0.5)
    assert torch.equal(got, want)
    assert torch.equal(box_cell_counts_dense(boxes, depth, valid, cell_index, 2, 0.5), want)
    assert torch.equal(box_median_depths_on_grid(torch.where(valid, depth, torch.tensor(float("inf"))).reshape(-1),
                                                 valid.reshape(-1), *box_spans(boxes, 2, 4)),
                       torch.tensor([1.1, 1.2, 3.0, 0.0]))


@pytest.mark.parametrize("seed", range(6))
def test_counts_equal_the_dense_definition_on_random_frames(seed):
    gen = torch.Generator().manual_seed(seed)
    H, W = 30, 44
    n_cells = 17
    n_boxes = [1, 5, 12, 30, 70, 9][seed]  # 70: more than 62 distinct boxes (the unpacked signatures)
    depth = (0.5 + 5.0 * torch.rand(H, W, generator=gen)).round(decimals=1)  # many equal depths
    depth[torch.rand(H, W, generator=gen) < 0.15] = 0.0  # no return
    depth[5:15, 10:30] = 2.0 + 0.5 * torch.rand(10, 20, generator=gen)  # an object
    valid = depth > 0
    cell_index = torch.randint(0, n_cells, (H * W,), generator=gen)
    cell_index[~valid.reshape(-1)] = -1
    corners = torch.rand(n_boxes, 2, 2, generator=gen) * torch.tensor([W + 8.0, H + 8.0]) - 4.0
    boxes = torch.cat([corners.min(dim=1).values, corners.max(dim=1).values], dim=1)
    boxes[0] = torch.tensor([-3.0, -2.0, W + 3.0, H + 2.0])  # the whole image
    if n_boxes > 2:
        boxes[1] = torch.tensor([4.0, 4.0, 3.0, 9.0])  # x1 < x0: empty
    # pixels without a return may also hold cell n_cells (the write's convention); any depth range bins the
    # same counts (a range that clamps most depths included), as do fewer bins
    slot_index = torch.where(valid.reshape(-1), cell_index, torch.tensor(n_cells))
    for tolerance in (0.0, 0.3, 0.5, 100.0):
        want = dense_counts(boxes, depth, valid, cell_index, n_cells, tolerance)
        got = box_cell_counts(boxes, depth, valid, cell_index, n_cells, tolerance)
        assert got is not None
        assert torch.equal(got, want), tolerance
        for depth_range in ((0.0, 10.0), (2.0, 2.6), (-1.0, 100.0)):
            got = box_cell_counts(boxes, depth, valid, slot_index, n_cells, tolerance, depth_range=depth_range)
            assert torch.equal(got, want), (tolerance, depth_range)
        got = box_cell_counts(boxes, depth, valid, slot_index, n_cells, tolerance, bins=64)
        assert torch.equal(got, want), tolerance
        for index in (cell_index, slot_index):
            assert torch.equal(box_cell_counts_dense(boxes, depth, valid, index, n_cells, tolerance), want)
    d = torch.where(valid, depth, torch.tensor(float("inf"))).reshape(-1)
    med = box_median_depths_on_grid(d, valid.reshape(-1), *box_spans(boxes, H, W))
    assert torch.equal(med, sorted_lower_medians(boxes, depth, valid))


def test_depths_on_the_band_edges_are_counted_as_the_dense_test_counts_them():
    # every box's median is 2.0; depths at and one float either side of 2.0 -/+ 0.3 (0.3 is not a float32)
    edge = []
    for x in (2.0 - 0.3, 2.0 + 0.3, 1.7, 2.3):
        x = torch.tensor(x, dtype=torch.float32)
        edge += [torch.nextafter(x, torch.tensor(-9.0)), x, torch.nextafter(x, torch.tensor(9.0))]
    vals = torch.stack(edge)
    depth = torch.full((4, 20), 2.0)
    depth[0, :vals.numel()] = vals
    depth[3, :vals.numel()] = vals
    valid = torch.ones(4, 20, dtype=torch.bool)
    cell_index = torch.arange(80) % 11
    boxes = torch.tensor([[0.0, 0.0, 20.0, 4.0], [0.0, 0.0, 12.0, 4.0], [2.0, 0.0, 20.0, 1.0]])
    for tolerance in (0.3, 0.29999998, 0.5):
        want = dense_counts(boxes, depth, valid, cell_index, 11, tolerance)
        assert torch.equal(box_cell_counts(boxes, depth, valid, cell_index, 11, tolerance), want)
        assert torch.equal(box_cell_counts_dense(boxes, depth, valid, cell_index, 11, tolerance), want)


def test_band_limits_are_the_float_tests_edges():
    gen = torch.Generator().manual_seed(3)
    m = torch.cat([torch.rand(200, generator=gen) * 10, torch.tensor([0.0, 1e-3, 1234.5678])])
    for tolerance in (0.0, 0.1, 0.3, 0.5, 2.0):
        lo, hi = band_limits(m, tolerance)
        inside = lambda x: (x - m).abs() <= tolerance  # noqa: E731
        assert inside(lo).all() and inside(hi).all()
        assert not inside(torch.nextafter(lo, torch.tensor(-1e9))).any()
        assert not inside(torch.nextafter(hi, torch.tensor(1e9))).any()


def test_no_depth_anywhere_and_no_boxes():
    depth = torch.zeros(6, 8)
    valid = torch.zeros(6, 8, dtype=torch.bool)
    cells = torch.full((48,), -1)
    boxes = torch.tensor([[0.0, 0.0, 8.0, 6.0]])
    assert torch.equal(box_cell_counts(boxes, depth, valid, cells, 3, 0.5), torch.zeros(1, 3))
    assert box_cell_counts(torch.zeros(0, 4), depth + 1, valid | True, cells.clamp(min=0), 3, 0.5).shape == (0, 3)
    assert torch.equal(box_cell_counts_dense(boxes, depth, valid, cells, 3, 0.5), torch.zeros(1, 3))
    assert box_cell_counts_dense(torch.zeros(0, 4), depth + 1, valid | True, cells.clamp(min=0), 3, 0.5).shape == (0, 3)


def test_too_many_rectangles_leave_the_counts_to_the_dense_write(monkeypatch):
    monkeypatch.setattr(box_write, "_TABLE_LIMIT", 1000)  # (2K + 1)^2 rectangles x 17 over it
    depth = torch.full((20, 20), 2.0)
    boxes = torch.tensor([[float(i), float(i), 20.0, 20.0] for i in range(8)])
    assert box_cell_counts(boxes, depth, depth > 0, torch.zeros(400, dtype=torch.int64), 1, 0.5) is None
    # and the memory then writes densely, the same memory
    mem = ImplicitObjectMemory(feature_dim=4, score_thresh=0.0)
    K = torch.tensor([[[20.0, 0.0, 10.0], [0.0, 20.0, 10.0], [0.0, 0.0, 1.0]]])
    pose = torch.eye(4)[None]
    feats = torch.randn(8, 4, generator=torch.Generator().manual_seed(0))
    obs = ObjectObservations(feats, torch.ones(8), boxes=boxes)
    dense = mem.init_state()
    mem.write([dense], depth[None], K, pose, [obs])
    monkeypatch.undo()
    fast = mem.init_state()
    mem.write([fast], depth[None], K, pose, [obs])
    assert torch.equal(dense.cells(), fast.cells())
    assert torch.equal(dense.cell_values(normalise=False), fast.cell_values(normalise=False))
    assert dense.cell_values(normalise=False).abs().sum() > 0


def test_a_band_reaching_zero_depth():
    # median 0.3 with tolerance 0.3: the band's lower edge is near 0, where the floats are far denser than the
    # rounding of d - m (band_limits bisects there)
    gen = torch.Generator().manual_seed(5)
    depth = 0.3 + 0.05 * torch.randn(10, 12, generator=gen)
    depth[0, :4] = torch.tensor([1e-8, 2e-8, 0.0, 6e-1])
    valid = depth > 0
    cell_index = torch.where(valid.reshape(-1), torch.arange(120) % 7, torch.tensor(-1))
    boxes = torch.tensor([[0.0, 0.0, 12.0, 10.0], [0.0, 0.0, 6.0, 3.0]])
    for tolerance in (0.3, 0.29999998, 0.30000001):
        want = dense_counts(boxes, depth, valid, cell_index, 7, tolerance)
        assert torch.equal(box_cell_counts(boxes, depth, valid, cell_index, 7, tolerance), want)
        assert torch.equal(box_cell_counts_dense(boxes, depth, valid, cell_index, 7, tolerance), want)


def test_dense_counts_by_hand_at_every_row_length():
    # one row of n pixels, depths n, n - 1, ..., 1 (each pixel its own cell); the lower median of 1..n is
    # (n + 1) // 2, and tolerance 0 keeps that pixel alone: the median's rank is right for odd and even n, and for
    # rows longer and shorter than half the image (the padding's two regimes)
    W = 9
    for n in range(0, W + 1):
        depth = torch.zeros(1, W)
        depth[0, :n] = torch.arange(n, 0, -1, dtype=torch.float32)
        valid = depth > 0
        boxes = torch.tensor([[0.0, 0.0, float(W), 1.0]])
        got = box_cell_counts_dense(boxes, depth, valid, torch.arange(W), W, 0.0)
        want = torch.zeros(1, W)
        if n:
            want[0, n - (n + 1) // 2] = 1.0  # the pixel holding depth (n + 1) // 2
        assert torch.equal(got, want), n
        # an infinite tolerance: every pixel of the box with a return, none without
        got = box_cell_counts_dense(boxes, depth, valid, torch.arange(W), W, float("inf"))
        assert torch.equal(got, valid.to(torch.float32)), n


def test_the_algorithm_follows_the_device_and_the_config_key():
    assert box_write.algorithm("cpu") == "grid"
    assert box_write.algorithm(torch.device("cuda", 0)) == "dense"
    assert box_write.algorithm("meta") == "dense"
    assert box_write.algorithm("cpu", "dense") == "dense" and box_write.algorithm("cuda", "grid") == "grid"
    with pytest.raises(ValueError, match="fastest"):
        box_write.algorithm("cpu", "fastest")
    with pytest.raises(ValueError, match="MODEL.MEMORY.BOX_WRITE"):
        ImplicitObjectMemory(feature_dim=4, box_write="fastest")
    from detic_memory.config import check_memory_config, new_config
    from detic_memory.modeling import build_memory

    cfg = new_config()
    cfg.MODEL.MEMORY.BOX_WRITE = "dense"
    assert build_memory(cfg, pixel_dim=8, feature_dim=4).box_write == "dense"
    cfg.MODEL.MEMORY.BOX_WRITE = "fastest"
    with pytest.raises(ValueError, match="MODEL.MEMORY.BOX_WRITE='fastest'"):
        check_memory_config(cfg)


# --- the dense write's chunks of boxes (memory/box_write.py: DenseBoxSpans, dense_chunk) ----------------------------

def test_the_dense_chunks_by_hand():
    # 100 boxes over 1000 pixels, rows of 1000 + 501 values, 9 cells, spans 40 wide, an int32 cell index: shared
    # 4 * 1000 (depths) + 4 * 1000 (index) + 4 * 100 * 10 (counts) + 5 * 100 * 2 * 40 (spans) + 8 * 100 = 52 800
    # bytes; a row 1501 * 4 bytes where the selection reads in place, 1501 * 16 on CPU
    shared, row = 52_800, 1501 * 4
    mib = (shared + 30 * row) / 2 ** 20  # room for 30 rows on a GPU: 4 chunks, evened out to 25 boxes
    assert box_write.dense_chunk(100, 1000, 501, 9, 40, 4, "cuda", mib) == 25
    assert box_write.dense_chunk(100, 1000, 501, 9, 40, 4, "cpu", mib) == 7  # 7 rows: 15 chunks of at most 7
    with runs_as_on("cuda"):
        assert box_write.dense_chunk(100, 1000, 501, 9, 40, 4, "cpu", mib) == 25
    assert box_write.dense_chunk(100, 1000, 501, 9, 40, 4, "cuda", 1e-3) == 1  # below one row: a box at a time
    assert box_write.dense_chunk(100, 1000, 501, 9, 40, 4, "cuda", 1e3) == 100


@pytest.mark.parametrize("seed", range(3))
def test_the_dense_write_in_chunks_counts_as_the_definition(seed, monkeypatch):
    gen = torch.Generator().manual_seed(seed)
    H, W, n_cells = 24, 36, 13
    depth = (0.5 + 4.0 * torch.rand(H, W, generator=gen)).round(decimals=1)
    depth[torch.rand(H, W, generator=gen) < 0.2] = 0.0
    valid = depth > 0
    cells = torch.randint(0, n_cells, (H * W,), generator=gen)
    cell_index = torch.where(valid.reshape(-1), cells, torch.tensor(n_cells))  # the write's: n_cells, no return
    defined = torch.where(valid.reshape(-1), cells, torch.tensor(-1))
    corners = torch.rand(20, 2, 2, generator=gen) * torch.tensor([W + 6.0, H + 6.0]) - 3.0
    boxes = torch.cat([corners.min(dim=1).values, corners.max(dim=1).values], dim=1)
    boxes[3] = torch.tensor([30.0, 1.0, 33.0, 2.0])  # a box that may hold no return
    keep = torch.tensor([0, 2, 3, 5, 8, 9, 10, 13, 17, 19])
    spans = box_write.DenseBoxSpans(boxes, valid)
    # the returns per box, by hand from the spans' definition
    in_u, in_v = box_spans(boxes, H, W)
    want_returns = torch.stack([(valid & in_v[k][:, None] & in_u[k][None, :]).sum() for k in range(20)]).float()
    assert torch.equal(spans.returns, want_returns) and int(spans.most) == int(want_returns.max())
    for tolerance in (0.0, 0.4, float("inf")):
        want = dense_counts(boxes[keep], depth, valid, defined, n_cells, tolerance)
        for max_mib in (1e-4, 0.05, 64.0):  # a box a chunk, a few chunks, one
            got = spans.cell_counts(depth, cell_index, n_cells, tolerance, keep=keep, most=int(spans.most),
                                    max_mib=max_mib)
            assert torch.equal(got, want), (tolerance, max_mib)
        got = spans.cell_counts(depth, cell_index, n_cells, tolerance, torch.float64, keep=keep, max_mib=0.05)
        assert got.dtype == torch.float64 and torch.equal(got, want.double())
        # the pad's key in float64 (what a frame of more than 2^23 pixels in a box takes)
        monkeypatch.setattr(box_write, "_HALVES_EXACT", 4)
        assert torch.equal(spans.cell_counts(depth, cell_index, n_cells, tolerance, keep=keep, max_mib=0.05), want)
        monkeypatch.undo()
    # chunks of 3, 4 and 7 boxes: the last one partial
    for step in (3, 4, 7):
        monkeypatch.setattr(box_write, "dense_chunk", lambda *args, step=step: step)
        assert torch.equal(spans.cell_counts(depth, cell_index, n_cells, 0.4, keep=keep),
                           dense_counts(boxes[keep], depth, valid, defined, n_cells, 0.4)), step
        monkeypatch.undo()
    # tolerances compared in float32: one past its largest float owns what +inf owns, NaN nothing; no box kept
    huge = spans.cell_counts(depth, cell_index, n_cells, 1e300, keep=keep)
    assert torch.equal(huge, dense_counts(boxes[keep], depth, valid, defined, n_cells, float("inf")))
    assert torch.equal(huge, dense_counts(boxes[keep], depth, valid, defined, n_cells, 1e300))
    assert not spans.cell_counts(depth, cell_index, n_cells, float("nan"), keep=keep).any()
    assert spans.cell_counts(depth, cell_index, n_cells, 0.4, keep=keep[:0]).shape == (0, n_cells)
    # the bound over the kept boxes only, when the write says which
    kept = torch.zeros(20, dtype=torch.bool).index_fill_(0, keep, True)
    assert int(box_write.DenseBoxSpans(boxes, valid, kept).most) == int(want_returns[keep].max())
    # a bound read on the host above the boxes' own (the frame's largest box was not kept): the same counts
    assert torch.equal(spans.cell_counts(depth, cell_index, n_cells, 0.4, keep=keep, most=H * W),
                       dense_counts(boxes[keep], depth, valid, defined, n_cells, 0.4))


def test_the_dense_write_through_the_memory_in_chunks_equals_the_grid():
    gen = torch.Generator().manual_seed(4)
    H, W = 48, 64
    K = torch.tensor([[[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]])
    grid = ImplicitObjectMemory(feature_dim=8, score_thresh=0.5, box_write="grid")
    dense = ImplicitObjectMemory(feature_dim=8, score_thresh=0.5, box_write="dense", box_write_max_mib=0.03)
    a, b = grid.init_state(), dense.init_state()
    for frame in range(3):
        depth = (1.0 + 6.0 * torch.rand(1, H, W, generator=gen)).round(decimals=1)
        depth[0, :5] = 0.0
        pose = pose_from_xyz_theta(0.3 * frame, 0.1, 1.0, 0.2 * frame)[None]
        corners = torch.rand(16, 2, 2, generator=gen) * torch.tensor([W + 6.0, H + 6.0]) - 3.0
        boxes = torch.cat([corners.min(dim=1).values, corners.max(dim=1).values], dim=1)
        obs = ObjectObservations(torch.randn(16, 8, generator=gen), torch.rand(16, generator=gen), boxes=boxes)
        grid.write([a], depth, K, pose, [obs])
        dense.write([b], depth, K, pose, [obs])  # about 1/4 of the boxes scored below 0.5: not kept
    assert torch.equal(a.cells(), b.cells())
    assert torch.equal(a.cell_values(normalise=False), b.cell_values(normalise=False))
    assert b.cell_values(normalise=False).abs().sum() > 0


def test_the_dense_write_memory_bound_is_checked():
    for bad in (0, -1.0, True, "64", float("inf"), float("nan")):
        with pytest.raises(ValueError, match="MODEL.MEMORY.BOX_WRITE_MAX_MIB"):
            ImplicitObjectMemory(feature_dim=4, box_write_max_mib=bad)
    from detic_memory.config import check_memory_config, new_config
    from detic_memory.modeling import build_memory

    cfg = new_config()
    cfg.MODEL.MEMORY.BOX_WRITE_MAX_MIB = 16
    assert build_memory(cfg, pixel_dim=8, feature_dim=4).box_write_max_mib == 16.0
    for bad in (0, float("inf")):
        cfg.MODEL.MEMORY.BOX_WRITE_MAX_MIB = bad
        with pytest.raises(ValueError, match=f"MODEL.MEMORY.BOX_WRITE_MAX_MIB={bad!r}"):
            check_memory_config(cfg)
    cfg.MODEL.MEMORY.BOX_WRITE_MAX_MIB = 64.0
    for bad in (-0.1, float("nan"), "0.5"):
        cfg.MODEL.MEMORY.BOX_DEPTH_TOLERANCE = bad
        with pytest.raises(ValueError, match="MODEL.MEMORY.BOX_DEPTH_TOLERANCE"):
            check_memory_config(cfg)
