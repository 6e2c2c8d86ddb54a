"""A TUM-style RGB-D folder (``rgb/``, ``depth/``, ``groundtruth.txt`` poses; see
:mod:`~detic_memory.data.converters.rgbd_folder`) as a recorded stream, its intrinsics given or in the folder's
``intrinsics.txt`` (``fx fy cx cy``). Ground truth, when the folder has an ``annotations.json`` in the project's format
(``tools/make_synthetic.py --format tum`` writes one), is matched to the frames by RGB file name."""
import os
from typing import List, Optional, Sequence

from ..classes import PAPER_15_CLASSES
from ..converters.rgbd_folder import read_rgbd_folder
from ..register import load_embodied_json
from .frames import RecordedStream, StreamFrame, category_names, file_loader, records_ground_truth

__all__ = ["INTRINSICS_FILE", "TUM_DEPTH_SCALE", "open_tum_folder", "read_intrinsics_file"]

INTRINSICS_FILE = "intrinsics.txt"
ANNOTATIONS_FILE = "annotations.json"
TUM_DEPTH_SCALE = 5000.0  # a TUM-style folder's depth units per metre, unless given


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


def open_tum_folder(folder: str, intrinsics: Optional[Sequence[float]], depth_scale: float, frames_per_episode: int,
                    **options) -> RecordedStream:
    """The frames of the TUM-style folder ``folder``, cut into episodes of ``frames_per_episode``; ``options`` go to
    :func:`~detic_memory.data.converters.rgbd_folder.read_rgbd_folder`."""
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
        truth = records_ground_truth(load_embodied_json(json_file))
        classes = category_names(json_file)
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
            intrinsics=rec["K"], pose=pose, loader=file_loader(rgb_path, depth_path, depth_scale),
            gt_boxes=None if gt is None else gt[0], gt_classes=None if gt is None else gt[1]))
    return RecordedStream("tum", folder, frames, classes)
