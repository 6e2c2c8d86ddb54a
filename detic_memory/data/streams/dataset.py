"""A dataset in the project's format (an ``annotations.json``) as a recorded stream: frames in scene, episode, frame
order, with their ground truth."""
import os

import numpy as np

from ..classes import PAPER_15_CLASSES
from ..register import load_embodied_json
from .frames import RecordedStream, StreamFrame, category_names, file_loader, records_ground_truth

__all__ = ["ANNOTATIONS_FILE", "open_dataset"]

ANNOTATIONS_FILE = "annotations.json"


def open_dataset(json_file: str) -> RecordedStream:
    """The frames of the dataset ``json_file`` in scene, episode, frame order."""
    records = load_embodied_json(json_file)
    classes = category_names(json_file)
    truth = records_ground_truth(records)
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
            loader=file_loader(r["file_name"], r["depth_file_name"], float(r["depth_scale"])),
            gt_boxes=boxes, gt_classes=labels))
    return RecordedStream("dataset", json_file, frames, classes or list(PAPER_15_CLASSES))
