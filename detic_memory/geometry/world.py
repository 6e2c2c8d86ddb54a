"""The world frame and the camera poses in it, in plain PyTorch (no Detectron2 import): the up axis, heights, the
paper's robot pose, quaternions, the Habitat conventions, and the sensor noise of the robustness experiment.

* **World frame**: gravity aligned.  The ground plane is the plane normal to the *up axis* (default ``"z"``:
  world z up, ground plane = (x, y)).  Supported up axes: ``"x"``, ``"y"``, ``"z"``, optionally signed
  (``"-y"``, ``"+z"``).  The ground-plane coordinates of a point are its two non-up coordinates in
  increasing axis order (up z -> (x, y), up y -> (x, z), up x -> (y, z)); the sign of the up axis only
  changes the sign of :func:`height`, never which cell a point falls in.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple, Union

import torch
from torch import Tensor

__all__ = [
    "parse_up_axis",
    "height",
    "pose_from_xyz_theta",
    "quaternion_xyzw_to_matrix",
    "habitat_to_opencv_pose",
    "rotation_about_axis",
    "perturb_depth_and_pose",
    "HABITAT_WORLD_TO_Z_UP",
    "OPENGL_TO_OPENCV_CAMERA",
]


def parse_up_axis(up_axis: str) -> Tuple[int, int, Tuple[int, int]]:
    """Parse ``"z"``, ``"-y"``, ``"+x"``... into ``(up_index, sign, (ground_axis_0, ground_axis_1))``."""
    s = str(up_axis).strip().lower()
    sign = 1
    if s[:1] in "+-" and len(s) == 2:
        sign = -1 if s[0] == "-" else 1
        s = s[1:]
    if s not in ("x", "y", "z"):
        raise ValueError(f"up_axis must be one of 'x', 'y', 'z' (optionally signed, e.g. '-y'); got {up_axis!r}")
    up = "xyz".index(s)
    ground = tuple(a for a in range(3) if a != up)
    return up, sign, ground  # type: ignore[return-value]


def height(points: Tensor, up_axis: str = "z") -> Tensor:
    """Signed height of points along the (possibly signed) up axis."""
    up, sign, _ = parse_up_axis(up_axis)
    return points[..., up] * sign


Number = Union[float, Tensor]


def pose_from_xyz_theta(x: Number, y: Number, z: Number, theta: Number, dtype=torch.float32, device=None) -> Tensor:
    """The paper's robot pose ``Q = {x, y, z, theta}`` -> 4x4 camera-to-world (z-up world, OpenCV camera).

    The camera sits at ``(x, y, z)`` and looks horizontally along heading ``theta`` (radians, counter-clockwise
    from world +x about world +z): optical axis ``(cos t, sin t, 0)``, image down = world ``-z``, image right =
    ``(sin t, -cos t, 0)``.  Scalars give (4, 4); tensors of shape (B,) give (B, 4, 4).
    """
    vals = [torch.as_tensor(a, dtype=dtype, device=device) for a in (x, y, z, theta)]
    x, y, z, theta = torch.broadcast_tensors(*vals)
    c, s = torch.cos(theta), torch.sin(theta)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    # columns: camera x (right), camera y (down), camera z (forward), expressed in the world frame
    R = torch.stack(
        [
            torch.stack([s, zero, c], dim=-1),
            torch.stack([-c, zero, s], dim=-1),
            torch.stack([zero, -one, zero], dim=-1),
        ],
        dim=-2,
    )
    T = torch.zeros(c.shape + (4, 4), dtype=dtype, device=device)
    T[..., :3, :3] = R
    T[..., 0, 3] = x
    T[..., 1, 3] = y
    T[..., 2, 3] = z
    T[..., 3, 3] = 1.0
    return T


def rotation_about_axis(axis: int, angle: Tensor) -> Tensor:
    """(..., 3, 3) rotations by ``angle`` (radians, counter-clockwise looking down the axis) about world axis
    ``axis`` (0, 1, 2 = x, y, z)."""
    c, s = torch.cos(angle), torch.sin(angle)
    R = torch.zeros(angle.shape + (3, 3), dtype=angle.dtype, device=angle.device)
    i, j = [a for a in range(3) if a != axis]
    if axis == 1:  # right-handed order of the other two axes: (z, x) about y
        i, j = j, i
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    R[..., j, j] = c
    return R


def perturb_depth_and_pose(
    depth: Tensor,
    pose: Tensor,
    depth_std: float = 0.0,
    position_std: float = 0.0,
    heading_std: float = 0.0,
    up_axis: str = "z",
    generator: Optional[torch.Generator] = None,
) -> Tuple[Tensor, Tensor]:
    """The sensor noise of the paper's robustness experiment (Section V, Fig. "noise"): Gaussian noise on the depth
    and on the position and heading used for the geometric projection.

    * depth (B, H, W): ``depth_std`` m of independent noise per pixel with a return (depth > 0, finite); a pixel
      without a return keeps none, and one the noise makes <= 0 loses its return (0);
    * pose (B, 4, 4), camera-to-world: per frame, ``position_std`` m of noise on each of the two ground-plane axes
      of the camera position (the robot's position; its height is the mounting's), and the camera turned by
      ``heading_std`` rad of noise about the world up axis through its own centre (the robot's heading).

    The paper's sigma: 0.1 m, 0.1 m, 0.01 rad. Noise is drawn on the CPU from ``generator`` (reproducible under its
    seed) and moved to the inputs' device. Returns new tensors; the inputs are not changed.
    """
    if depth.dim() != 3 or pose.dim() != 3 or pose.shape[-2:] != (4, 4) or pose.shape[0] != depth.shape[0]:
        raise ValueError(f"expected depth (B, H, W) and pose (B, 4, 4), got {tuple(depth.shape)} and "
                         f"{tuple(pose.shape)}")
    for name, value in (("depth_std", depth_std), ("position_std", position_std), ("heading_std", heading_std)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    B = depth.shape[0]
    if depth_std > 0:
        noise = torch.randn(depth.shape, generator=generator, dtype=torch.float32).to(depth)
        has_return = torch.isfinite(depth) & (depth > 0)
        noisy = depth + depth_std * noise
        depth = torch.where(has_return, noisy.clamp(min=0.0), depth)
    if position_std > 0 or heading_std > 0:
        up, _, ground = parse_up_axis(up_axis)
        shift = torch.randn(B, 2, generator=generator, dtype=torch.float64) * position_std
        turn = torch.randn(B, generator=generator, dtype=torch.float64) * heading_std
        pose = pose.clone()
        R = rotation_about_axis(up, turn).to(pose)
        pose[:, :3, :3] = R @ pose[:, :3, :3]
        pose[:, ground[0], 3] += shift[:, 0].to(pose)
        pose[:, ground[1], 3] += shift[:, 1].to(pose)
    return depth, pose


def quaternion_xyzw_to_matrix(q: Tensor) -> Tensor:
    """Unit quaternion(s) (..., 4) in (x, y, z, w) order -> rotation matrices (..., 3, 3) (normalised first)."""
    q = torch.as_tensor(q)
    if not q.is_floating_point():
        q = q.to(torch.float32)
    q = q / q.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], dim=-1),
            torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], dim=-1),
            torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], dim=-1),
        ],
        dim=-2,
    )


# Habitat world (y up) -> our world (z up): (x, y, z)_hab -> (x, -z, y).  A proper rotation (det = +1).
HABITAT_WORLD_TO_Z_UP = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# OpenCV camera axes -> OpenGL / Habitat camera axes (x right, y up, looks along -z): flip y and z (its own inverse).
OPENGL_TO_OPENCV_CAMERA = torch.diag(torch.tensor([1.0, -1.0, -1.0]))


def habitat_to_opencv_pose(position: Tensor, rotation_xyzw: Tensor, z_up: bool = True) -> Tensor:
    """Habitat sensor state -> our 4x4 camera-to-world pose.

    Habitat: the camera looks along its -z axis with +y up and +x right; the world is y-up; ``position`` (..., 3)
    and ``rotation_xyzw`` (..., 4) give the camera-to-world transform of that camera.  We return
    ``C @ T_habitat @ diag(1, -1, -1, 1)``: the right factor turns our OpenCV camera axes into Habitat's, and
    ``C`` (:data:`HABITAT_WORLD_TO_Z_UP`, applied when ``z_up``) maps the y-up world to a z-up world
    ``(x, y, z) -> (x, -z, y)``.  With ``z_up=False`` the Habitat (y-up) world is kept; use ``up_axis="y"`` then.
    """
    position = torch.as_tensor(position)
    if not position.is_floating_point():
        position = position.to(torch.float32)
    dtype = position.dtype
    R = quaternion_xyzw_to_matrix(torch.as_tensor(rotation_xyzw, dtype=dtype, device=position.device))
    flip = OPENGL_TO_OPENCV_CAMERA.to(dtype=dtype, device=position.device)
    R = R @ flip
    p = position
    if z_up:
        C = HABITAT_WORLD_TO_Z_UP.to(dtype=dtype, device=position.device)
        R = C @ R
        p = p @ C.transpose(0, 1)
    T = torch.zeros(R.shape[:-2] + (4, 4), dtype=dtype, device=position.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T
