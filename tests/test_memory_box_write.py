"""The box-only write without an (objects x pixels) pass (``memory/box_write.py``): its per-(object, cell) counts
against a hand computation and against the dense definition (every pixel tested against every box, each box's
depths sorted), its band limits against the float test they replace, and the write through the memory."""
import numpy as np
import pytest
import torch

from detic_memory.memory import ImplicitObjectMemory, ObjectObservations
from detic_memory.memory.box_write import band_limits, box_cell_counts, box_median_depths_on_grid
from detic_memory.memory import box_write
from detic_memory.memory.observations import box_spans, object_pixel_weights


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
        got = box_cell_counts(boxes, depth, valid, cell_index, 11, tolerance)
        assert torch.equal(got, dense_counts(boxes, depth, valid, cell_index, 11, tolerance))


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
        got = box_cell_counts(boxes, depth, valid, cell_index, 7, tolerance)
        assert torch.equal(got, dense_counts(boxes, depth, valid, cell_index, 7, tolerance))
