"""Recorded RGB-D streams, read frame by frame for :class:`~detic_memory.EmbodiedPredictor` (``tools/run_stream.py``).

:func:`open_stream` reads, with no conversion step:

- a **TUM-style RGB-D folder** (``rgb/``, ``depth/``, ``groundtruth.txt`` poses; see
  :mod:`~detic_memory.data.converters.rgbd_folder`), its intrinsics given or in the folder's ``intrinsics.txt``
  (``fx fy cx cy``). Ground truth, when the folder has an ``annotations.json`` in the project's format
  (``tools/make_synthetic.py --format tum`` writes one), is matched to the frames by RGB file name;
- a **dataset in the project's format** (an ``annotations.json``, or a folder holding one): frames in scene,
  episode, frame order, with their ground truth;
- the paper's **HDF5 episodes** (a ``.h5`` file, or a folder of them): frames in file order, the ground truth of
  their ``detection_data``;
- a **ROS bag**: a ROS 1 ``.bag``, a ROS 2 bag folder (``metadata.yaml``; sqlite3 or MCAP storage) or a standalone
  ``.mcap`` / ``.db3``: colour, depth and CameraInfo topics, poses from TF or a pose topic, read lazily
  (:mod:`~detic_memory.data.rosbag`; the stream is a :class:`~detic_memory.data.rosbag.BagStream`).

Each frame is a :class:`StreamFrame`: where it is in the stream, its camera, its ground truth, and :meth:`load`
for its RGB (H x W x 3 uint8) and depth (H x W float32 metres). A frame that cannot be used raises
:class:`BadFrame` from :func:`load_checked` (before anything reaches a model), its ``kind`` one of
:data:`BAD_FRAME_KINDS`: an image or depth that cannot be read (``unreadable_image``, ``unreadable_depth``), a depth
not of the image's size (``depth_size``), an image that is not H x W x 3 (``image_shape``), a pose that is not a
finite rigid 4 x 4 camera-to-world (``bad_pose``), intrinsics that are not a finite 3 x 3 with positive focal lengths
(``bad_intrinsics``).
"""
import glob
import os
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .classes import PAPER_15_CLASSES
from .format import load_json, read_depth, read_rgb

__all__ = ["StreamFrame", "RecordedStream", "open_stream", "read_intrinsics_file", "BadFrame", "BAD_FRAME_KINDS",
           "pose_problem", "intrinsics_problem", "load_checked"]

INTRINSICS_FILE = "intrinsics.txt"
ANNOTATIONS_FILE = "annotations.json"
TUM_DEPTH_SCALE = 5000.0  # a TUM-style folder's depth units per metre, unless given
RIGID_TOLERANCE = 1e-3  # a pose's rotation: |R^T R - I| and |det R - 1| at most this; its last row 0 0 0 1 within it
BAD_FRAME_KINDS = ("unreadable_image", "unreadable_depth", "depth_size", "image_shape", "bad_pose", "bad_intrinsics")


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


