"""The box-only write's pixel selection (``object_pixel_mask``) and object depth (``box_median_depths``,
``kth_smallest_per_group``) against their definitions computed the slow way: every pixel tested against every box
in Python, each object's depths fully sorted."""
import numpy as np
import pytest
import torch

from detic_memory.geometry import pose_from_xyz_theta, valid_depth_mask
from detic_memory.memory import ImplicitObjectMemory, ObjectObservations
from detic_memory.memory.observations import (
    box_median_depths, kth_smallest_per_group, lower_median_per_group, object_pixels,
)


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


def test_box_write_equals_the_write_of_the_definition_on_random_frames():
    gen = torch.Generator().manual_seed(0)
    H, W = 48, 64
    K = torch.tensor([[[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]]])
    mem = ImplicitObjectMemory(feature_dim=8, depth_tolerance=0.5)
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
