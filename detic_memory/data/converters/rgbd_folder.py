"""Converter from a folder of RGB-D frames with a poses file (TUM RGB-D layout) into the project's format.

For a robot's own recordings without labels.  Expected layout (the TUM RGB-D benchmark's)::

    folder/rgb/<timestamp>.png      folder/depth/<timestamp>.png
    folder/rgb.txt, folder/depth.txt   optional lists "timestamp filename" (else the file names are timestamps)
    folder/groundtruth.txt          poses: "timestamp tx ty tz qx qy qz qw" (camera-to-world, '#' comments)

Frames are matched by nearest timestamp (within ``max_dt`` seconds), cut into episodes of
``frames_per_episode`` consecutive frames, and written as a JSON that refers to the original files (no copy).
Poses are converted once to the project convention: OpenCV camera, z-up world (``world_up`` says which axis
of the recording's world is up; ``camera`` whether its camera frame is OpenCV or OpenGL-style).
"""
import bisect
import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from PIL import Image

from ..classes import PAPER_15_CLASSES
from ..format import EmbodiedCocoWriter
from .conventions import (
    HABITAT_WORLD_TO_ZUP,
    OPENGL_TO_OPENCV_CAMERA,
    YDOWN_WORLD_TO_ZUP,
    convert_pose,
    quat_xyzw_to_matrix,
)

__all__ = ["read_timestamp_list", "read_tum_poses", "associate", "read_rgbd_folder", "convert_rgbd_folder"]

_WORLD = {"z": np.eye(3), "y": HABITAT_WORLD_TO_ZUP, "-y": YDOWN_WORLD_TO_ZUP}
_CAMERA = {"opencv": np.eye(3), "opengl": OPENGL_TO_OPENCV_CAMERA}
_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".npy")


def _lines(path):
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                yield line.split()


def read_timestamp_list(folder: str, list_file: Optional[str], subdir: str) -> List[Tuple[float, str]]:
    """(timestamp, path relative to ``folder``) sorted by time, from a list file or from the file names."""
    if list_file and os.path.isfile(os.path.join(folder, list_file)):
        out = [(float(p[0]), p[1]) for p in _lines(os.path.join(folder, list_file)) if len(p) >= 2]
    else:
        d = os.path.join(folder, subdir)
        out = []
        for name in os.listdir(d):
            stem, ext = os.path.splitext(name)
            if ext.lower() in _IMAGE_EXT:
                try:
                    out.append((float(stem), f"{subdir}/{name}"))
                except ValueError:
                    continue
    return sorted(out)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def read_tum_poses(path: str) -> List[Tuple[float, np.ndarray, np.ndarray]]:
    """(timestamp, position (3,), quaternion x, y, z, w (4,)) per line of a TUM trajectory file. A value of the
    pose that is not a number is read as NaN: that frame's pose is not finite, and a run skips it (the timestamp must
    be a number)."""
    out = []
    for p in _lines(path):
        if len(p) < 8:
            raise ValueError(f"{path}: pose lines need 'timestamp tx ty tz qx qy qz qw', got {' '.join(p)!r}")
        try:
            t = float(p[0])
        except ValueError:
            raise ValueError(f"{path}: the timestamp {p[0]!r} is not a number (line {' '.join(p)!r})") from None
        v = np.array([_number(x) for x in p[1:8]])
        out.append((t, v[:3], v[3:]))
    return sorted(out, key=lambda r: r[0])


def associate(times_a: Sequence[float], times_b: Sequence[float], max_dt: float) -> List[Tuple[int, int]]:
    """Index pairs (i, j) matching each time of ``a`` to the nearest of ``b`` within ``max_dt``, one-to-one,
    in time order."""
    tb = list(times_b)
    pairs, used = [], set()
    for i, t in enumerate(times_a):
        k = bisect.bisect_left(tb, t)
        best = None
        for j in (k - 1, k):
            if 0 <= j < len(tb) and j not in used and abs(tb[j] - t) <= max_dt:
                if best is None or abs(tb[j] - t) < abs(tb[best] - t):
                    best = j
        if best is not None:
            used.add(best)
            pairs.append((i, best))
    return pairs


