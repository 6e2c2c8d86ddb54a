"""ImplicitObjectMemory (Eq. 4-9) against hand-computed cases.

The "strip camera": world (0, 0, 1), heading 0 (looks along +x, z up), 4 x 2 image, fx = fy = 10, cx = 1.5,
cy = 0.5.  At depth 2.1 all pixels land at x = 2.1 (cell i = 10) and column u at y = -0.21 (u - 1.5):
u = 0, 1, 2, 3 -> y = 0.315, 0.105, -0.105, -0.315 -> j = 1, 0, -1, -2 (both rows of a column share a cell).
"""
import math

import pytest
import torch

from detic_memory.geometry import pose_from_xyz_theta
from detic_memory.memory import ImplicitObjectMemory, MemoryState, ObjectObservations
from detic_memory.memory.grid import cell_keys

COL_CELL = {0: (10, 1), 1: (10, 0), 2: (10, -1), 3: (10, -2)}
K1 = torch.tensor([[[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]]])
POSE1 = pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)[None]


def depth1(value=2.1):
    return torch.full((1, 2, 4), float(value))


def mask(*pixels, H=2, W=4):
    """Bool mask with the given (row, col) pixels set."""
    m = torch.zeros(H, W, dtype=torch.bool)
    for r, c in pixels:
        m[r, c] = True
    return m


def obs(features, scores, masks=None, boxes=None):
    f = torch.as_tensor(features, dtype=torch.float32)
    return ObjectObservations(
        features=f, scores=torch.as_tensor(scores, dtype=torch.float32),
        masks=None if masks is None else torch.stack(masks), boxes=None if boxes is None else torch.as_tensor(boxes, dtype=torch.float32),
    )


def cell_value(mem, state, cell):
    """(M/V, M, V) of one cell, via the state's own tables."""
    row = state.lookup(cell_keys(torch.tensor([cell])))[0].item()
    if row < 0:
        return None
    V = state.counts[row].item()
    fi = state.feature_index[row].item()
    M = state.features[fi] if fi >= 0 else torch.zeros(mem.feature_dim)
    return M / V, M, V


a = torch.tensor([1.0, 2.0, 0.0, -1.0])
b = torch.tensor([0.0, -2.0, 4.0, 3.0])


def test_write_averages_per_cell_and_counts_views():
    mem = ImplicitObjectMemory(feature_dim=4, score_thresh=0.3)
    s = mem.init_state()
    # A: column 0 (both rows) + (row 0, col 1); B: (row 1, col 1) + (row 0, col 2); C below threshold everywhere;
    # D exactly at the threshold (not kept: s > tau_s is strict)
    everything = torch.ones(2, 4, dtype=torch.bool)
    o = obs(
        [a.tolist(), b.tolist(), [100.0] * 4, [-50.0] * 4], [0.9, 0.8, 0.2, 0.3],
        masks=[mask((0, 0), (1, 0), (0, 1)), mask((1, 1), (0, 2)), everything, everything],
    )
    mem.write([s], depth1(), K1, POSE1, [o])
    assert s.num_cells == 4
    mv, M, V = cell_value(mem, s, (10, 1))
    assert V == 1 and torch.allclose(M, a)  # two pixels of A
    mv, M, V = cell_value(mem, s, (10, 0))
    assert V == 1 and torch.allclose(M, (a + b) / 2)  # one pixel each
    mv, M, V = cell_value(mem, s, (10, -1))
    assert V == 1 and torch.allclose(M, b)
    mv, M, V = cell_value(mem, s, (10, -2))
    assert V == 1 and torch.allclose(M, torch.zeros(4))  # seen, no object
    assert s.feature_index[s.lookup(cell_keys(torch.tensor([[10, -2]])))].item() == -1  # no feature row allocated

    # second frame, same pose: A on (row 0, col 3) only -> F(10,-2) = a; V = 2 everywhere
    mem.write([s], depth1(), K1, POSE1, [obs([a.tolist()], [0.5], masks=[mask((0, 3))])])
    assert [cell_value(mem, s, COL_CELL[c])[2] for c in range(4)] == [2, 2, 2, 2]
    assert torch.allclose(cell_value(mem, s, (10, -2))[0], a / 2)
    assert torch.allclose(cell_value(mem, s, (10, 0))[0], (a + b) / 4)

    # read at image resolution: pixel (v, u) gets M/V of its column's cell
    z = mem.read([s], depth1(), K1, POSE1, [(2, 4)])[0]
    assert z.shape == (1, 4, 2, 4)
    expected_cols = [a / 2, (a + b) / 4, b / 2, a / 2]
    for u in range(4):
        for v in range(2):
            assert torch.allclose(z[0, :, v, u], expected_cols[u])


