"""The on-disk format of embodied RGB-D episode datasets: reading, writing, mask encoding.

A dataset is one COCO JSON file (``annotations.json``) whose ``images`` entries carry, besides COCO's
``id``, ``file_name``, ``height`` and ``width``:

``depth_file_name``  16-bit PNG (value / ``depth_scale`` = metres) or ``.npy`` (float metres)
``depth_scale``      e.g. 1000.0 (millimetres); ignored for ``.npy``
``intrinsics``       3x3 list, pinhole K, OpenCV convention (pixel (u, v) has its centre at integer (u, v))
``pose``             4x4 list, camera-to-world; camera OpenCV (x right, y down, z forward); world z-up
``scene_id``         string, the place being explored (one memory stream)
``episode_id``       string or int, one path through the scene
``frame_index``      int, 0-based position of the frame in its episode

Paths are relative to the dataset's image root (by default the folder holding the JSON).  See
``datasets/README.md`` for the full description.  Everything here is NumPy/PIL only (no Detectron2).
"""
import json
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
from PIL import Image

from ..io import atomic_write

__all__ = [
    "IMAGE_EXTRA_KEYS",
    "read_rgb",
    "read_depth",
    "write_depth_png",
    "write_depth",
    "encode_mask",
    "decode_segmentation",
    "mask_to_xywh",
    "EmbodiedCocoWriter",
    "load_json",
]

IMAGE_EXTRA_KEYS = ("depth_file_name", "depth_scale", "intrinsics", "pose", "scene_id", "episode_id", "frame_index")

try:  # pycocotools is a Detectron2 dependency; everything here also works without it
    from pycocotools import mask as _mask_util
except ImportError:  # pragma: no cover - depends on the environment
    _mask_util = None


def read_rgb(path: str) -> np.ndarray:
    """H x W x 3 uint8 RGB."""
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")).copy()


def read_depth(path: str, depth_scale: float = 1000.0) -> np.ndarray:
    """Depth in metres, H x W float32; every invalid reading (0, negative, NaN, inf) becomes 0.

    ``.npy`` files hold metres directly; image files (16-bit PNG) hold ``metres * depth_scale``.
    """
    if path.endswith(".npy"):
        d = np.load(path).astype(np.float32)
    else:
        with Image.open(path) as im:
            raw = np.asarray(im)
        if raw.ndim == 3:
            raw = raw[..., 0]
        d = raw.astype(np.float32) / float(depth_scale)
    if d.ndim != 2:
        raise ValueError(f"{path}: depth must be a single-channel H x W image, got shape {d.shape}")
    bad = ~np.isfinite(d) | (d <= 0)
    if bad.any():
        d = d.copy()
        d[bad] = 0.0
    return d


def write_depth_png(path: str, depth_m: np.ndarray, depth_scale: float = 1000.0, compress_level: int = 1) -> None:
    """Write metres as a 16-bit PNG of ``round(depth * depth_scale)``.

    Invalid depth, and depth too far for 16 bits at this scale, is written as 0 (no return) rather than clipped,
    so that no wrong geometry is stored.
    """
    d = np.asarray(depth_m, dtype=np.float64) * float(depth_scale)
    ok = np.isfinite(d) & (d > 0) & (d <= 65535)
    q = np.where(ok, np.round(d), 0).astype(np.uint16)
    Image.fromarray(q).save(path, compress_level=compress_level)


def write_depth(path: str, depth_m: np.ndarray, depth_scale: float = 1000.0) -> None:
    """Write depth as ``.npy`` (float32 metres) or 16-bit PNG, chosen by the file extension."""
    if path.endswith(".npy"):
        np.save(path, np.asarray(depth_m, dtype=np.float32))
    else:
        write_depth_png(path, depth_m, depth_scale)


def _rle_counts_uncompressed(mask: np.ndarray) -> List[int]:
    """COCO run-length counts of a binary mask in column-major order, starting with a run of zeros."""
    flat = np.asarray(mask, dtype=bool).flatten(order="F")
    if flat.size == 0:
        return [0]
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat[0]:
        runs = [0] + runs
    return runs


def encode_mask(mask: np.ndarray) -> Dict[str, Any]:
    """COCO RLE of an H x W binary mask, JSON-ready.

    Compressed RLE (``counts`` a string) when pycocotools is installed, else uncompressed RLE (``counts`` a list
    of ints); both are standard COCO segmentations that pycocotools and Detectron2 decode.
    """
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    if _mask_util is not None:
        rle = _mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
        return {"size": [int(h), int(w)], "counts": rle["counts"].decode("ascii")}
    return {"size": [int(h), int(w)], "counts": _rle_counts_uncompressed(mask)}