def pose_problem(pose) -> Optional[str]:
    """Why ``pose`` is not a camera-to-world rigid transform (4 x 4, finite, rotation part orthonormal with
    determinant +1 and last row 0 0 0 1, within :data:`RIGID_TOLERANCE`), or None when it is one."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        return f"the pose is not 4 x 4 (shape {pose.shape})"
    if not np.isfinite(pose).all():
        return "the pose has non-finite values"
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > RIGID_TOLERANCE:
        return f"the pose's last row is {pose[3].tolist()}, not 0 0 0 1"
    rotation = pose[:3, :3]
    off = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if off > RIGID_TOLERANCE:
        return f"the pose's rotation is not orthonormal (|R^T R - I| = {off:.3g})"
    det = float(np.linalg.det(rotation))
    if abs(det - 1.0) > RIGID_TOLERANCE:
        return f"the pose's rotation has determinant {det:.3g}, not +1"
    return None


def intrinsics_problem(intrinsics) -> Optional[str]:
    """Why ``intrinsics`` is not a usable camera matrix (3 x 3, finite, fx and fy > 0), or None."""
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3):
        return f"the intrinsics are not 3 x 3 (shape {K.shape})"
    if not np.isfinite(K).all():
        return "the intrinsics have non-finite values"
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        return f"the intrinsics' focal lengths are fx {K[0, 0]}, fy {K[1, 1]}: not positive"
    return None


def load_checked(frame: "StreamFrame") -> Tuple[np.ndarray, np.ndarray]:
    """``frame.load()`` after its pose and intrinsics are checked, with its image and depth checked in turn: a
    :class:`BadFrame` naming the frame and what is wrong (the first problem found) when it cannot be used."""
    for kind, problem in (("bad_pose", pose_problem(frame.pose)),
                          ("bad_intrinsics", intrinsics_problem(frame.intrinsics))):
        if problem is not None:
            raise BadFrame(kind, f"{frame.name}: {problem}")
    try:
        rgb, depth = frame.load()
    except BadFrame as e:
        raise BadFrame(e.kind, f"{frame.name}: {e}") from None
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadFrame("image_shape", f"{frame.name}: the image is {rgb.shape}, not H x W x 3")
    if depth.shape != rgb.shape[:2]:
        raise BadFrame("depth_size", f"{frame.name}: the depth is {depth.shape[::-1]} (W x H), the image "
                                     f"{rgb.shape[1::-1]}")
    return rgb, depth


def read_intrinsics_file(path: str) -> List[float]:
    """``fx fy cx cy`` (pixels) from the first non-comment line of ``path``."""
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith("#"):
                values = line.split()
                try:
                    parsed = [float(v) for v in values]
                except ValueError:
                    parsed = []
                if len(parsed) != 4:
                    raise ValueError(f"{path}: expected 'fx fy cx cy' (4 numbers), got {line!r}")
                return parsed
    raise ValueError(f"{path}: empty; expected a line 'fx fy cx cy'")


def _records_ground_truth(records) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    out = {}
    for r in records:
        anns = [a for a in r["annotations"] if not a.get("iscrowd", 0)]
        xywh = np.array([a["bbox"] for a in anns], dtype=np.float64).reshape(-1, 4)
        boxes = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)
        out[os.path.normpath(r["file_name"])] = (boxes, np.array([a["category_id"] for a in anns], dtype=np.int64))
    return out


def _category_names(json_file: str) -> List[str]:
    return [c["name"] for c in sorted(load_json(json_file).get("categories", []), key=lambda c: c["id"])]


def _image_loader(rgb_path: str, depth_path: str, depth_scale: float):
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


def _open_dataset(json_file: str) -> RecordedStream:
    from .register import load_embodied_json

    records = load_embodied_json(json_file)
    classes = _category_names(json_file)
    truth = _records_ground_truth(records)
    root = os.path.dirname(os.path.abspath(json_file))
    frames = []
    for r in records:
        boxes, labels = truth[os.path.normpath(r["file_name"])]
        for key in ("intrinsics", "pose"):
            if r.get(key) is None:
                raise ValueError(f"{json_file}: image {r['file_name']!r} has no {key!r}")
        frames.append(StreamFrame(
            name=os.path.relpath(r["file_name"], root), scene_id=str(r["scene_id"]), episode_id=r["episode_id"],
            frame_index=int(r["frame_index"]), intrinsics=np.asarray(r["intrinsics"], dtype=np.float64),
            pose=np.asarray(r["pose"], dtype=np.float64),
            loader=_image_loader(r["file_name"], r["depth_file_name"], float(r["depth_scale"])),
            gt_boxes=boxes, gt_classes=labels))
    return RecordedStream("dataset", json_file, frames, classes or list(PAPER_15_CLASSES))


def _open_tum(folder: str, intrinsics: Optional[Sequence[float]], depth_scale: float, frames_per_episode: int,
              **options) -> RecordedStream:
    from .converters.rgbd_folder import read_rgbd_folder

    if intrinsics is None:
        path = os.path.join(folder, INTRINSICS_FILE)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no intrinsics for the RGB-D folder {folder}; give them "
                                    "(--intrinsics FX FY CX CY) or write 'fx fy cx cy' to that file")
        intrinsics = read_intrinsics_file(path)
    rec = read_rgbd_folder(folder, intrinsics, **options)
    classes, truth = list(PAPER_15_CLASSES), None
    json_file = os.path.join(folder, ANNOTATIONS_FILE)
    if os.path.isfile(json_file):
        from .register import load_embodied_json

        truth = _records_ground_truth(load_embodied_json(json_file))
        classes = _category_names(json_file)
    scene_id = os.path.basename(os.path.normpath(folder))
    frames = []
    for n, (rgb_rel, depth_rel, pose) in enumerate(rec["frames"]):
        rgb_path, depth_path = os.path.join(folder, rgb_rel), os.path.join(folder, depth_rel)
        gt = truth.get(os.path.normpath(os.path.abspath(rgb_path))) if truth is not None else None
        if truth is not None and gt is None:
            raise ValueError(f"{json_file}: no image {rgb_rel!r}, a frame of the RGB-D folder; the ground truth must "
                             "list every frame (an image without objects has no annotations)")
        frames.append(StreamFrame(
            name=rgb_rel, scene_id=scene_id, episode_id=n // frames_per_episode, frame_index=n % frames_per_episode,
            intrinsics=rec["K"], pose=pose, loader=_image_loader(rgb_path, depth_path, depth_scale),
            gt_boxes=None if gt is None else gt[0], gt_classes=None if gt is None else gt[1]))
    return RecordedStream("tum", folder, frames, classes)


def _open_hdf5(files: List[str], hfov_deg: float, depth_multiplier: float, box_format: str, class_offset: int,
               scene_from: str) -> RecordedStream:
    import torch

    from ..geometry import intrinsics_from_fov
    from .converters.conventions import habitat_to_opencv_pose
    from .converters.paper_hdf5 import _scene_and_episode, frame_ground_truth, read_episode_file

    cache: Dict[str, Dict] = {}

    def episode(path):  # one episode file in memory at a time
        if path not in cache:
            cache.clear()
            cache[path] = read_episode_file(path)
        return cache[path]

    def loader(path, f):
        def load():
            ep = episode(path)
            rgb = np.ascontiguousarray(ep["rgb"][f, ..., :3]).astype(np.uint8)
            return rgb, (ep["depth"][f].astype(np.float64) * depth_multiplier).astype(np.float32)

        return load

    frames = []
    for path in files:
        scene_id, episode_id = _scene_and_episode(path, scene_from)
        ep = episode(path)
        n, height, width = ep["rgb"].shape[:3]
        K = intrinsics_from_fov(hfov_deg, width, height, dtype=torch.float64).numpy()
        has_truth = "detection_data" in ep
        for f in range(n):
            boxes = labels = None
            if has_truth:
                objects, _ = frame_ground_truth(ep, f, len(PAPER_15_CLASSES), box_format, class_offset, masks=False)
                boxes = np.array([b for _, b, _ in objects], dtype=np.float64).reshape(-1, 4)
                labels = np.array([c for c, _, _ in objects], dtype=np.int64)
            frames.append(StreamFrame(
                name=f"{os.path.basename(path)}:{f}", scene_id=scene_id, episode_id=episode_id, frame_index=f,
                intrinsics=K, pose=habitat_to_opencv_pose(ep["sensor_positions"][f], ep["sensor_rotations"][f]),
                loader=loader(path, f), gt_boxes=boxes, gt_classes=labels))
    return RecordedStream("hdf5", files[0] if len(files) == 1 else os.path.dirname(files[0]), frames,
                          list(PAPER_15_CLASSES))


def open_stream(path: str, intrinsics: Optional[Sequence[float]] = None, depth_scale: Optional[float] = None,
                frames_per_episode: int = 100, hfov_deg: float = 90.0, depth_multiplier: float = 10.0,
                box_format: str = "xyxy", class_offset: int = 0, scene_from: str = "parent",
                up_axis: Optional[str] = None, color_topic: Optional[str] = None, depth_topic: Optional[str] = None,
                info_topic: Optional[str] = None, pose_topic: Optional[str] = None, pose_frame: Optional[str] = None,
                world_frame: Optional[str] = None, max_time_diff: Optional[float] = None,
                pair_tolerance: Optional[float] = None, start: Optional[float] = None,
                duration: Optional[float] = None, **folder_options) -> RecordedStream:
    """The recorded stream at ``path`` (what it is, from what it holds; see the module's documentation).

    Args:
        intrinsics: (fx, fy, cx, cy) of a TUM-style folder (default: its ``intrinsics.txt``).
        depth_scale: depth units per metre of a TUM-style folder (default 5000, TUM's) or of a bag's 16UC1 depth
            (default 1000: millimetres). Datasets carry their own.
        frames_per_episode: a TUM-style folder or a bag is cut into episodes of this many frames.
        hfov_deg, depth_multiplier, box_format, class_offset, scene_from: the HDF5 episodes' conventions
            (see :func:`~detic_memory.data.converters.paper_hdf5.convert_paper_hdf5`).
        up_axis: the model's MODEL.MEMORY.UP_AXIS; a bag's world is checked against it (default ``z``).
        color_topic, depth_topic, info_topic, pose_topic, pose_frame, world_frame, max_time_diff, pair_tolerance,
            start, duration: a bag's (see :func:`~detic_memory.data.rosbag.open_bag`); an error for other streams.
        folder_options: passed to :func:`~detic_memory.data.converters.rgbd_folder.read_rgbd_folder` (poses_file,
            stride, max_dt, world_up, camera).
    """
    from .rosbag import is_bag, open_bag

    bag_options = dict(color_topic=color_topic, depth_topic=depth_topic, info_topic=info_topic,
                       pose_topic=pose_topic, pose_frame=pose_frame, world_frame=world_frame,
                       max_time_diff=max_time_diff, pair_tolerance=pair_tolerance, start=start, duration=duration)
    if is_bag(path):
        return open_bag(path, depth_scale=depth_scale, up_axis=up_axis, frames_per_episode=frames_per_episode,
                        **bag_options)
    given = [k for k, v in bag_options.items() if v is not None]
    if given:
        raise ValueError(f"{path}: {given} are options of a ROS bag (a .bag, .mcap or .db3 file, or a folder with a "
                         "metadata.yaml); this is not one")
    depth_scale = TUM_DEPTH_SCALE if depth_scale is None else depth_scale
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file or folder (a TUM-style RGB-D folder, a dataset's "
                                "annotations.json or its folder, the paper's .h5 episodes, or a ROS bag)")
    if os.path.isfile(path):
        if path.endswith((".h5", ".hdf5")):
            return _open_hdf5([path], hfov_deg, depth_multiplier, box_format, class_offset, scene_from)
        if path.endswith(".json"):
            return _open_dataset(path)
        raise ValueError(f"{path}: not a stream (expected a folder, a .json dataset, a .h5 episode file, or a ROS bag: "
                         ".bag, .mcap, .db3)")
    episodes = sorted(glob.glob(os.path.join(path, "*.h5")) + glob.glob(os.path.join(path, "*.hdf5")))
    tum = os.path.isfile(os.path.join(path, folder_options.get("poses_file", "groundtruth.txt")))
    if tum:
        return _open_tum(path, intrinsics, depth_scale, frames_per_episode, **folder_options)
    if episodes:
        return _open_hdf5(episodes, hfov_deg, depth_multiplier, box_format, class_offset, scene_from)
    if os.path.isfile(os.path.join(path, ANNOTATIONS_FILE)):
        return _open_dataset(os.path.join(path, ANNOTATIONS_FILE))
    found = sorted(os.listdir(path))[:10]
    raise ValueError(f"{path}: cannot read this folder as a stream: it has no "
                     f"{folder_options.get('poses_file', 'groundtruth.txt')} (TUM-style RGB-D folder), no .h5 episode "
                     f"files and no {ANNOTATIONS_FILE} (a dataset in the project's format); it holds {found}")
