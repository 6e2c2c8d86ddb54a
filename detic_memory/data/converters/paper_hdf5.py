"""Converter from the episode files of the paper's official data release (Habitat renderings of Matterport3D /
Replica) into the project's dataset format.

One HDF5 file per 20-frame episode, with datasets:

``rgb``               F x 480 x 640 x 3 uint8
``depth``             F x 480 x 640 float32, metres / 10 (so 1.0 = 10 m)
``sensor_positions``  F x 3, Habitat world (y up)
``sensor_rotations``  F x 4 quaternions (x, y, z, w), Habitat camera (looks along -z, y up)
``segmentation_data`` F x 480 x 640 uint8, class index + 1 (0 = background)
``detection_data``    F strings, each a Python dict literal with ``gt_boxes`` and ``gt_classes``

The camera has a 90 degree horizontal field of view.  Poses are converted once, here, to the project's OpenCV
camera-to-world convention with a z-up world.  Detection strings are parsed by walking their syntax tree
(literals, and ``tensor(...)`` / ``array(...)`` wrappers around literals); nothing is ever evaluated.
"""
import ast
import os
from typing import Any, Dict, Iterable, List, Sequence, Tuple

import numpy as np
import torch
from PIL import Image

from ...geometry import intrinsics_from_fov
from ..classes import PAPER_15_CLASSES
from ..format import EmbodiedCocoWriter, encode_mask, write_depth_png
from .conventions import habitat_to_opencv_pose

__all__ = ["parse_detection_literal", "convert_paper_hdf5", "read_episode_file", "frame_ground_truth"]

_WRAPPERS = {"tensor", "array", "asarray", "as_tensor", "Tensor", "Boxes", "list", "tuple"}


def _literal(node: ast.AST) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, (ast.List, ast.Tuple)):
        return [_literal(e) for e in node.elts]
    if isinstance(node, ast.Dict):
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _literal(node.operand)
        if not isinstance(v, (int, float)):
            raise ValueError("sign applied to a non-number")
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.Call):
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
        if name in _WRAPPERS and len(node.args) == 1:
            return _literal(node.args[0])  # keyword arguments (dtype=..., device=...) are ignored
        raise ValueError(f"call of {name!r} is not allowed in a detection literal")
    if isinstance(node, ast.Name) and node.id in ("nan", "inf"):
        return float(node.id)
    raise ValueError(f"unsupported syntax in a detection literal: {type(node).__name__}")


def parse_detection_literal(text) -> Dict[str, Any]:
    """Safely parse one ``detection_data`` entry into a dict (``gt_boxes``: list of 4-lists, ``gt_classes``)."""
    if isinstance(text, bytes):
        text = text.decode("utf-8")
    tree = ast.parse(str(text).strip(), mode="eval")
    out = _literal(tree.body)
    if not isinstance(out, dict):
        raise ValueError("detection entry is not a dict")
    return out


def read_episode_file(path: str) -> Dict[str, np.ndarray]:
    import h5py

    with h5py.File(path, "r") as f:
        data = {k: f[k][()] for k in ("rgb", "depth", "sensor_positions", "sensor_rotations") if k in f}
        for k in ("segmentation_data", "detection_data"):
            if k in f:
                data[k] = f[k][()]
    missing = {"rgb", "depth", "sensor_positions", "sensor_rotations"} - set(data)
    if missing:
        raise ValueError(f"{path}: missing datasets {sorted(missing)}")
    return data


def scene_and_episode(path: str, scene_from: str):
    """(scene id, episode id) of the episode file ``path``: its folder and stem (``parent``), or ``<scene>_<episode>``
    of its stem (``stem``)."""
    stem = os.path.splitext(os.path.basename(path))[0]
    if scene_from == "parent":
        return os.path.basename(os.path.dirname(os.path.abspath(path))), stem
    if scene_from == "stem":  # "<scene>_<episode>"
        if "_" not in stem:
            return stem, stem
        scene, ep = stem.rsplit("_", 1)
        return scene, ep
    raise ValueError(f"scene_from must be 'parent' or 'stem', got {scene_from!r}")


