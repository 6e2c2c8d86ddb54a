"""The frames of a recorded RGB-D stream, whatever reads it (:func:`~detic_memory.data.streams.open_stream`):
:class:`StreamFrame` (where it is in the stream, its camera, its ground truth, and ``load`` for its RGB H x W x 3
uint8 and depth H x W float32 metres), :class:`RecordedStream`, :func:`load_checked` with :class:`BadFrame`, and the
helpers every reader shares: a frame's loader from files and the ground truth of a file in the project's format.

A frame that cannot be used raises :class:`BadFrame` from :func:`load_checked` (before anything reaches a model), its
``kind`` one of :data:`BAD_FRAME_KINDS`: an image or depth that cannot be read (``unreadable_image``,
``unreadable_depth``), a depth not of the image's size (``depth_size``), an image that is not H x W x 3
(``image_shape``), a pose that is not a finite rigid 4 x 4 camera-to-world (``bad_pose``), intrinsics that are not a
finite pinhole 3 x 3 with positive focal lengths (``bad_intrinsics``).
"""
import os
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from ...geometry import camera_problem
from ..format import load_json, read_depth, read_rgb

__all__ = ["StreamFrame", "RecordedStream", "BadFrame", "BAD_FRAME_KINDS", "load_checked", "file_loader",
           "records_ground_truth", "category_names"]

BAD_FRAME_KINDS = ("unreadable_image", "unreadable_depth", "depth_size", "image_shape", "bad_pose", "bad_intrinsics")
CAMERA_KINDS = {"pose": "bad_pose", "intrinsics": "bad_intrinsics", "depth": "depth_size"}


class BadFrame(ValueError):
    """A frame that cannot be used: ``kind`` (one of :data:`BAD_FRAME_KINDS`, or another reason a caller names) and
    the message saying why."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass
class StreamFrame:
    name: str  # the frame's file name (relative to the stream's folder), or "<episode file>:<frame>"
    scene_id: str
    episode_id: object
    frame_index: int
    intrinsics: np.ndarray  # 3 x 3
    pose: np.ndarray  # 4 x 4 camera-to-world, OpenCV camera, z-up world
    loader: Callable[[], Tuple[np.ndarray, np.ndarray]] = field(repr=False)
    gt_boxes: Optional[np.ndarray] = None  # M x 4 XYXY; None: the stream has no ground truth
    gt_classes: Optional[np.ndarray] = None  # M, 0-based
    stamp: Optional[float] = None  # the capture time (seconds; a ROS bag's colour header.stamp), where recorded

    def load(self) -> Tuple[np.ndarray, np.ndarray]:
        """(rgb H x W x 3 uint8, depth H x W float32 metres)."""
        return self.loader()


@dataclass
class RecordedStream:
    kind: str  # "tum", "dataset", "hdf5"; a bag's: "rosbag1", "rosbag2", "mcap", "sqlite3"
    source: str
    frames: List[StreamFrame]
    classes: List[str]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    @property
    def has_ground_truth(self) -> bool:
        return bool(self.frames) and all(f.gt_boxes is not None for f in self.frames)


def load_checked(frame: "StreamFrame") -> Tuple[np.ndarray, np.ndarray]:
    """``frame.load()`` after its pose and intrinsics are checked, with its image and depth checked in turn
    (:func:`~detic_memory.geometry.camera_problem`, the one camera check): a :class:`BadFrame` naming the frame and
    what is wrong (the first problem found) when it cannot be used."""
    problem = camera_problem(frame.intrinsics, frame.pose)
    if problem is not None:
        key, reason = problem
        raise BadFrame(CAMERA_KINDS[key], f"{frame.name}: the {key} {reason}")
    try:
        rgb, depth = frame.load()
    except BadFrame as e:
        raise BadFrame(e.kind, f"{frame.name}: {e}") from None
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadFrame("image_shape", f"{frame.name}: the image is {rgb.shape}, not H x W x 3")
    problem = camera_problem(depth_size=depth.shape, image_size=rgb.shape[:2])
    if problem is not None:
        raise BadFrame("depth_size", f"{frame.name}: the depth {problem[1]}")
    return rgb, depth


def file_loader(rgb_path: str, depth_path: str, depth_scale: float):
    """A frame's ``loader`` from an image file and a depth file (``depth_scale`` units per metre); a file that cannot
    be read is a :class:`BadFrame`."""
    def load():
        try:
            rgb = read_rgb(rgb_path)
        except Exception as e:  # a missing, truncated or corrupt file: whatever the decoder raises
            raise BadFrame("unreadable_image", f"cannot read the image {rgb_path} ({type(e).__name__}: {e})") from e
        try:
            depth = read_depth(depth_path, depth_scale).astype(np.float32)
        except Exception as e:
            raise BadFrame("unreadable_depth", f"cannot read the depth {depth_path} ({type(e).__name__}: {e})") from e
        return rgb, depth

    return load


def records_ground_truth(records) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """{image file name: (boxes M x 4 XYXY, classes M)} of records in the project's format (crowd boxes left out)."""
    out = {}
    for r in records:
        anns = [a for a in r["annotations"] if not a.get("iscrowd", 0)]
        xywh = np.array([a["bbox"] for a in anns], dtype=np.float64).reshape(-1, 4)
        boxes = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)
        out[os.path.normpath(r["file_name"])] = (boxes, np.array([a["category_id"] for a in anns], dtype=np.int64))
    return out


def category_names(json_file: str) -> List[str]:
    """The class names of a file in the project's format, in category id order."""
    return [c["name"] for c in sorted(load_json(json_file).get("categories", []), key=lambda c: c["id"])]
