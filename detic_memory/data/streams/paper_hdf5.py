"""The paper's HDF5 episodes (a ``.h5`` file, or a folder of them) as a recorded stream: frames in file order, the
ground truth of their ``detection_data`` (conventions: :mod:`~detic_memory.data.converters.paper_hdf5`)."""
import os
from typing import Dict, List

import numpy as np
import torch

from ...geometry import intrinsics_from_fov
from ..classes import PAPER_15_CLASSES
from ..converters.conventions import habitat_to_opencv_pose
from ..converters.paper_hdf5 import frame_ground_truth, read_episode_file, scene_and_episode
from .frames import RecordedStream, StreamFrame

__all__ = ["open_paper_hdf5"]


def open_paper_hdf5(files: List[str], hfov_deg: float, depth_multiplier: float, box_format: str, class_offset: int,
                    scene_from: str) -> RecordedStream:
    """The frames of the episode ``files``, one episode file in memory at a time."""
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
        scene_id, episode_id = scene_and_episode(path, scene_from)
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