def test_pixel_weighted_average_within_a_cell():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state()
    # column 0 = cell (10, 1): A covers both pixels, B covers one -> F = (2a + b) / 3
    o = obs([a.tolist(), b.tolist()], [0.9, 0.9], masks=[mask((0, 0), (1, 0)), mask((1, 0))])
    mem.write([s], depth1(), K1, POSE1, [o])
    assert torch.allclose(cell_value(mem, s, (10, 1))[1], (2 * a + b) / 3)


def test_normalized_features_weigh_each_object_pixel_the_same():
    # |a| = sqrt(6), |b| = sqrt(29): normalised, a cell with one pixel of each holds (a/|a| + b/|b|) / 2
    mem = ImplicitObjectMemory(feature_dim=4, normalize_features=True)
    s = mem.init_state()
    o = obs([(10 * a).tolist(), b.tolist()], [0.9, 0.9], masks=[mask((0, 0)), mask((1, 0))])
    mem.write([s], depth1(), K1, POSE1, [o])
    expected = (a / math.sqrt(6.0) + b / math.sqrt(29.0)) / 2
    torch.testing.assert_close(cell_value(mem, s, (10, 1))[1], expected)
    # the config key builds it
    from detic_memory.config import load_config
    from detic_memory.modeling.memory_factory import build_memory

    cfg = load_config("configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml",
                      ["MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES", "True"])
    assert build_memory(cfg, pixel_dim=8, feature_dim=4).normalize_features is True
    assert build_memory(load_config("configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"),
                        pixel_dim=8, feature_dim=4).normalize_features is False


def test_views_of_empty_cells_are_counted():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state()
    for _ in range(3):
        mem.write([s], depth1(), K1, POSE1, [ObjectObservations.empty(4)])
    assert s.num_cells == 4 and s.num_feature_rows == 0
    assert s.counts[: s.num_cells].tolist() == [3, 3, 3, 3]
    z = mem.read([s], depth1(), K1, POSE1, [(2, 4)])[0]
    assert torch.equal(z, torch.zeros(1, 4, 2, 4))
    mem.write([s], depth1(), K1, POSE1, [obs([a.tolist()], [0.9], masks=[mask((0, 1), (1, 1))])])
    assert torch.allclose(cell_value(mem, s, (10, 0))[0], a / 4)  # one object view out of 4


def test_invalid_depth_writes_and_counts_nothing():
    mem = ImplicitObjectMemory(feature_dim=4, max_depth=10.0)
    s = mem.init_state()
    d = depth1()
    d[0, :, 3] = torch.tensor([0.0, float("nan")])  # column 3 no return
    d[0, :, 2] = torch.tensor([float("inf"), 11.0])  # column 2 no return (beyond max_depth)
    everywhere = torch.ones(2, 4, dtype=torch.bool)
    o = obs([a.tolist(), b.tolist()], [0.9, 0.9], masks=[mask((0, 3), (1, 3), (0, 2)), everywhere])
    mem.write([s], d, K1, POSE1, [o])
    assert s.num_cells == 2  # only the cells of columns 0 and 1
    assert cell_value(mem, s, (10, -1)) is None and cell_value(mem, s, (10, -2)) is None
    assert torch.allclose(cell_value(mem, s, (10, 1))[1], b)  # A had only invalid pixels: wrote nothing
    # a frame with no valid depth at all counts no view
    mem.write([s], torch.zeros(1, 2, 4), K1, POSE1, [o])
    assert s.counts[: s.num_cells].tolist() == [1, 1]
    # reading at invalid pixels gives zeros even when their cell holds features
    d2 = depth1()
    d2[0, 0, 0] = -1.0
    z = mem.read([s], d2, K1, POSE1, [(2, 4)])[0]
    assert torch.equal(z[0, :, 0, 0], torch.zeros(4)) and torch.allclose(z[0, :, 1, 0], b)
    assert torch.equal(z[0, :, :, 2:], torch.zeros(4, 2, 2))  # cells never seen


