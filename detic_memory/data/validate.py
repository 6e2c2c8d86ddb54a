"""Validator of embodied episode datasets: reports every problem with its file and field.

Used by ``tools/validate_dataset.py`` and by tests; it runs before training so that a broken dataset fails with a
list of precise messages instead of an exception deep inside a data loader.
"""
import math
import os
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np
from PIL import Image

from ..geometry import camera_problem, intrinsics_problem
from .format import load_json, read_depth

__all__ = ["Problem", "ValidationReport", "validate_dataset", "validate_dict"]


@dataclass
class Problem:
    file: str
    where: str  # e.g. "images[3] (id=4)"
    field: str  # e.g. "pose"
    message: str
    severity: str = "error"  # "error" | "warning"

    def __str__(self) -> str:
        return f"{self.severity.upper()}: {self.file}: {self.where}: {self.field}: {self.message}"


@dataclass
class ValidationReport:
    json_file: str
    problems: List[Problem] = field(default_factory=list)
    num_images: int = 0
    num_annotations: int = 0
    num_scenes: int = 0
    num_episodes: int = 0

    @property
    def errors(self) -> List[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> List[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def summary(self) -> str:
        return (f"{self.json_file}: {self.num_images} images, {self.num_annotations} annotations, "
                f"{self.num_scenes} scenes, {self.num_episodes} episodes; "
                f"{len(self.errors)} errors, {len(self.warnings)} warnings")

    def format(self, max_lines: Optional[int] = None) -> str:
        lines = [str(p) for p in self.problems]
        if max_lines is not None and len(lines) > max_lines:
            lines = lines[:max_lines] + [f"... and {len(self.problems) - max_lines} more"]
        return "\n".join(lines + [self.summary()])


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _camera_problem(key: str, value) -> Optional[str]:
    """What is wrong with an image's ``intrinsics`` or ``pose`` (the one camera check,
    :func:`~detic_memory.geometry.camera_problem`), or None."""
    if value is None:
        return "missing"
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return f"not a matrix of numbers: {value!r}"
    problem = camera_problem(**{key: matrix})
    return None if problem is None else f"the {key} {problem[1]}"


def _matrix(value, n) -> Optional[np.ndarray]:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        return None
    return m


def validate_dataset(json_file: str, image_root: Optional[str] = None, check_files: bool = True,
                     check_depth_content: bool = True) -> ValidationReport:
    """Validate a dataset JSON and (optionally) the files it names.

    Args:
        json_file: the COCO JSON.
        image_root: folder that ``file_name`` / ``depth_file_name`` are relative to (default: the JSON's folder).
        check_files: check that RGB and depth files exist and have the stated size.
        check_depth_content: also read every depth file (size, some valid readings).
    """
    report = ValidationReport(json_file)
    try:
        data = load_json(json_file)
    except (OSError, ValueError) as e:
        report.problems.append(Problem(json_file, "file", "-", f"cannot read JSON: {e}"))
        return report
    if image_root is None:
        image_root = os.path.dirname(os.path.abspath(json_file))
    return validate_dict(data, image_root, json_file, check_files, check_depth_content, report)


def validate_dict(data: Dict[str, Any], image_root: Optional[str], json_file: str = "<dict>", check_files: bool = True,
                  check_depth_content: bool = True, report: Optional[ValidationReport] = None) -> ValidationReport:
    report = report or ValidationReport(json_file)
    P = report.problems

    def add(where, fld, msg, severity="error", file=json_file):
        P.append(Problem(file, where, fld, msg, severity))

    for key in ("images", "annotations", "categories"):
        if not isinstance(data.get(key), list):
            add("top level", key, "missing or not a list")
    if any(p.where == "top level" and p.field in ("images", "categories") for p in P):
        return report
    annotations = data.get("annotations") if isinstance(data.get("annotations"), list) else []

    # categories
    cat_ids = set()
    for i, c in enumerate(data["categories"]):
        where = f"categories[{i}]"
        if not isinstance(c, dict) or not isinstance(c.get("id"), int) or isinstance(c.get("id"), bool):
            add(where, "id", "missing or not an integer")
            continue
        if c["id"] in cat_ids:
            add(where, "id", f"duplicate category id {c['id']}")
        cat_ids.add(c["id"])
        if not isinstance(c.get("name"), str) or not c["name"]:
            add(where, "name", "missing or empty")

    # images
    images = data["images"]
    report.num_images = len(images)
    image_sizes: Dict[int, tuple] = {}
    episodes: Dict[tuple, List[tuple]] = defaultdict(list)  # (scene, episode) -> [(frame_index, list position)]
    seen_files: Dict[str, str] = {}
    for i, im in enumerate(images):
        if not isinstance(im, dict):
            add(f"images[{i}]", "-", "not an object")
            continue
        iid = im.get("id")
        where = f"images[{i}] (id={iid})"
        if not isinstance(iid, int) or isinstance(iid, bool):
            add(where, "id", "missing or not an integer")
        elif iid in image_sizes:
            add(where, "id", f"duplicate image id {iid}")
        h, w = im.get("height"), im.get("width")
        if not (isinstance(h, int) and isinstance(w, int) and h > 0 and w > 0):
            add(where, "height/width", f"must be positive integers, got {h!r} x {w!r}")
            h = w = None
        if isinstance(iid, int) and iid not in image_sizes:
            image_sizes[iid] = (h, w)

        for key in ("file_name", "depth_file_name"):
            fn = im.get(key)
            if not isinstance(fn, str) or not fn:
                add(where, key, "missing" if fn is None else f"not a file name: {fn!r}")
                continue
            if fn in seen_files:
                add(where, key, f"same file as {seen_files[fn]}")
            seen_files[fn] = f"{where}.{key}"
            path = fn if os.path.isabs(fn) or image_root is None else os.path.join(image_root, fn)
            if check_files:
                if not os.path.isfile(path):
                    add(where, key, f"file not found: {path}")
                    continue
                if key == "file_name" and h is not None:
                    try:
                        with Image.open(path) as pim:
                            size = pim.size
                        if size != (w, h):
                            add(where, key, f"image is {size[0]}x{size[1]}, entry says {w}x{h}", file=path)
                    except OSError as e:
                        add(where, key, f"cannot open image: {e}", file=path)
                if key == "depth_file_name" and check_depth_content:
                    try:
                        d = read_depth(path, float(im.get("depth_scale") or 1000.0))
                        if h is not None and d.shape != (h, w):
                            add(where, key, f"depth is {d.shape[1]}x{d.shape[0]}, entry says {w}x{h}", file=path)
                        if not (d > 0).any():
                            add(where, key, "no valid depth reading in the whole image", "warning", file=path)
                    except (OSError, ValueError) as e:
                        add(where, key, f"cannot read depth: {e}", file=path)

        fn = im.get("depth_file_name")
        scale = im.get("depth_scale")
        if isinstance(fn, str) and not fn.endswith(".npy"):
            if not _is_number(scale) or scale <= 0:
                add(where, "depth_scale", f"must be a positive number for image depth files, got {scale!r}")

        for key in ("intrinsics", "pose"):
            problem = _camera_problem(key, im.get(key))
            if problem is not None:
                add(where, key, problem)
        K = _matrix(im.get("intrinsics"), 3)
        if K is not None and intrinsics_problem(K) is None:
            if abs(K[0, 1]) > 1e-6 or abs(K[1, 0]) > 1e-6:
                add(where, "intrinsics", "has skew / off-diagonal terms; expected a pinhole K", "warning")
            if h is not None and not (-0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
                add(where, "intrinsics", f"principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) outside the image",
                    "warning")


        sid, eid, fi = im.get("scene_id"), im.get("episode_id"), im.get("frame_index")
        if not isinstance(sid, str) or not sid:
            add(where, "scene_id", f"missing or not a non-empty string: {sid!r}")
            sid = None
        if eid is None or isinstance(eid, bool) or not isinstance(eid, (str, int)):
            add(where, "episode_id", f"missing or not a string/integer: {eid!r}")
            eid = None
        if not isinstance(fi, int) or isinstance(fi, bool) or fi < 0:
            add(where, "frame_index", f"missing or not a non-negative integer: {fi!r}")
            fi = None
        if sid is not None and eid is not None and fi is not None:
            episodes[(sid, eid)].append((fi, i))

    # frames of each episode: unique, contiguous from 0, listed in order
    for (sid, eid), frames in episodes.items():
        where = f"scene {sid!r} episode {eid!r}"
        idx = [f for f, _ in frames]
        counts = defaultdict(list)
        for f, pos in frames:
            counts[f].append(pos)
        for f, positions in sorted(counts.items()):
            if len(positions) > 1:
                add(where, "frame_index", f"frame {f} appears {len(positions)} times (images{positions})")
        uniq = sorted(counts)
        missing = sorted(set(range(uniq[-1] + 1)) - set(uniq)) if uniq else []
        if missing:
            shown = missing[:10]
            add(where, "frame_index", f"frames missing: {shown}{' ...' if len(missing) > 10 else ''} "
                                      f"(episode has frames {uniq[0]}..{uniq[-1]})")
        if any(b < a for a, b in zip(idx, idx[1:])):
            add(where, "frame_index", "frames are listed out of order in 'images' (loaders sort them by "
                                      "frame_index)", "warning")
    report.num_episodes = len(episodes)
    report.num_scenes = len({s for s, _ in episodes})

    # annotations
    report.num_annotations = len(annotations)
    ann_ids = set()
    for i, a in enumerate(annotations):
        if not isinstance(a, dict):
            add(f"annotations[{i}]", "-", "not an object")
            continue
        where = f"annotations[{i}] (id={a.get('id')}, image_id={a.get('image_id')})"
        aid = a.get("id")
        if not isinstance(aid, int) or isinstance(aid, bool):
            add(where, "id", "missing or not an integer")
        elif aid in ann_ids:
            add(where, "id", f"duplicate annotation id {aid}")
        else:
            ann_ids.add(aid)
        if a.get("image_id") not in image_sizes:
            add(where, "image_id", "refers to no image")
            h = w = None
        else:
            h, w = image_sizes[a["image_id"]]
        if a.get("category_id") not in cat_ids:
            add(where, "category_id", f"unknown category {a.get('category_id')!r}")
        box = a.get("bbox")
        if not (isinstance(box, list) and len(box) == 4 and all(_is_number(v) for v in box)):
            add(where, "bbox", f"must be 4 finite numbers [x, y, w, h], got {box!r}")
        else:
            x, y, bw, bh = box
            if bw <= 0 or bh <= 0:
                add(where, "bbox", f"empty box (w={bw}, h={bh})")
            if h is not None and (x < -0.5 or y < -0.5 or x + bw > w + 0.5 or y + bh > h + 0.5):
                add(where, "bbox", f"box {box} lies outside the {w}x{h} image")
        seg = a.get("segmentation")
        if seg is not None:
            if isinstance(seg, dict):
                size, counts = seg.get("size"), seg.get("counts")
                if not (isinstance(size, list) and len(size) == 2) or counts is None:
                    add(where, "segmentation", "RLE needs 'size' [h, w] and 'counts'")
                elif h is not None and tuple(size) != (h, w):
                    add(where, "segmentation", f"RLE size {size} differs from the image's [{h}, {w}]")
                elif isinstance(counts, list) and sum(counts) != size[0] * size[1]:
                    add(where, "segmentation", "uncompressed RLE counts do not add up to h*w")
            elif isinstance(seg, list):
                if not all(isinstance(p, list) and len(p) >= 6 and len(p) % 2 == 0 for p in seg):
                    add(where, "segmentation", "polygons must be lists of >= 3 (x, y) pairs")
            else:
                add(where, "segmentation", "must be an RLE dict or a list of polygons")
    return report
