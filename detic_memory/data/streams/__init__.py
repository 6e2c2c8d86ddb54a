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
  (:mod:`~detic_memory.data.streams.rosbag`; the stream is a :class:`~detic_memory.data.streams.rosbag.BagStream`).

Each frame is a :class:`StreamFrame`: where it is in the stream, its camera, its ground truth, and :meth:`load`
for its RGB (H x W x 3 uint8) and depth (H x W float32 metres). A frame that cannot be used raises
:class:`BadFrame` from :func:`load_checked` (before anything reaches a model), its ``kind`` one of
:data:`BAD_FRAME_KINDS`: an image or depth that cannot be read (``unreadable_image``, ``unreadable_depth``), a depth
not of the image's size (``depth_size``), an image that is not H x W x 3 (``image_shape``), a pose that is not a
finite rigid 4 x 4 camera-to-world (``bad_pose``), intrinsics that are not a finite 3 x 3 with positive focal lengths
(``bad_intrinsics``).
"""
import dataclasses
import glob
import os
from typing import Optional, Sequence

from .dataset import ANNOTATIONS_FILE, open_dataset
from .frames import BAD_FRAME_KINDS, BadFrame, RecordedStream, StreamFrame, load_checked
from .paper_hdf5 import open_paper_hdf5
from .rosbag import BagOptions, is_bag, open_bag
from .tum_folder import TUM_DEPTH_SCALE, open_tum_folder, read_intrinsics_file

__all__ = ["StreamFrame", "RecordedStream", "BagOptions", "open_stream", "read_intrinsics_file", "BadFrame", "BAD_FRAME_KINDS",
           "load_checked"]


def open_stream(path: str, intrinsics: Optional[Sequence[float]] = None, depth_scale: Optional[float] = None,
                frames_per_episode: int = 100, hfov_deg: float = 90.0, depth_multiplier: float = 10.0,
                box_format: str = "xyxy", class_offset: int = 0, scene_from: str = "parent",
                up_axis: Optional[str] = None, bag: Optional[BagOptions] = None, **options) -> RecordedStream:
    """The recorded stream at ``path`` (what it is, from what it holds; see the module's documentation).

    Args:
        intrinsics: (fx, fy, cx, cy) of a TUM-style folder (default: its ``intrinsics.txt``).
        depth_scale: depth units per metre of a TUM-style folder (default 5000, TUM's) or of a bag's 16UC1 depth
            (default 1000: millimetres). Datasets carry their own.
        frames_per_episode: a TUM-style folder or a bag is cut into episodes of this many frames.
        hfov_deg, depth_multiplier, box_format, class_offset, scene_from: the HDF5 episodes' conventions
            (see :func:`~detic_memory.data.converters.paper_hdf5.convert_paper_hdf5`).
        up_axis: the model's MODEL.MEMORY.UP_AXIS; a bag's world is checked against it (default ``z``).
        bag: a bag's options (:class:`~detic_memory.data.streams.rosbag.BagOptions`), or given one by one as keywords
            (``pose_topic="/odom"``); an error for other streams.
        options: a bag's, one by one, and the rest passed to
            :func:`~detic_memory.data.converters.rgbd_folder.read_rgbd_folder` (poses_file, stride, max_dt, world_up,
            camera).
    """
    given = {k: options.pop(k) for k in BagOptions.names() if k in options}
    if given:
        bag = dataclasses.replace(bag or BagOptions(), **given)
    folder_options = options
    if is_bag(path):
        return open_bag(path, bag or BagOptions(), depth_scale=depth_scale, up_axis=up_axis,
                        frames_per_episode=frames_per_episode)
    if bag is not None and bag.given():
        raise ValueError(f"{path}: {bag.given()} are options of a ROS bag (a .bag, .mcap or .db3 file, or a folder "
                         "with a metadata.yaml); this is not one")
    depth_scale = TUM_DEPTH_SCALE if depth_scale is None else depth_scale
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file or folder (a TUM-style RGB-D folder, a dataset's "
                                "annotations.json or its folder, the paper's .h5 episodes, or a ROS bag)")
    if os.path.isfile(path):
        if path.endswith((".h5", ".hdf5")):
            return open_paper_hdf5([path], hfov_deg, depth_multiplier, box_format, class_offset, scene_from)
        if path.endswith(".json"):
            return open_dataset(path)
        raise ValueError(f"{path}: not a stream (expected a folder, a .json dataset, a .h5 episode file, or a ROS bag: "
                         ".bag, .mcap, .db3)")
    episodes = sorted(glob.glob(os.path.join(path, "*.h5")) + glob.glob(os.path.join(path, "*.hdf5")))
    tum = os.path.isfile(os.path.join(path, folder_options.get("poses_file", "groundtruth.txt")))
    if tum:
        return open_tum_folder(path, intrinsics, depth_scale, frames_per_episode, **folder_options)
    if episodes:
        return open_paper_hdf5(episodes, hfov_deg, depth_multiplier, box_format, class_offset, scene_from)
    if os.path.isfile(os.path.join(path, ANNOTATIONS_FILE)):
        return open_dataset(os.path.join(path, ANNOTATIONS_FILE))
    found = sorted(os.listdir(path))[:10]
    raise ValueError(f"{path}: cannot read this folder as a stream: it has no "
                     f"{folder_options.get('poses_file', 'groundtruth.txt')} (TUM-style RGB-D folder), no .h5 episode "
                     f"files and no {ANNOTATIONS_FILE} (a dataset in the project's format); it holds {found}")