def frame_ground_truth(ep: Dict[str, np.ndarray], f: int, num_classes: int, box_format: str = "xyxy",
                       class_offset: int = 0, masks: bool = True) -> Tuple[List, int]:
    """The ground-truth objects of frame ``f`` of an episode (:func:`read_episode_file`): a list of (0-based class,
    (x0, y0, x1, y1) clipped to the image, instance mask (H x W bool: the class mask inside the box) or None), and
    how many boxes were dropped (class out of range, or empty once clipped)."""
    if box_format not in ("xyxy", "xywh"):
        raise ValueError("box_format must be 'xyxy' or 'xywh'")
    if "detection_data" not in ep:
        return [], 0
    H, W = ep["rgb"].shape[1:3]
    det = parse_detection_literal(ep["detection_data"][f])
    boxes = np.asarray(det.get("gt_boxes", []), dtype=np.float64).reshape(-1, 4)
    cls = np.asarray(det.get("gt_classes", []), dtype=np.int64).reshape(-1)
    seg = ep.get("segmentation_data") if masks else None
    objects, skipped = [], 0
    for box, c in zip(boxes, cls):
        idx = int(c) + class_offset
        if not 0 <= idx < num_classes:
            skipped += 1
            continue
        x0, y0, x1, y1 = box if box_format == "xyxy" else (box[0], box[1], box[0] + box[2], box[1] + box[3])
        x0, y0, x1, y1 = max(0.0, x0), max(0.0, y0), min(float(W), x1), min(float(H), y1)
        if x1 <= x0 or y1 <= y0:
            skipped += 1
            continue
        m = None
        if seg is not None:
            m = np.zeros((H, W), dtype=bool)
            ys, xs = slice(int(np.floor(y0)), int(np.ceil(y1))), slice(int(np.floor(x0)), int(np.ceil(x1)))
            m[ys, xs] = seg[f][ys, xs] == idx + 1
        objects.append((idx, (x0, y0, x1, y1), m))
    return objects, skipped


def convert_paper_hdf5(files: Iterable[str], output_dir: str, classes: Sequence[str] = PAPER_15_CLASSES,
                       box_format: str = "xyxy", class_offset: int = 0, scene_from: str = "parent",
                       masks: bool = True, depth_multiplier: float = 10.0, hfov_deg: float = 90.0,
                       jpeg_quality: int = 95, progress: bool = False) -> Dict[str, Any]:
    """Convert episode files into ``output_dir`` (``annotations.json``, ``rgb/``, ``depth/``).

    Args:
        box_format: ``xyxy`` (x0, y0, x1, y1 pixels, Detectron2's usual) or ``xywh``.
        class_offset: added to ``gt_classes`` to get the 0-based index into ``classes`` (category id = index + 1).
        scene_from: scene id from the file's parent folder (``parent``) or from ``<scene>_<episode>.h5`` (``stem``).
        masks: also store instance masks, the class mask (``segmentation_data``) inside each box.
        depth_multiplier: metres per stored depth unit (the release stores metres / 10).
    """
    if box_format not in ("xyxy", "xywh"):
        raise ValueError("box_format must be 'xyxy' or 'xywh'")
    writer = EmbodiedCocoWriter(classes, info={
        "info": {"description": "converted from the paper's HDF5 episode release", "hfov_deg": hfov_deg},
        "segmentation_source": "class mask inside box" if masks else None,
        "embedding_file": "mp3d_clip.npy"})
    files = sorted(files)
    it = files
    if progress:
        from tqdm import tqdm

        it = tqdm(files, desc="episodes")
    skipped = 0
    for path in it:
        scene_id, episode_id = scene_and_episode(path, scene_from)
        ep = read_episode_file(path)
        rgb, depth = ep["rgb"], ep["depth"]
        F, H, W = rgb.shape[:3]
        K = intrinsics_from_fov(hfov_deg, W, H, dtype=torch.float64).numpy()
        os.makedirs(os.path.join(output_dir, "rgb", scene_id), exist_ok=True)
        os.makedirs(os.path.join(output_dir, "depth", scene_id), exist_ok=True)
        for f in range(F):
            rgb_rel = f"rgb/{scene_id}/{episode_id}_{f:02d}.jpg"
            depth_rel = f"depth/{scene_id}/{episode_id}_{f:02d}.png"
            Image.fromarray(np.ascontiguousarray(rgb[f, ..., :3]).astype(np.uint8)).save(
                os.path.join(output_dir, rgb_rel), quality=jpeg_quality)
            write_depth_png(os.path.join(output_dir, depth_rel), depth[f].astype(np.float64) * depth_multiplier, 1000.0)
            pose = habitat_to_opencv_pose(ep["sensor_positions"][f], ep["sensor_rotations"][f])
            image_id = writer.add_image(rgb_rel, depth_rel, H, W, K, pose, scene_id, episode_id, f, 1000.0)
            objects, dropped = frame_ground_truth(ep, f, len(classes), box_format, class_offset, masks)
            skipped += dropped
            for idx, (x0, y0, x1, y1), m in objects:
                segm, area = None, (x1 - x0) * (y1 - y0)
                if m is not None and m.any():
                    segm, area = encode_mask(m), float(m.sum())
                writer.add_annotation(image_id, idx + 1, [x0, y0, x1 - x0, y1 - y0], segm, area)
    writer.save(os.path.join(output_dir, "annotations.json"))
    return {"images": len(writer.images), "annotations": len(writer.annotations), "skipped_boxes": skipped,
            "episodes": len(files), "output": output_dir}