def test_box_only_detections_use_depth_consistency():
    mem = ImplicitObjectMemory(feature_dim=4, depth_tolerance=0.5)
    s = mem.init_state()
    d = depth1()
    d[0, :, 2] = 5.1  # background behind the box's object: x = 5.1 -> i = 25; y = -0.255 -> j = -2
    # box [0, 0, 3, 2] (Detectron2 coords) covers columns 0..2; depths 2.1, 2.1, 5.1 (x2 rows): lower median 2.1
    o = obs([a.tolist()], [0.9], boxes=[[0.0, 0.0, 3.0, 2.0]])
    mem.write([s], d, K1, POSE1, [o])
    assert torch.allclose(cell_value(mem, s, (10, 1))[1], a)
    assert torch.allclose(cell_value(mem, s, (10, 0))[1], a)
    assert cell_value(mem, s, (25, -2))[2] == 1  # seen ...
    assert torch.equal(cell_value(mem, s, (25, -2))[1], torch.zeros(4))  # ... but not written
    assert torch.equal(cell_value(mem, s, (10, -2))[1], torch.zeros(4))  # outside the box
    assert s.num_feature_rows == 2


def test_a_box_kept_for_several_classes_is_written_once():
    mem = ImplicitObjectMemory(feature_dim=4, depth_tolerance=0.5)
    s = mem.init_state()
    # box X = columns 0..1, box Y = column 1..2; X is output three times (three classes above tau_s, one feature
    # each as a class-specific head would give), Y once. Written once each, X as its best-scoring detection (a):
    # cell (10, 0) (column 1) holds (a + b) / 2 -- X and Y one pixel each -- not (3-fold X + b) / 4
    x, y = [0.0, 0.0, 2.0, 2.0], [1.0, 0.0, 3.0, 2.0]
    o = obs([[9.0] * 4, a.tolist(), b.tolist(), [7.0] * 4], [0.5, 0.9, 0.8, 0.6], boxes=[x, x, y, x])
    mem.write([s], depth1(), K1, POSE1, [o])
    assert torch.allclose(cell_value(mem, s, (10, 1))[1], a)  # column 0: X only, its best class's feature
    assert torch.allclose(cell_value(mem, s, (10, 0))[1], (a + b) / 2)
    assert torch.allclose(cell_value(mem, s, (10, -1))[1], b)
    # a tie keeps the first; distinct boxes are all written
    s2 = mem.init_state()
    mem.write([s2], depth1(), K1, POSE1, [obs([a.tolist(), b.tolist()], [0.7, 0.7], boxes=[x, x])])
    assert torch.allclose(cell_value(mem, s2, (10, 1))[1], a)


