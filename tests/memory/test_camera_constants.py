"""The camera's constants made on the host (GroundGrid.camera_constants) and the frame's one upload
(to_device_together): the pixels' cells with them are the cells without them, bit for bit, and the upload gives back
every tensor as it was."""
import math

import torch

from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta
from detic_memory.memory.grid import GroundGrid, to_device_together


def _frame(B=2, H=24, W=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(B, H, W, generator=g) * 6
    depth[0, :3] = 0  # no return
    depth[-1, -2:] = float("nan")
    K = intrinsics_from_fov(90.0, W, H)[None].repeat(B, 1, 1)
    K[-1, 0, 0] *= 1.1  # another camera
    pose = torch.stack([pose_from_xyz_theta(1.0 + b, -2.0, 1.25, 0.3 * b) for b in range(B)])
    return depth, K, pose


def _same_cells(a, b):
    """The same pixels valid, the same cells there (a pixel without a return has meaningless coordinates: NaN for
    a NaN depth), and the same frame windows."""
    return (torch.equal(a.valid, b.valid) and torch.equal(a.ci[a.valid], b.ci[b.valid])
            and torch.equal(a.cj[a.valid], b.cj[b.valid]) and torch.equal(a._window_bounds(), b._window_bounds()))


def test_the_host_constants_give_the_cells_the_grid_computes_without_them():
    grid = GroundGrid(0.2, "z")
    depth, K, pose = _frame()
    H, W = depth.shape[-2:]
    sizes = [(3, 4), (2, 2), (1, 1)]
    for max_depth in (5.0, None, math.inf):
        plain = grid.pixel_cell_coords(depth, K, pose, max_depth=max_depth)
        camera = grid.camera_constants(K, pose, (H, W), max_depth, size=(H, W))
        assert _same_cells(grid.pixel_cell_coords(depth, K, pose, max_depth=max_depth, camera=camera), plain)
        plain = grid.feature_cell_coords(depth, K, pose, sizes, max_depth=max_depth)
        camera = grid.camera_constants(K, pose, (H, W), max_depth, sizes=sizes)
        assert _same_cells(grid.feature_cell_coords(depth, K, pose, sizes, max_depth=max_depth, camera=camera), plain)


def test_constants_made_for_another_map_are_not_used():
    grid = GroundGrid(0.2, "z")
    depth, K, pose = _frame()
    H, W = depth.shape[-2:]
    other = grid.camera_constants(K * 2, pose, (H, W), 5.0, size=(H, W))  # another frame's, same sizes
    assert other.matches((H, W), 5.0, torch.float32, size=(H, W))
    small = grid.camera_constants(K, pose, (H // 2, W // 2), 5.0, size=(H // 2, W // 2))  # another image size
    assert not small.matches((H, W), 5.0, torch.float32, size=(H, W))
    assert not other.matches((H, W), 4.0, torch.float32, size=(H, W))  # another depth limit
    plain = grid.pixel_cell_coords(depth, K, pose, max_depth=5.0)
    assert _same_cells(grid.pixel_cell_coords(depth, K, pose, max_depth=5.0, camera=small), plain)


def test_a_frame_without_a_finite_pose_has_no_return_with_the_host_constants():
    grid = GroundGrid(0.2, "z")
    depth, K, pose = _frame()
    pose[1, 0, 3] = float("inf")
    H, W = depth.shape[-2:]
    camera = grid.camera_constants(K, pose, (H, W), 5.0, size=(H, W))
    cells = grid.pixel_cell_coords(depth, K, pose, max_depth=5.0, camera=camera)
    assert not cells.valid[1].any() and cells.valid[0].any()


def test_one_upload_gives_back_every_tensor_as_it_was():
    parts = [torch.rand(2, 5, 7), torch.tensor([True, False, True]), torch.arange(5, dtype=torch.int64),
             torch.rand(3, 2, dtype=torch.float64), torch.rand(2, 3).t(), torch.zeros(0)]
    moved = to_device_together(parts, torch.device("cpu"))
    assert len(moved) == len(parts)
    for a, b in zip(parts, moved):
        assert b.dtype == a.dtype and b.shape == a.shape and b.is_contiguous() and torch.equal(a, b)
    # one buffer: every tensor a view of it
    assert len({t.untyped_storage().data_ptr() for t in moved if t.numel()}) == 1