def read_rgbd_folder(folder: str, intrinsics: Sequence[float], poses_file: str = "groundtruth.txt",
                     rgb_list: str = "rgb.txt", depth_list: str = "depth.txt", stride: int = 1, max_dt: float = 0.02,
                     world_up: str = "z", camera: str = "opencv") -> Dict:
    """The frames of the recording in ``folder``, matched and converted (nothing written).

    Returns ``{"K": 3 x 3, "height": H, "width": W, "frames": [(rgb path, depth path (both relative to folder),
    4 x 4 camera-to-world pose in the project's convention), ...], "unmatched_rgb": int}``."""
    if world_up not in _WORLD or camera not in _CAMERA:
        raise ValueError(f"world_up in {sorted(_WORLD)}, camera in {sorted(_CAMERA)}")
    if len(intrinsics) != 4:
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy), got {list(intrinsics)}")
    fx, fy, cx, cy = [float(v) for v in intrinsics]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    for sub in ("rgb", "depth"):
        if not os.path.isdir(os.path.join(folder, sub)) and not os.path.isfile(os.path.join(folder, f"{sub}.txt")):
            raise FileNotFoundError(f"{folder}: no {sub}/ folder and no {sub}.txt list (a TUM-style RGB-D folder has "
                                    "rgb/, depth/ and a poses file)")
    if not os.path.isfile(os.path.join(folder, poses_file)):
        raise FileNotFoundError(f"{os.path.join(folder, poses_file)}: no poses file ('timestamp tx ty tz qx qy qz qw' "
                                "per line)")
    rgbs = read_timestamp_list(folder, rgb_list, "rgb")
    depths = read_timestamp_list(folder, depth_list, "depth")
    poses = read_tum_poses(os.path.join(folder, poses_file))
    rd = associate([t for t, _ in rgbs], [t for t, _ in depths], max_dt)
    rp = dict(associate([rgbs[i][0] for i, _ in rd], [t for t, _, _ in poses], max_dt))
    frames = []
    for k, (i, j) in enumerate(rd):
        if k in rp:
            _, pos, quat = poses[rp[k]]
            T = convert_pose(quat_xyzw_to_matrix(quat), pos, _WORLD[world_up], _CAMERA[camera])
            frames.append((rgbs[i][1], depths[j][1], T))
    matched = len(frames)
    frames = frames[::max(1, stride)]
    if not frames:
        raise ValueError(f"{folder}: no frame has RGB, depth and a pose within {max_dt} s")
    with Image.open(os.path.join(folder, frames[0][0])) as im:
        W, H = im.size
    return {"K": K, "height": H, "width": W, "frames": frames, "unmatched_rgb": len(rgbs) - matched}


def convert_rgbd_folder(folder: str, output_json: str, intrinsics: Sequence[float], depth_scale: float = 5000.0,
                        poses_file: str = "groundtruth.txt", rgb_list: str = "rgb.txt", depth_list: str = "depth.txt",
                        scene_id: Optional[str] = None, frames_per_episode: int = 20, stride: int = 1,
                        max_dt: float = 0.02, world_up: str = "z", camera: str = "opencv",
                        classes: Sequence[str] = PAPER_15_CLASSES) -> Dict:
    """Write ``output_json`` for the recording in ``folder``.

    Args:
        intrinsics: (fx, fy, cx, cy) in pixels of the RGB (and registered depth) images.
        depth_scale: stored depth units per metre (TUM: 5000); ignored for ``.npy`` depth.
        stride: keep every ``stride``-th associated frame.
        world_up: ``z`` | ``y`` | ``-y``: the recording world's up axis.
        camera: ``opencv`` (x right, y down, z forward; TUM) | ``opengl`` (x right, y up, looking along -z).
    Returns statistics (frames, episodes, unmatched frames).
    """
    rec = read_rgbd_folder(folder, intrinsics, poses_file, rgb_list, depth_list, stride, max_dt, world_up, camera)
    frames, K, H, W = rec["frames"], rec["K"], rec["height"], rec["width"]
    scene_id = scene_id or os.path.basename(os.path.normpath(folder))
    out_dir = os.path.dirname(os.path.abspath(output_json))
    writer = EmbodiedCocoWriter(classes, info={"info": {"description": f"converted RGB-D recording {folder}"},
                                               "embedding_file": "mp3d_clip.npy"})
    for n, (rgb_rel, depth_rel, T) in enumerate(frames):
        writer.add_image(
            os.path.relpath(os.path.join(folder, rgb_rel), out_dir),
            os.path.relpath(os.path.join(folder, depth_rel), out_dir),
            H, W, K, T, scene_id, n // frames_per_episode, n % frames_per_episode, depth_scale)
    writer.save(output_json)
    return {"frames": len(frames), "episodes": (len(frames) + frames_per_episode - 1) // frames_per_episode,
            "unmatched_rgb": rec["unmatched_rgb"], "output": output_json}
