"""Export the walk of one scene of a synthetic split as a TUM-style RGB-D folder, as a robot would record it.

Layout (what :func:`~detic_memory.data.converters.rgbd_folder.read_rgbd_folder` and ``tools/run_stream.py`` read)::

    folder/rgb/<timestamp>.jpg       the frames, in walk order (episode after episode), at ``rate`` Hz
    folder/depth/<timestamp>.png     16-bit depth, ``depth_scale`` (TUM: 5000) units per metre
    folder/rgb.txt, folder/depth.txt "timestamp filename" lists
    folder/groundtruth.txt           "timestamp tx ty tz qx qy qz qw": camera-to-world, OpenCV camera, z-up world
    folder/intrinsics.txt            "fx fy cx cy"
    folder/annotations.json          the ground truth, in the project's format, over the same files
"""
import os
import shutil
from typing import Dict, Optional

import numpy as np

from detic_memory.data.converters.conventions import matrix_to_quat_xyzw
from detic_memory.data.format import EmbodiedCocoWriter, load_json, read_depth, write_depth_png
from detic_memory.data.register import episode_sort_key
from detic_memory.io import atomic_write

__all__ = ["export_tum_folder", "scene_frames"]


def scene_frames(data: Dict, split_json: str, scene_id: Optional[str] = None):
    """(scene id, its frames in walk order, their one K) of the split ``data`` (loaded from ``split_json``): the
    scene ``scene_id``, by default the first; a clear error when it has no frames or more than one camera (another K
    or image size), which a recording cannot have."""
    images = data["images"]
    scene_id = scene_id or (images[0]["scene_id"] if images else None)
    frames = sorted((im for im in images if im["scene_id"] == scene_id),
                    key=lambda im: (episode_sort_key(im["episode_id"]), im["frame_index"]))
    if not frames:
        raise ValueError(f"{split_json}: no frames of scene {scene_id!r}")
    K = np.asarray(frames[0]["intrinsics"], dtype=np.float64)
    size = (frames[0]["height"], frames[0]["width"])
    if any(not np.allclose(np.asarray(im["intrinsics"]), K) or (im["height"], im["width"]) != size for im in frames):
        raise ValueError(f"{split_json}: the frames of scene {scene_id!r} have different intrinsics or sizes; a "
                         "recording has one camera")
    return scene_id, frames, K


def _write_lines(path: str, header: str, lines) -> None:
    text = "".join([f"# {header}\n"] + [line + "\n" for line in lines]).encode()
    atomic_write(path, lambda f: f.write(text))


def export_tum_folder(split_json: str, output: str, scene_id: Optional[str] = None, rate: float = 10.0,
                      depth_scale: float = 5000.0) -> Dict:
    """Write ``output`` for one scene of the split ``split_json`` (default: its first scene); returns statistics."""
    data = load_json(split_json)
    root = os.path.dirname(os.path.abspath(split_json))
    scene_id, frames, K = scene_frames(data, split_json, scene_id)
    for sub in ("rgb", "depth"):
        os.makedirs(os.path.join(output, sub), exist_ok=True)
    anns_by_image: Dict[int, list] = {}
    for a in data.get("annotations", []):
        anns_by_image.setdefault(a["image_id"], []).append(a)
    writer = EmbodiedCocoWriter([c["name"] for c in sorted(data["categories"], key=lambda c: c["id"])],
                                info={"info": {"description": f"{scene_id} of {split_json}, as a TUM-style folder"},
                                      "embedding_file": data.get("embedding_file", "mp3d_clip.npy")})
    rgb_lines, depth_lines, pose_lines = [], [], []
    frames_per_episode = 1 + max(im["frame_index"] for im in frames)
    for n, im in enumerate(frames):
        stamp = f"{n / rate:.6f}"
        ext = os.path.splitext(im["file_name"])[1]
        rgb_rel, depth_rel = f"rgb/{stamp}{ext}", f"depth/{stamp}.png"
        shutil.copyfile(os.path.join(root, im["file_name"]), os.path.join(output, rgb_rel))
        depth = read_depth(os.path.join(root, im["depth_file_name"]), float(im.get("depth_scale") or 1000.0))
        write_depth_png(os.path.join(output, depth_rel), depth, depth_scale)
        pose = np.asarray(im["pose"], dtype=np.float64)
        q = matrix_to_quat_xyzw(pose[:3, :3])
        rgb_lines.append(f"{stamp} {rgb_rel}")
        depth_lines.append(f"{stamp} {depth_rel}")
        pose_lines.append(" ".join([stamp] + [f"{v:.9f}" for v in (*pose[:3, 3], *q)]))
        image_id = writer.add_image(rgb_rel, depth_rel, im["height"], im["width"], K, pose, scene_id,
                                    n // frames_per_episode, n % frames_per_episode, depth_scale)
        for a in anns_by_image.get(im["id"], []):
            extra = {k: v for k, v in a.items() if k not in ("id", "image_id", "category_id", "bbox", "segmentation",
                                                             "area", "iscrowd")}
            writer.add_annotation(image_id, a["category_id"], a["bbox"], a.get("segmentation"), a.get("area"), **extra)
    _write_lines(os.path.join(output, "rgb.txt"), "color images: timestamp filename", rgb_lines)
    _write_lines(os.path.join(output, "depth.txt"), "depth images: timestamp filename", depth_lines)
    _write_lines(os.path.join(output, "groundtruth.txt"), "timestamp tx ty tz qx qy qz qw", pose_lines)
    _write_lines(os.path.join(output, "intrinsics.txt"), "fx fy cx cy",
                 [f"{K[0, 0]:.9f} {K[1, 1]:.9f} {K[0, 2]:.9f} {K[1, 2]:.9f}"])
    writer.save(os.path.join(output, "annotations.json"))
    return {"frames": len(frames), "scene_id": scene_id, "frames_per_episode": frames_per_episode, "output": output}