def test_an_episodes_part_and_the_scene_without_it():
    """difference(): what was written since a copy; subtract(): the scene without that part -- equal, cell by
    cell, to the memory written by the other frames alone."""
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state()
    frame_a = obs([a.tolist()], [0.9], masks=[mask((0, 0), (1, 0))])  # column 0
    frame_b = obs([b.tolist()], [0.9], masks=[mask((0, 1), (0, 2))])  # columns 1, 2
    d_far = depth1()
    d_far[0, :, 3] = 0.0  # episode 1 has no return in column 3
    mem.write([s], d_far, K1, POSE1, [frame_a])  # "episode 1"
    start = s.clone()
    mem.write([s], depth1(), K1, POSE1, [frame_b])  # "episode 2"
    part = s.difference(start)
    # the part: one view of every column, b on columns 1 and 2
    assert part.num_cells == 4 and sorted(part.counts[:4].tolist()) == [1, 1, 1, 1]
    assert torch.allclose(cell_value(mem, part, (10, 0))[1], b)  # F: the average over the cell's object pixels
    assert torch.allclose(cell_value(mem, part, (10, -1))[1], b)
    assert part.num_feature_rows == 2
    # the scene without episode 2 is episode 1 alone
    only_a = mem.init_state()
    mem.write([only_a], d_far, K1, POSE1, [frame_a])
    without = s.subtract(part)
    for c in range(4):
        got, want = cell_value(mem, without, COL_CELL[c]), cell_value(mem, only_a, COL_CELL[c])
        if want is None:  # column 3: seen only in episode 2 -> no view, nothing stored
            assert got[2] == 0 and torch.equal(got[1], torch.zeros(4))
        else:
            assert got[2] == want[2] and torch.allclose(got[1], want[1])
    z = mem.read([without], depth1(), K1, POSE1, [(2, 4)])[0]
    assert torch.allclose(z[0, :, 0, 0], a) and torch.equal(z[0, :, :, 1:], torch.zeros(4, 2, 3))
    # the scene is unchanged; and the other way round: without episode 1 (a part that starts empty)
    assert s.counts[: s.num_cells].sum() == 7
    without_a = s.subtract(start.difference(mem.init_state()))
    assert torch.allclose(cell_value(mem, without_a, (10, 0))[1], b) and cell_value(mem, without_a, (10, 1))[2] == 1
    assert torch.equal(cell_value(mem, without_a, (10, 1))[1], torch.zeros(4))
    # misuse
    with pytest.raises(ValueError, match="not an earlier copy"):
        start.difference(s)
    other = mem.init_state()
    mem.write([other], depth1(), K1, pose_from_xyz_theta(0.0, 100.0, 1.0, 0.0)[None], [ObjectObservations.empty(4)])
    with pytest.raises(ValueError, match="cells this state never observed"):
        s.subtract(other)


def render_wall(pose, K, H, W, wall_x=2.1):
    """Depth of the plane x = wall_x seen from ``pose`` (ray-plane intersection written out by hand)."""
    R, t = pose[:3, :3].double(), pose[:3, 3].double()
    Kinv = torch.linalg.inv(K.double())
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    rays_cam = torch.stack([u, v, torch.ones_like(u)], -1) @ Kinv.T  # z = 1: scaling gives z-depth
    rays = rays_cam @ R.T
    depth = (wall_x - t[0]) / rays[..., 0]
    points = t + depth[..., None] * rays
    return depth.float(), points


def test_two_views_of_the_same_object_write_the_same_cells():
    # object = patch of the wall x = 2.1 with y in [-0.35, 0.35], z in [0.5, 1.5] -> cells (10, -2..1)
    H, W = 48, 64
    K = torch.tensor([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])
    poses = [pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0), pose_from_xyz_theta(0.4, -1.0, 1.2, math.atan2(1.0, 1.7))]
    mem = ImplicitObjectMemory(feature_dim=4)
    written = []
    for pose in poses:
        depth, pts = render_wall(pose, K, H, W)
        m = (pts[..., 1].abs() <= 0.35) & (pts[..., 2] >= 0.5) & (pts[..., 2] <= 1.5)
        assert m.sum() > 50
        s = mem.init_state()
        mem.write([s], depth[None], K[None], pose[None], [obs([a.tolist()], [0.9], masks=[m])])
        have = s.feature_index[: s.num_cells] >= 0
        written.append(sorted(map(tuple, s.cells()[have].tolist())))
    assert written[0] == written[1] == [(10, -2), (10, -1), (10, 0), (10, 1)]