def decode_segmentation(seg: Any, height: int, width: int) -> np.ndarray:
    """Binary H x W mask of a COCO segmentation (uncompressed RLE, compressed RLE or polygons)."""
    if isinstance(seg, dict) and isinstance(seg.get("counts"), list):
        h, w = seg["size"]
        flat = np.zeros(h * w, dtype=bool)
        pos, val = 0, False
        for n in seg["counts"]:
            if val:
                flat[pos:pos + n] = True
            pos += n
            val = not val
        return flat.reshape((w, h)).T.copy()
    if _mask_util is None:
        if isinstance(seg, list):
            from PIL import ImageDraw

            im = Image.new("L", (width, height), 0)
            for poly in seg:
                pts = [(poly[i], poly[i + 1]) for i in range(0, len(poly) - 1, 2)]
                if len(pts) >= 3:
                    ImageDraw.Draw(im).polygon(pts, fill=1)
            return np.asarray(im).astype(bool)
        raise RuntimeError("decoding compressed RLE needs pycocotools")
    if isinstance(seg, list):
        rles = _mask_util.frPyObjects(seg, height, width)
        rle = _mask_util.merge(rles)
    else:
        rle = dict(seg)
        if isinstance(rle["counts"], str):
            rle["counts"] = rle["counts"].encode("ascii")
    return _mask_util.decode(rle).astype(bool)


def mask_to_xywh(mask: np.ndarray) -> Optional[List[float]]:
    """Tight COCO box (x, y, w, h) in pixels of a binary mask; None for an empty mask.

    The box covers whole pixels: a single pixel at (u, v) gives ``[u, v, 1, 1]``.
    """
    ys = np.flatnonzero(mask.any(axis=1))
    if ys.size == 0:
        return None
    xs = np.flatnonzero(mask.any(axis=0))
    x0, x1, y0, y1 = int(xs[0]), int(xs[-1]) + 1, int(ys[0]), int(ys[-1]) + 1
    return [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]


class EmbodiedCocoWriter:
    """Collects images and annotations of an embodied dataset and writes its COCO JSON."""

    def __init__(self, categories: Sequence[str], info: Optional[Dict[str, Any]] = None):
        self.categories = [{"id": i + 1, "name": n} for i, n in enumerate(categories)]
        self.info = dict(info or {})
        self.images: List[Dict[str, Any]] = []
        self.annotations: List[Dict[str, Any]] = []

    def add_image(
        self,
        file_name: str,
        depth_file_name: str,
        height: int,
        width: int,
        intrinsics: np.ndarray,
        pose: np.ndarray,
        scene_id: str,
        episode_id,
        frame_index: int,
        depth_scale: float = 1000.0,
        **extra,
    ) -> int:
        """Add one frame; returns its image id (1-based, in insertion order)."""
        image_id = len(self.images) + 1
        entry = {
            "id": image_id,
            "file_name": file_name,
            "height": int(height),
            "width": int(width),
            "depth_file_name": depth_file_name,
            "depth_scale": float(depth_scale),
            "intrinsics": np.asarray(intrinsics, dtype=np.float64).reshape(3, 3).tolist(),
            "pose": np.asarray(pose, dtype=np.float64).reshape(4, 4).tolist(),
            "scene_id": str(scene_id),
            "episode_id": episode_id,
            "frame_index": int(frame_index),
        }
        entry.update(extra)
        self.images.append(entry)
        return image_id

    def add_annotation(self, image_id: int, category_id: int, bbox_xywh: Sequence[float], segmentation=None,
                       area: Optional[float] = None, **extra) -> int:
        ann_id = len(self.annotations) + 1
        bbox = [float(v) for v in bbox_xywh]
        ann = {
            "id": ann_id,
            "image_id": int(image_id),
            "category_id": int(category_id),
            "bbox": bbox,
            "area": float(area if area is not None else bbox[2] * bbox[3]),
            "iscrowd": 0,
        }
        if segmentation is not None:
            ann["segmentation"] = segmentation
        ann.update(extra)
        self.annotations.append(ann)
        return ann_id

    def to_dict(self) -> Dict[str, Any]:
        out = dict(self.info)
        out.update({"images": self.images, "annotations": self.annotations, "categories": self.categories})
        return out

    def save(self, path: str) -> None:
        text = json.dumps(self.to_dict()).encode("utf-8")
        atomic_write(path, lambda f: f.write(text))


def load_json(path: str) -> Dict[str, Any]:
    with open(path) as f:
        return json.load(f)
