"""Sensor noise on the geometry (MODEL.MEMORY.NOISE, the paper's robustness experiment): the noise itself checked
against its definition, and a detector that writes where the noisy position puts the objects."""
import math

import pytest
import torch

from detic_memory.geometry import backproject_depth, perturb_depth_and_pose, pose_from_xyz_theta, rotation_about_axis
from embodied_bench.diagnostics import build_benchmark_model as build_model  # the oracle writes the wall

from helpers import cfg_with_oracle, wall_frame


def test_rotations_about_each_axis_by_hand():
    quarter = torch.tensor(math.pi / 2, dtype=torch.float64)
    e = torch.eye(3, dtype=torch.float64)
    # counter-clockwise looking down the axis: z takes x to y, x takes y to z, y takes z to x
    torch.testing.assert_close(rotation_about_axis(2, quarter) @ e[0], e[1])
    torch.testing.assert_close(rotation_about_axis(0, quarter) @ e[1], e[2])
    torch.testing.assert_close(rotation_about_axis(1, quarter) @ e[2], e[0])
    for axis in range(3):
        R = rotation_about_axis(axis, torch.tensor(0.3, dtype=torch.float64))
        torch.testing.assert_close(R @ R.T, e)
        torch.testing.assert_close(R @ e[axis], e[axis])  # the axis stays


def frames(B=4000, H=2, W=3):
    depth = torch.full((B, H, W), 2.0)
    depth[:, 0, 0] = 0.0  # no return
    theta = torch.linspace(-3.0, 3.0, B)
    pose = pose_from_xyz_theta(torch.linspace(-5, 5, B), torch.linspace(2, 3, B), torch.full((B,), 1.25), theta)
    return depth, pose, theta


def test_no_noise_changes_nothing():
    depth, pose, _ = frames(B=3)
    d, p = perturb_depth_and_pose(depth, pose)
    assert torch.equal(d, depth) and torch.equal(p, pose)


def test_depth_noise_has_the_asked_spread_and_keeps_missing_returns_missing():
    depth, pose, _ = frames()
    d, p = perturb_depth_and_pose(depth, pose, depth_std=0.1, generator=torch.Generator().manual_seed(1))
    assert torch.equal(p, pose)  # depth noise only
    assert (d[:, 0, 0] == 0).all()  # a pixel without a return keeps none
    diff = (d - depth)[:, 1:, :].flatten()  # 4000 x 3 pixels with a return
    assert abs(diff.mean().item()) < 0.005 and abs(diff.std().item() - 0.1) < 0.005
    # noise beyond the depth takes the return away (0), never to a negative depth
    near = torch.full((1, 50, 50), 0.05)
    d, _ = perturb_depth_and_pose(near, pose[:1], depth_std=1.0, generator=torch.Generator().manual_seed(2))
    assert (d >= 0).all() and 0.3 < (d == 0).float().mean().item() < 0.7
    # reproducible under the generator's seed, and not the same under another
    a, _ = perturb_depth_and_pose(depth, pose, depth_std=0.1, generator=torch.Generator().manual_seed(3))
    b, _ = perturb_depth_and_pose(depth, pose, depth_std=0.1, generator=torch.Generator().manual_seed(3))
    c, _ = perturb_depth_and_pose(depth, pose, depth_std=0.1, generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_position_and_heading_noise_move_the_robot_on_the_ground_and_turn_it_about_up():
    depth, pose, theta = frames()
    d, p = perturb_depth_and_pose(depth, pose, position_std=0.1, heading_std=0.01,
                                  generator=torch.Generator().manual_seed(5))
    assert torch.equal(d, depth)
    shift = p[:, :3, 3] - pose[:, :3, 3]
    assert torch.equal(shift[:, 2], torch.zeros(len(p)))  # the camera's height (z up) is the mounting's
    for axis in (0, 1):
        assert abs(shift[:, axis].mean().item()) < 0.01 and abs(shift[:, axis].std().item() - 0.1) < 0.005
    # the optical axis stays horizontal; its heading changes by the noise
    forward = p[:, :3, 2]
    assert forward[:, 2].abs().max() < 1e-6
    turn = torch.atan2(forward[:, 1], forward[:, 0]) - theta
    turn = torch.remainder(turn + math.pi, 2 * math.pi) - math.pi
    assert abs(turn.mean().item()) < 0.001 and abs(turn.std().item() - 0.01) < 0.0005
    # image down stays world down
    torch.testing.assert_close(p[:, :3, 1], pose[:, :3, 1])
    # a y-up world: the noise is on x and z, the height (y) stays
    _, p = perturb_depth_and_pose(depth, pose, position_std=0.1, up_axis="y",
                                  generator=torch.Generator().manual_seed(5))
    assert torch.equal(p[:, 1, 3], pose[:, 1, 3]) and not torch.equal(p[:, 2, 3], pose[:, 2, 3])


def test_bad_noise_settings_are_refused():
    depth, pose, _ = frames(B=2)
    with pytest.raises(ValueError, match="depth_std must be a finite number >= 0"):
        perturb_depth_and_pose(depth, pose, depth_std=-0.1)
    with pytest.raises(ValueError, match=r"expected depth \(B, H, W\) and pose \(B, 4, 4\)"):
        perturb_depth_and_pose(depth[0], pose)
    cfg = cfg_with_oracle("text_embedding", zero_shot=True)
    cfg.MODEL.MEMORY.NOISE.HEADING_STD = -1.0
    with pytest.raises(ValueError, match=r"MODEL.MEMORY.NOISE.HEADING_STD=-1.0 must be a finite number >= 0"):
        build_model(cfg)


def test_a_detector_with_position_noise_writes_where_the_noisy_pose_puts_the_wall():
    """The ground-truth box of the wall frame written (the text-embedding oracle): without noise its pixels' cells;
    with 1 m of position noise, the cells of the same pixels moved by the noise the detector's generator draws."""
    torch.manual_seed(0)
    item = wall_frame()
    clean = build_model(cfg_with_oracle("text_embedding", zero_shot=True)).eval()
    cfg = cfg_with_oracle("text_embedding", zero_shot=True)
    cfg.MODEL.MEMORY.NOISE.POSITION_STD = 1.0
    cfg.MODEL.MEMORY.NOISE.SEED = 7
    noisy = build_model(cfg).eval()
    with torch.no_grad():
        clean([dict(item)])
        noisy([dict(item)])
    # hand: the frame's pixels back-projected at the pose, shifted by the first draw of the seeded generator
    shift = torch.randn(1, 2, generator=torch.Generator().manual_seed(7), dtype=torch.float64)[0] * 1.0
    points = backproject_depth(item["depth"], item["intrinsics"], item["pose"]).reshape(-1, 3).double()

    def cells(points):
        return {tuple(c) for c in torch.floor(points[:, :2] / 0.2).long().tolist()}

    def seen(model):  # every cell a pixel of the frame landed in (V counted)
        return {tuple(c) for c in model.memory_store.get("room").cells().tolist()}

    assert seen(clean) == cells(points)
    moved = points.clone()
    moved[:, 0] += shift[0]
    moved[:, 1] += shift[1]
    assert seen(noisy) == cells(moved) != cells(points)