def test_read_at_feature_resolution():
    # 8 x 16 image, fx = fy = 10, cx = 7.5, cy = 3.5, depth 2.1, same pose: column u -> y = -0.21 (u - 7.5)
    # -> j = floor(-1.05 (u - 7.5)) = 7, 6, ..., -8: one cell per column.  Object u (one-hot feature e_u)
    # covers column u.  Feature map 2 x 4 (stride 4): feature column u' samples depth at image column 4u' + 2 and
    # its ray passes image coordinate 4u' + 1.5 -> j = floor(-1.05 (4u' - 6)) = 6, 2, -3, -7, i.e. the cells of
    # image columns 1, 5, 10, 14.
    H, W = 8, 16
    K = torch.tensor([[[10.0, 0.0, 7.5], [0.0, 10.0, 3.5], [0.0, 0.0, 1.0]]])
    mem = ImplicitObjectMemory(feature_dim=16)
    s = mem.init_state()
    masks = torch.zeros(16, H, W, dtype=torch.bool)
    for u in range(16):
        masks[u, :, u] = True
    o = ObjectObservations(torch.eye(16), torch.full((16,), 0.9), masks=masks)
    depth = torch.full((1, H, W), 2.1)
    mem.write([s], depth, K, POSE1, [o])
    assert s.num_cells == 16
    z = mem.read([s], depth, K, POSE1, [(2, 4), (8, 16)])
    assert z[0].shape == (1, 16, 2, 4) and z[1].shape == (1, 16, 8, 16)
    got = z[0][0].argmax(dim=0)  # which one-hot feature each feature pixel read
    assert got.tolist() == [[1, 5, 10, 14], [1, 5, 10, 14]]
    assert torch.allclose(z[0][0].sum(dim=0), torch.ones(2, 4))
    assert torch.equal(z[1][0].argmax(dim=0), torch.arange(16).expand(8, 16))
    # the depth sample of feature column 1 is image column 6; making it invalid zeroes that feature column only
    depth2 = depth.clone()
    depth2[0, :, 6] = 0.0
    z = mem.read([s], depth2, K, POSE1, [(2, 4)])[0]
    assert torch.equal(z[0, :, :, 1], torch.zeros(16, 2)) and z[0, :, :, [0, 2, 3]].abs().sum() > 0


def test_projected_read_is_the_read_projected_per_pixel():
    # W_m z_m computed once per cell (read_projected) against W_m applied to every pixel of read's maps: two streams,
    # a frame each written with random boxes, read at three map sizes (one not dividing the image), one frame of the
    # read without a finite pose; with autograd the same values, and W_m's gradient flows
    gen = torch.Generator().manual_seed(0)
    H, W = 24, 32
    K = torch.tensor([[[20.0, 0.0, 15.5], [0.0, 20.0, 11.5], [0.0, 0.0, 1.0]]]).expand(2, 3, 3)
    poses = torch.stack([pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0), pose_from_xyz_theta(0.3, -0.2, 1.0, 0.4)])
    mem = ImplicitObjectMemory(feature_dim=6, score_thresh=0.0)
    states = [mem.init_state(), mem.init_state()]
    depth = 1.0 + 4.0 * torch.rand(2, H, W, generator=gen)
    depth[:, :3, :5] = 0.0
    boxes = torch.tensor([[0.0, 0.0, 16.0, 24.0], [8.0, 4.0, 32.0, 20.0], [20.0, 0.0, 30.0, 10.0]])
    observations = [ObjectObservations(torch.randn(3, 6, generator=gen), torch.ones(3), boxes=boxes) for _ in range(2)]
    mem.write(states, depth, K, poses, observations)
    read_depth = depth.flip(-1)
    read_poses = poses.clone()
    read_poses[1, 0, 3] = float("nan")
    sizes = [(6, 8), (3, 4), (5, 7)]
    weight = torch.randn(5, 6, generator=gen)
    maps = mem.read(states, read_depth, K, poses, sizes)
    with torch.no_grad():
        projected = mem.read_projected(states, read_depth, K, poses, sizes, weight)
    for z, p in zip(maps, projected):
        assert p.shape == (2, 5) + z.shape[-2:]
        assert torch.allclose(p, torch.einsum("dc,bchw->bdhw", weight, z), atol=1e-6)
        assert z.abs().sum() > 0
    w = weight.clone().requires_grad_(True)
    tracked = mem.read_projected(states, read_depth, K, poses, sizes, w)
    assert all(torch.equal(a, b) for a, b in zip(tracked, projected))
    sum(t.sum() for t in tracked).backward()
    want = sum(z.sum(dim=(0, 2, 3)) for z in maps)  # d/dW of the sum of W z over every pixel: the sum of z
    assert torch.allclose(w.grad, want.expand(5, 6), atol=1e-5)
    # the frame without a finite pose reads nothing
    bad = mem.read_projected(states, read_depth, K, read_poses, sizes, weight)
    assert all(torch.equal(b[1], torch.zeros_like(b[1])) for b in bad) and all(torch.equal(a[0], b[0]) for a, b in
                                                                               zip(bad, projected))


