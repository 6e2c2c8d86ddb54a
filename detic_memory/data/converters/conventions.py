"""Pose conventions of other tools, converted once at load into the project's: camera OpenCV (x right, y down,
z forward), pose camera-to-world, world z-up.

NumPy (float64) views of :mod:`detic_memory.geometry`, which holds the one copy of each rotation and convention; this
module adds only the generic :func:`convert_pose` and the y-down world of OpenCV SLAM systems.
"""
import numpy as np
import torch

from ... import geometry

__all__ = ["quat_xyzw_to_matrix", "HABITAT_WORLD_TO_ZUP", "YDOWN_WORLD_TO_ZUP", "OPENGL_TO_OPENCV_CAMERA",
           "habitat_to_opencv_pose", "convert_pose"]

# world y-up (Habitat, OpenGL): (x, y, z) -> (x, -z, y); a rotation (det +1)
HABITAT_WORLD_TO_ZUP = geometry.HABITAT_WORLD_TO_Z_UP.double().numpy()
# world y-down (e.g. the first camera frame of an OpenCV SLAM system): (x, y, z) -> (x, z, -y)
YDOWN_WORLD_TO_ZUP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
# camera x right, y up, looking along -z (Habitat, OpenGL)  <->  OpenCV camera: flip y and z
OPENGL_TO_OPENCV_CAMERA = geometry.OPENGL_TO_OPENCV_CAMERA.double().numpy()


def quat_xyzw_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion given as (x, y, z, w); normalised first
    (:func:`detic_memory.geometry.quaternion_xyzw_to_matrix` in float64)."""
    return geometry.quaternion_xyzw_to_matrix(torch.as_tensor(np.asarray(q, dtype=np.float64))).numpy()


def convert_pose(R: np.ndarray, t: np.ndarray, world_to_zup: np.ndarray, camera_to_opencv: np.ndarray) -> np.ndarray:
    """4x4 OpenCV camera-to-world (z-up world) of a camera with rotation R / position t in another convention.

    ``world_to_zup`` rotates that world into a z-up one; ``camera_to_opencv`` maps OpenCV camera axes to that
    camera's axes (identity for an OpenCV camera).
    """
    T = np.eye(4)
    T[:3, :3] = world_to_zup @ np.asarray(R, dtype=np.float64) @ camera_to_opencv
    T[:3, 3] = world_to_zup @ np.asarray(t, dtype=np.float64)
    return T


def habitat_to_opencv_pose(position, rotation_xyzw) -> np.ndarray:
    """Habitat sensor state (world y-up; camera looks along -z, y up; quaternion x, y, z, w) -> project pose
    (:func:`detic_memory.geometry.habitat_to_opencv_pose` in float64)."""
    return geometry.habitat_to_opencv_pose(torch.as_tensor(np.asarray(position, dtype=np.float64)),
                                           torch.as_tensor(np.asarray(rotation_xyzw, dtype=np.float64))).numpy()
