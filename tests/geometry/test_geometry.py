"""Geometry against hand-computed cases (detic_memory.geometry)."""
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from detic_memory import geometry as G
from detic_memory.memory import grid as cells_index


def strip_K():
    # 4 x 2 image, fx = fy = 10, cx = 1.5, cy = 0.5
    return torch.tensor([[10.0, 0.0, 1.5], [0.0, 10.0, 0.5], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------- back-projection
def test_fronto_parallel_plane_camera_frame():
    # depth 2: X = 2 (u - 1.5) / 10, Y = 2 (v - 0.5) / 10, Z = 2
    pts = G.backproject_depth(torch.full((2, 4), 2.0), strip_K())
    assert pts.shape == (2, 4, 3)
    X = torch.tensor([-0.3, -0.1, 0.1, 0.3])
    assert torch.allclose(pts[0, :, 0], X) and torch.allclose(pts[1, :, 0], X)
    assert torch.allclose(pts[:, 0, 1], torch.tensor([-0.1, 0.1]))
    assert torch.allclose(pts[..., 2], torch.full((2, 4), 2.0))


def test_fronto_parallel_plane_lands_in_known_cells():
    # camera at (0,0,1) looking along world +x; depth 2.1 -> world x = 2.1 (cell 10); world y = -X_cam:
    # u = 0..3 -> y = 0.315, 0.105, -0.105, -0.315 -> j = 1, 0, -1, -2
    pose = G.pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)
    depth = torch.full((1, 2, 4), 2.1)
    grid = cells_index.GroundGrid(0.2, "z")
    keys, valid = grid.pixel_cells(depth, strip_K()[None], pose[None])
    assert valid.all()
    cells = cells_index.decode_cell_keys(keys[0])
    expected_row = torch.tensor([[10, 1], [10, 0], [10, -1], [10, -2]])
    assert torch.equal(cells[0], expected_row) and torch.equal(cells[1], expected_row)
    seen = grid.seen_cells(depth, strip_K()[None], pose[None])[0]
    assert torch.equal(seen, torch.tensor([[10, -2], [10, -1], [10, 0], [10, 1]]))
    # world points by hand: z = 1 - Y_cam, Y_cam = 2.1 (v - 0.5) / 10 -> rows z = 1.105, 0.895
    pts = G.backproject_depth(depth[0], strip_K(), pose)
    assert torch.allclose(pts[:, 0, 2], torch.tensor([1.105, 0.895]))
    assert torch.allclose(pts[0, :, 1], torch.tensor([0.315, 0.105, -0.105, -0.315]))


def test_frame_slots_by_hand_near_and_far_from_the_world_origin():
    # a wide strip (fx = fy = 2): camera at (0, 0, 1) looking along +x, depth 2.1 -> i = 10; world y = -X_cam =
    # -2.1 (u - 1.5) / 2 = 1.575, 0.525, -0.525, -1.575 -> j = 7, 2, -3, -8; one pixel without a return. Then the same
    # camera 200 km away (i + 1,000,000: past 2^24 / the window's width, so the slots take their offsets first)
    K = torch.tensor([[2.0, 0.0, 1.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    depth = torch.full((1, 2, 4), 2.1)
    depth[0, 1, 3] = 0.0
    grid = cells_index.GroundGrid(0.2, "z")
    for x, di in ((0.0, 0), (200000.0, 1000000)):
        pose = G.pose_from_xyz_theta(x, 0.0, 1.0, 0.0)
        pc = grid.pixel_cell_coords(depth, K[None], pose[None], max_depth=10.0)
        fc = pc.frame_slots(0)
        assert torch.equal(cells_index.decode_cell_keys(fc.keys), torch.tensor([[10 + di, j] for j in (-8, -3, 2, 7)]))
        index = fc.index()
        assert index.tolist() == [3, 2, 1, 0, 3, 2, 1, -1]  # row-major pixels; the last has no return
        assert fc.slot.dtype == torch.int32 and int(fc.slot[7]) == fc.n_slots  # no return: slot n_slots
        assert torch.equal(fc.cell_slot.index_select(0, index[:7]), fc.slot[:7].long())  # cells' slots, in order
        assert bool((fc.cell_slot[1:] > fc.cell_slot[:-1]).all()) and int(fc.cell_slot.max()) < fc.n_slots
        keys, inverse = pc.frame_cells(0)
        assert torch.equal(keys, fc.keys) and torch.equal(inverse, index)


@pytest.mark.parametrize("max_depth", [10.0, None])
def test_feature_cell_coords_are_each_maps_pixel_cell_coords(max_depth):
    # several maps of one image in one PixelCells: each pixel's cell and validity as pixel_cell_coords gives it at its
    # own map's size (odd sizes, one not dividing the image), a frame without a finite pose, far and invalid depths
    gen = torch.Generator().manual_seed(2)
    B, H, W = 3, 24, 30
    depth = 0.5 + 12.0 * torch.rand(B, H, W, generator=gen)
    depth[:, 0, :4] = torch.tensor([0.0, -1.0, float("nan"), float("inf")])
    K = torch.tensor([[25.0, 0.3, 14.5], [0.0, 24.0, 11.5], [0.0, 0.0, 1.0]]).expand(B, 3, 3).clone()
    pose = torch.stack([G.pose_from_xyz_theta(float(i), 2.0 - i, 1.0, 0.7 * i) for i in range(B)])
    pose[2, 1, 1] = float("nan")
    grid = cells_index.GroundGrid(0.2, "z")
    sizes = [(8, 10), (3, 5), (5, 7), (1, 1)]
    pc = grid.feature_cell_coords(depth, K, pose, sizes, max_depth=max_depth)
    parts = [grid.pixel_cell_coords(depth, K, pose, size=s, max_depth=max_depth) for s in sizes]
    assert pc.shape == (B, 1, sum(h * w for h, w in sizes))
    valid = torch.cat([p.valid.reshape(B, -1) for p in parts], dim=1)
    assert torch.equal(pc.valid[:, 0], valid) and not bool(valid[2].any()) and bool(valid[:2].any())
    for name in ("ci", "cj"):
        want = torch.cat([getattr(p, name).reshape(B, -1) for p in parts], dim=1)
        assert torch.equal(getattr(pc, name)[:, 0][valid], want[valid])
    keys = torch.cat([p.keys().reshape(B, -1) for p in parts], dim=1)
    for b in range(B):
        fc = pc.frame_slots(b)
        assert torch.equal(fc.keys, torch.unique(keys[b][valid[b]]))
        index = fc.index()
        assert torch.equal(fc.keys[index[valid[b]]], keys[b][valid[b]]) and bool((index[~valid[b]] == -1).all())


def test_known_rotation_and_translation_move_cells():
    # heading 90 deg at (1, 2, 1): forward = +y, right = +x, down = -z.
    # world x = 1 + X_cam = 0.685, 0.895, 1.105, 1.315 -> i = 3, 4, 5, 6; world y = 2 + 2.1 = 4.1 -> j = 20
    pose = G.pose_from_xyz_theta(1.0, 2.0, 1.0, math.pi / 2)
    depth = torch.full((1, 2, 4), 2.1)
    keys, valid = cells_index.GroundGrid(0.2, "z").pixel_cells(depth, strip_K()[None], pose[None])
    cells = cells_index.decode_cell_keys(keys[0, 0])
    assert torch.equal(cells, torch.tensor([[3, 20], [4, 20], [5, 20], [6, 20]]))
    pts = G.backproject_depth(depth[0], strip_K(), pose)
    assert torch.allclose(pts[0, :, 0], torch.tensor([0.685, 0.895, 1.105, 1.315]), atol=1e-6)
    assert torch.allclose(pts[0, :, 1], torch.full((4,), 4.1), atol=1e-6)


def test_cell_size_and_up_axis():
    # same camera, cell 0.5 m: x = 2.1 -> i = 4; y = 0.315, 0.105, -0.105, -0.315 -> j = 0, 0, -1, -1
    pose = G.pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)
    depth = torch.full((1, 2, 4), 2.1)
    keys, _ = cells_index.GroundGrid(0.5, "z").pixel_cells(depth, strip_K()[None], pose[None])
    assert torch.equal(cells_index.decode_cell_keys(keys[0, 0]), torch.tensor([[4, 0], [4, 0], [4, -1], [4, -1]]))
    # y-up world: ground plane (x, z). Identity pose (OpenCV camera = world): x = X_cam, z = 2.1 -> i, j = floor(x/.2), 10
    eye = torch.eye(4)[None]
    keys, _ = cells_index.GroundGrid(0.2, "-y").pixel_cells(depth, strip_K()[None], eye)
    assert torch.equal(cells_index.decode_cell_keys(keys[0, 0]), torch.tensor([[-2, 10], [-1, 10], [0, 10], [1, 10]]))
    assert G.parse_up_axis("-y") == (1, -1, (0, 2))
    with pytest.raises(ValueError):
        G.parse_up_axis("w")


def test_invalid_depth_is_no_return():
    d = torch.tensor([0.0, -1.0, float("nan"), float("inf"), float("-inf"), 10.0, 10.01, 5.0])
    assert G.valid_depth_mask(d, 10.0).tolist() == [False, False, False, False, False, True, False, True]
    assert G.valid_depth_mask(d, None).tolist() == [False, False, False, False, False, True, True, True]
    depth = torch.tensor([[[2.1, 0.0, float("nan"), 20.0], [2.1, -3.0, float("inf"), 2.1]]])
    pose = G.pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0)
    keys, valid = cells_index.GroundGrid().pixel_cells(depth, strip_K()[None], pose[None], max_depth=10.0)
    assert valid[0].tolist() == [[True, False, False, False], [True, False, False, True]]
    # a non-finite pose makes every pixel invalid
    bad = pose.clone()
    bad[0, 3] = float("nan")
    _, valid = cells_index.GroundGrid().pixel_cells(depth, strip_K()[None], bad[None], max_depth=10.0)
    assert not valid.any()


# ---------------------------------------------------------------------------------------------- feature resolution
def test_scale_intrinsics_by_hand():
    K = torch.tensor([[500.0, 0.0, 319.5], [0.0, 400.0, 239.5], [0.0, 0.0, 1.0]])
    K8 = G.scale_intrinsics(K, (480, 640), (60, 80))
    # fx' = 500/8, cx' = (319.5 + 0.5)/8 - 0.5 = 39.5 (image centre -> feature-map centre)
    assert torch.allclose(K8, torch.tensor([[62.5, 0.0, 39.5], [0.0, 50.0, 29.5], [0.0, 0.0, 1.0]]))
    # non-integer ratio (stride-64 level of a 480-row image has 8 rows): fy' = 400 * 8/480, cy' = 240*8/480 - .5
    K64 = G.scale_intrinsics(K, (480, 640), (8, 10))
    assert torch.allclose(K64[1], torch.tensor([0.0, 400 * 8 / 480, 3.5]))
    assert G.scale_intrinsics(K, (480, 640), (480, 640)) is K


def test_scaled_intrinsics_follow_pixel_centre_convention():
    # the ray through feature pixel u' is the image ray through u = (u' + 0.5) * W / w - 0.5
    K = torch.tensor([[300.0, 0.0, 100.3], [0.0, 280.0, 70.9], [0.0, 0.0, 1.0]])
    Ks = G.scale_intrinsics(K, (150, 200), (30, 25))
    pts = torch.tensor([[0.3, -0.2, 2.0], [-1.0, 0.5, 4.0]])
    uv, _ = G.project_points(pts, K)
    uvs, _ = G.project_points(pts, Ks)
    assert torch.allclose(uvs[:, 0], (uv[:, 0] + 0.5) * 25 / 200 - 0.5, atol=1e-4)
    assert torch.allclose(uvs[:, 1], (uv[:, 1] + 0.5) * 30 / 150 - 0.5, atol=1e-4)


def test_sample_depth_nearest():
    H, W = 16, 24
    depth = (torch.arange(H)[:, None] * 100 + torch.arange(W)[None, :]).float()
    d = G.sample_depth_nearest(depth, (2, 3))  # stride 8: image pixel 8k + 4
    assert d.tolist() == [[404.0, 412.0, 420.0], [1204.0, 1212.0, 1220.0]]
    # 15 rows -> 8 rows: floor((2i + 1) * 15 / 16) = 0, 2, 4, 6, 8, 10, 12, 14
    d = G.sample_depth_nearest(torch.arange(15.0)[:, None].expand(15, 4), (8, 4))
    assert d[:, 0].tolist() == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0]


# ---------------------------------------------------------------------------------------------- keys
def test_cell_keys_roundtrip_and_order():
    cells = torch.tensor([[-5, 7], [-5, -7], [0, 0], [3, -1], [3, 2], [-(2**29), 2**29]])
    keys = cells_index.cell_keys(cells)
    assert (keys >= 0).all()
    assert torch.equal(cells_index.decode_cell_keys(keys), cells)
    order = torch.argsort(keys)
    lex = sorted(range(len(cells)), key=lambda k: tuple(cells[k].tolist()))
    assert order.tolist() == lex
    assert len(set(keys.tolist())) == len(cells)


# ---------------------------------------------------------------------------------------------- pose conventions
def test_pose_from_xyz_theta_axes():
    T = G.pose_from_xyz_theta(1.0, 2.0, 0.5, 0.0)
    R = T[:3, :3]
    assert torch.allclose(R @ torch.tensor([0.0, 0.0, 1.0]), torch.tensor([1.0, 0.0, 0.0]))  # forward = +x
    assert torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, -1.0, 0.0]))  # right = -y
    assert torch.allclose(R @ torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, -1.0]))  # down = -z
    assert torch.allclose(T[:3, 3], torch.tensor([1.0, 2.0, 0.5]))
    assert abs(torch.det(R).item() - 1) < 1e-6
    Tb = G.pose_from_xyz_theta(torch.zeros(3), torch.zeros(3), torch.zeros(3), torch.tensor([0.0, math.pi / 2, math.pi]))
    assert Tb.shape == (3, 4, 4)
    fwd = Tb[:, :3, 2]
    assert torch.allclose(fwd, torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]]), atol=1e-6)