def test_batch_of_streams_and_shared_states_apply_in_order():
    mem = ImplicitObjectMemory(feature_dim=4)
    frames = [
        (depth1(), POSE1, obs([a.tolist()], [0.9], masks=[mask((0, 0))])),
        (depth1(2.5), POSE1, obs([b.tolist()], [0.9], masks=[mask((1, 2), (0, 1))])),
        (depth1(), pose_from_xyz_theta(0.3, 0.1, 1.0, 0.2)[None], obs([(a + b).tolist()], [0.9], masks=[mask((1, 3))])),
    ]
    # reference: element-by-element writes
    r1, r2 = mem.init_state(), mem.init_state()
    for st, (d, p, o) in zip([r1, r2, r1], frames):
        mem.write([st], d, K1, p, [o])
    # batched: states [s1, s2, s1]
    s1, s2 = mem.init_state(), mem.init_state()
    mem.write([s1, s2, s1], torch.cat([f[0] for f in frames]), K1.expand(3, 3, 3), torch.cat([f[1] for f in frames]),
              [f[2] for f in frames])
    for ref, got in ((r1, s1), (r2, s2)):
        for k, v in ref.state_dict().items():
            assert (torch.equal(v, got.state_dict()[k]) if torch.is_tensor(v) else v == got.state_dict()[k]), k
    z = mem.read([s1, s2], torch.cat([depth1(), depth1(2.5)]), K1.expand(2, 3, 3), POSE1.expand(2, 4, 4), [(2, 4), (1, 2)])
    zr = [mem.read([r], d, K1, POSE1, [(2, 4), (1, 2)]) for r, d in ((r1, depth1()), (r2, depth1(2.5)))]
    assert torch.equal(z[0], torch.cat([zr[0][0], zr[1][0]])) and torch.equal(z[1], torch.cat([zr[0][1], zr[1][1]]))


def test_states_must_match_the_memory():
    mem = ImplicitObjectMemory(feature_dim=4)
    other = ImplicitObjectMemory(feature_dim=8)
    with pytest.raises(ValueError):
        mem.write([other.init_state()], depth1(), K1, POSE1, [ObjectObservations.empty(4)])
    with pytest.raises(ValueError):
        mem.read([mem.init_state(), mem.init_state()], depth1(), K1, POSE1, [(2, 4)])
    with pytest.raises(ValueError):
        ObjectObservations(torch.zeros(2, 4), torch.zeros(2))  # neither masks nor boxes
    assert mem.out_dim == 4 and isinstance(mem.init_state(), MemoryState)


def test_box_median_is_the_lower_median():
    # box over columns 0-1: depths 2.1, 2.1 (column 0) and 5.1, 5.1 (column 1) -> lower median 2.1 keeps column 0.
    # column 1 at 5.1 m: x = 5.1 -> i = 25; y = -0.51 (1 - 1.5) = 0.255 -> j = 1
    mem = ImplicitObjectMemory(feature_dim=4, depth_tolerance=0.5)
    s = mem.init_state()
    d = depth1()
    d[0, :, 1] = 5.1
    mem.write([s], d, K1, POSE1, [obs([a.tolist()], [0.9], boxes=[[0.0, 0.0, 2.0, 2.0]])])
    assert torch.allclose(cell_value(mem, s, (10, 1))[1], a)
    assert cell_value(mem, s, (25, 1))[2] == 1 and torch.equal(cell_value(mem, s, (25, 1))[1], torch.zeros(4))
    assert s.num_feature_rows == 1


