"""Pose conventions of other tools, converted once at load into the project's: camera OpenCV (x right, y down,
z forward), pose camera-to-world, world z-up.

NumPy (float64) views of :mod:`detic_memory.geometry`, which holds the one copy of each rotation and convention; this
module adds only the generic :func:`convert_pose` and the y-down world of OpenCV SLAM systems.
"""
import numpy as np
import torch

from ... import geometry

__all__ = ["quat_xyzw_to_matrix", "matrix_to_quat_xyzw", "HABITAT_WORLD_TO_ZUP", "YDOWN_WORLD_TO_ZUP", "OPENGL_TO_OPENCV_CAMERA",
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


def matrix_to_quat_xyzw(R) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (the inverse of :func:`quat_xyzw_to_matrix`;
    Shepperd's method: the largest of the four candidate components is computed first, for stability)."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    q = np.zeros(4)  # x, y, z, w
    if k == 0:
        w = 0.5 * np.sqrt(max(1.0 + trace, 0.0))
        q[:] = [(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w]
    else:
        i = k - 1
        j, l = (i + 1) % 3, (i + 2) % 3
        v = 0.5 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[l, l], 0.0))
        q[i] = v
        q[j] = (R[j, i] + R[i, j]) / (4 * v)
        q[l] = (R[l, i] + R[i, l]) / (4 * v)
        q[3] = (R[l, j] - R[j, l]) / (4 * v)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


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