def test_quaternion_xyzw():
    s = math.sqrt(0.5)
    R = G.quaternion_xyzw_to_matrix(torch.tensor([0.0, 0.0, s, s]))  # +90 deg about z
    assert torch.allclose(R, torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), atol=1e-6)
    assert torch.allclose(G.quaternion_xyzw_to_matrix(torch.tensor([0.0, 0.0, 0.0, 2.0])), torch.eye(3))


def test_habitat_conversion():
    # identity Habitat rotation: the Habitat camera looks along world -z (y up).  In our z-up world that is +y;
    # image down is world -z; image right is +x.  Position (1, 2, 3)_hab -> (1, -3, 2).
    T = G.habitat_to_opencv_pose(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 0.0, 0.0, 1.0]))
    R = T[:3, :3]
    assert torch.allclose(R @ torch.tensor([0.0, 0.0, 1.0]), torch.tensor([0.0, 1.0, 0.0]))
    assert torch.allclose(R @ torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, -1.0]))
    assert torch.allclose(R @ torch.tensor([1.0, 0.0, 0.0]), torch.tensor([1.0, 0.0, 0.0]))
    assert torch.allclose(T[:3, 3], torch.tensor([1.0, -3.0, 2.0]))
    # yaw +90 deg about Habitat's y (turn left): looks along -x_hab -> our -x
    s = math.sqrt(0.5)
    T = G.habitat_to_opencv_pose(torch.zeros(3), torch.tensor([0.0, s, 0.0, s]))
    assert torch.allclose(T[:3, :3] @ torch.tensor([0.0, 0.0, 1.0]), torch.tensor([-1.0, 0.0, 0.0]), atol=1e-6)
    # keep the y-up world: camera axis flip only
    T = G.habitat_to_opencv_pose(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 0.0, 0.0, 1.0]), z_up=False)
    assert torch.allclose(T[:3, :3], torch.diag(torch.tensor([1.0, -1.0, -1.0])))
    assert torch.allclose(T[:3, 3], torch.tensor([1.0, 2.0, 3.0]))