def test_growth_keeps_earlier_cells_through_writes():
    mem = ImplicitObjectMemory(feature_dim=4)
    s = mem.init_state()
    o = obs([a.tolist()], [0.9], masks=[mask((0, 0), (1, 1))])
    mem.write([s], depth1(), K1, POSE1, [o])
    before = mem.read([s], depth1(), K1, POSE1, [(2, 4)])[0].clone()
    # 100 frames elsewhere (4 new cells and 2 new feature rows each): both tables grow past their capacity
    B = 100
    poses = pose_from_xyz_theta(torch.arange(B) * 10.0 + 10.0, torch.zeros(B), torch.ones(B), torch.zeros(B))
    mem.write([s] * B, depth1().expand(B, 2, 4), K1.expand(B, 3, 3), poses, [o] * B)
    assert s.num_cells == 4 + 4 * B and s.num_feature_rows == 2 + 2 * B
    assert s.cells()[:4].tolist() == [[10, -2], [10, -1], [10, 0], [10, 1]]  # rows of the first frame unchanged
    assert torch.equal(mem.read([s], depth1(), K1, POSE1, [(2, 4)])[0], before)


def test_occupancy_gate_reads_only_cells_that_held_an_object_in_enough_of_their_views():
    """Four views of the strip; object A in column 0 in all four, B in column 1 in one, C in column 2 in two.
    W / V: column 0 4/4, column 1 1/4, column 2 2/4, column 3 (no object) 0/4. (The benchmark's gated memory, a
    subclass of the plugin's through its read and write hooks.)"""
    from embodied_bench.diagnostics import OccupancyGatedObjectMemory

    gated = OccupancyGatedObjectMemory(0.5, feature_dim=4, score_thresh=0.3)
    plain = ImplicitObjectMemory(feature_dim=4, score_thresh=0.3)
    s, p = gated.init_state(), plain.init_state()
    c = torch.tensor([3.0, 0.0, 1.0, 1.0])
    for view in range(4):
        objects = [(a, mask((0, 0), (1, 0)))]
        if view == 0:
            objects.append((b, mask((0, 1), (1, 1))))
        if view in (1, 2):
            objects.append((c, mask((0, 2), (1, 2))))
        o = obs([f.tolist() for f, _ in objects], [0.9] * len(objects), masks=[m for _, m in objects])
        gated.write([s], depth1(), K1, POSE1, [o])
        plain.write([p], depth1(), K1, POSE1, [o])
    row = s.feature_index[s.lookup(cell_keys(torch.tensor([COL_CELL[0], COL_CELL[1], COL_CELL[2]])))]
    assert s.aux["object_views"][row].tolist() == [4.0, 1.0, 2.0]  # W counted per view
    z = gated.read([s], depth1(), K1, POSE1, [(2, 4)])[0][0]
    zp = plain.read([p], depth1(), K1, POSE1, [(2, 4)])[0][0]
    # the gate at 1/2: column 0 (4/4) and column 2 (2/4, at the fraction) read M / V as without it; column 1 (1/4)
    # reads zeros, as column 3 does
    torch.testing.assert_close(z[:, :, 0], a[:, None].expand(4, 2))
    torch.testing.assert_close(z[:, :, 2], (2 * c / 4)[:, None].expand(4, 2))
    torch.testing.assert_close(zp[:, :, 1], (b / 4)[:, None].expand(4, 2))
    assert torch.equal(z[:, :, 1], torch.zeros(4, 2)) and torch.equal(z[:, :, 3], torch.zeros(4, 2))
    torch.testing.assert_close(z[:, :, [0, 2]], zp[:, :, [0, 2]])
    # decay keeps W / V: V 4 -> 2, W 2 -> 1 in column 2, still read
    gated.decay(s, 0.5)
    assert s.aux["object_views"][row].tolist() == [2.0, 0.5, 1.0]
    z = gated.read([s], depth1(), K1, POSE1, [(2, 4)])[0][0]
    torch.testing.assert_close(z[:, :, 2], (2 * c / 4)[:, None].expand(4, 2))
    assert torch.equal(z[:, :, 1], torch.zeros(4, 2))
    # saved and loaded with its W
    again = gated.init_state().load_state_dict(s.state_dict())
    assert torch.equal(gated.read([again], depth1(), K1, POSE1, [(2, 4)])[0], gated.read([s], depth1(), K1, POSE1,
                                                                                        [(2, 4)])[0])
    with pytest.raises(ValueError, match=r"min_occupancy must be in \[0, 1\]"):
        OccupancyGatedObjectMemory(1.5, feature_dim=4)