def test_intrinsics_from_fov():
    K = G.intrinsics_from_fov(90.0, 640, 480)
    assert torch.allclose(K, torch.tensor([[320.0, 0.0, 319.5], [0.0, 320.0, 239.5], [0.0, 0.0, 1.0]]))


# ---------------------------------------------------------------------------------------------- property-based
@st.composite
def camera_and_depth(draw):
    H = draw(st.integers(2, 6))
    W = draw(st.integers(2, 6))
    fx = draw(st.floats(20.0, 1000.0))
    fy = draw(st.floats(20.0, 1000.0))
    cx = draw(st.floats(-0.5, W - 0.5))
    cy = draw(st.floats(-0.5, H - 0.5))
    q = draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: sum(a * a for a in v) > 0.1))
    t = draw(st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3))
    depth = draw(st.lists(st.floats(0.05, 50.0), min_size=H * W, max_size=H * W))
    return H, W, (fx, fy, cx, cy), q, t, depth


@settings(max_examples=60, deadline=None)
@given(camera_and_depth())
def test_backproject_then_project_returns_pixel(sample):
    H, W, (fx, fy, cx, cy), q, t, depth = sample
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = G.quaternion_xyzw_to_matrix(torch.tensor(q, dtype=torch.float64))
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    d = torch.tensor(depth, dtype=torch.float64).view(H, W)
    pts = G.backproject_depth(d, K, T)
    uv, z = G.project_points(pts, K, T)
    u, v = G.pixel_grid(H, W, dtype=torch.float64)
    assert torch.allclose(uv[..., 0], u, atol=1e-6) and torch.allclose(uv[..., 1], v, atol=1e-6)
    assert torch.allclose(z, d, rtol=1e-9, atol=1e-9)
    # the ground-plane cells from pixel_cells agree with flooring the back-projected points
    keys, valid = cells_index.GroundGrid(0.2, "z").pixel_cells(d[None], K[None], T[None])
    assert valid.all()
    floor_cells = torch.floor(pts[..., :2] / 0.2).to(torch.int64)
    mismatch = (cells_index.decode_cell_keys(keys[0]) != floor_cells).any(dim=-1)
    # exact except for points within rounding distance of a cell boundary
    near = ((pts[..., :2] / 0.2) - torch.round(pts[..., :2] / 0.2)).abs().min(dim=-1).values < 1e-9
    assert not (mismatch & ~near).any()


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 8), st.integers(1, 8), st.integers(1, 12), st.integers(1, 12),
)
def test_scaled_intrinsics_roundtrip(h, w, sh, sw):
    # a pixel centre of the feature map and its image position project to each other through K and K'
    H, W = h * sh, w * sw
    K = torch.tensor([[50.0, 0.0, (W - 1) / 2 + 0.3], [0.0, 60.0, (H - 1) / 2 - 0.2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    Ks = G.scale_intrinsics(K, (H, W), (h, w))
    u, v = G.pixel_grid(h, w, dtype=torch.float64)
    rays = G.backproject_depth(torch.ones(h, w, dtype=torch.float64), Ks)
    uv, _ = G.project_points(rays, K)
    assert torch.allclose(uv[..., 0], (u + 0.5) * sw - 0.5, atol=1e-9)
    assert torch.allclose(uv[..., 1], (v + 0.5) * sh - 0.5, atol=1e-9)


def test_cells_of_points_and_cell_centres():
    grid = cells_index.GroundGrid(0.2, "z")
    cells, ok = grid.cells_of(torch.tensor([[0.31, -0.05, 7.0], [-0.2, 0.39, 0.0], [float("nan"), 0.0, 0.0]]))
    assert cells[:2].tolist() == [[1, -1], [-1, 1]] and ok.tolist() == [True, True, False]
    assert torch.allclose(grid.cell_centers(torch.tensor([[1, -1]])), torch.tensor([[0.3, -0.1]]))


def test_one_camera_check_with_one_tolerance():
    """camera_problem: the pinhole K (finite, fx fy > 0, last row 0 0 1), the rigid pose (finite, last row 0 0 0 1,
    orthonormal, det +1) and the sizes, each within RIGID_TOLERANCE = 1e-3, whatever holds them."""
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    pose = np.eye(4)
    assert G.camera_problem(K, pose, (480, 640), (480, 640)) is None
    assert G.camera_problem(torch.tensor(K), torch.tensor(pose)) is None  # tensors as well
    inside, outside = K.copy(), K.copy()
    inside[2, 0], outside[2, 0] = 0.9e-3, 1.1e-3
    assert G.camera_problem(inside) is None
    assert G.camera_problem(outside)[0] == "intrinsics" and "last row" in G.camera_problem(outside)[1]
    for rotation_error, expected in ((0.9e-3, None), (1.1e-3, "not orthonormal")):
        scaled = pose.copy()
        scaled[0, 0] = np.sqrt(1 + rotation_error)  # |R^T R - I| = rotation_error
        problem = G.camera_problem(pose=scaled)
        assert (problem is None) if expected is None else (problem[0] == "pose" and expected in problem[1])
    for row_error, fails in ((0.9e-3, False), (1.1e-3, True)):
        bottom = pose.copy()
        bottom[3, 2] = row_error
        assert (G.camera_problem(pose=bottom) is not None) == fails
    mirrored = pose.copy()
    mirrored[1, 1] = -1
    assert "determinant -1" in G.camera_problem(pose=mirrored)[1]
    assert G.camera_problem(K, pose, (240, 640), (480, 640)) == (
        "depth", "is 640 x 240 (W x H), the image 640 x 480: depth must be aligned with the image")
    assert G.camera_problem(K, mirrored, (240, 640), (480, 640))[0] == "pose"  # the first problem found
