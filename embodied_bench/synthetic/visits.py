"""Visits of one synthetic place, some objects moved between them, as the paper's robot traversed an office three
times (two clockwise, one anti-clockwise) with some objects moved (Section VI).

:func:`render_visits` writes one dataset folder per visit (the project's format, ``annotations.json`` over
``rgb/`` and ``depth/``), all with the scene id of the place:

- visit 1: the scene as built, walked along a path of random episodes made smooth as a robot's camera records it
  (``substeps`` frames for each step of the path: consecutive frames overlap, as the paper's 16 Hz recordings do,
  and the object-recall task's 5-consecutive-frame rule can be met), cut to ``frames_per_visit`` frames;
- visit 2: ``swaps`` pairs of movable objects swapped (:func:`~embodied_bench.synthetic.rearrange.swap_objects`),
  the same path;
- visit 3: ``swaps`` more pairs swapped, the path walked backwards (the camera turned to face the other way).

A pose is dropped from every visit when the camera stands within the robot's radius of any object's footprint in
any of the arrangements (a moved object may stand where the first arrangement's path went).
"""
import os
from typing import Dict, List

import numpy as np
from PIL import Image

from detic_memory.data.classes import PAPER_15_CLASSES
from detic_memory.data.format import EmbodiedCocoWriter, write_depth_png

from .generate import DEPTH_SCALE, SPLITS, frame_annotations, min_instance_area
from .paths import interpolate_poses, largest_component, sample_episode
from .rearrange import _instance_boxes, swap_objects
from .render import Renderer
from .scene import ROBOT_RADIUS, build_scene
from .styles import style_for_split

__all__ = ["render_visits", "turned_around"]


def turned_around(pose: np.ndarray) -> np.ndarray:
    """The camera pose turned by 180 degrees about the world's up (z) axis through the camera."""
    flip = np.diag([-1.0, -1.0, 1.0])
    out = pose.copy()
    out[:3, :3] = flip @ pose[:3, :3]
    return out


def _blocked(scenes, positions: np.ndarray) -> np.ndarray:
    """Whether each camera position (N x 2) is within the robot radius of a labelled object's footprint in any of
    ``scenes``."""
    blocked = np.zeros(len(positions), dtype=bool)
    for scene in scenes:
        _, lo, hi = _instance_boxes(scene)
        near = ((positions[:, None, 0] > lo[None, :, 0] - ROBOT_RADIUS) &
                (positions[:, None, 0] < hi[None, :, 0] + ROBOT_RADIUS) &
                (positions[:, None, 1] > lo[None, :, 1] - ROBOT_RADIUS) &
                (positions[:, None, 1] < hi[None, :, 1] + ROBOT_RADIUS))
        blocked |= near.any(axis=1)
    return blocked


def render_visits(output: str, scene_index: int = 0, split: str = "test", seed: int = 9000, visits: int = 3,
                  swaps: int = 2, frames_per_visit: int = 200, substeps: int = 4, episode_steps: int = 20,
                  size=(160, 120), hfov: float = 90.0, camera_height: float = 1.25, place: str = "") -> Dict:
    """Render the visits of one place into ``output/visit_<k>/`` (k = 1..visits); returns what was made: the
    folders, the swapped pairs (instance ids and classes) of each visit, the frames kept. The path is made of random
    episodes of ``episode_steps`` steps, each step ``substeps`` frames, until ``frames_per_visit`` frames are clear
    of every arrangement's objects; the frames are numbered in episodes of ``episode_steps * substeps``."""
    if visits < 1:
        raise ValueError(f"visits must be >= 1, got {visits}")
    style = style_for_split(split)
    base = build_scene(np.random.default_rng([seed, SPLITS[split], scene_index]), style)
    place = place or f"place_{split}_{scene_index:04d}"
    rng = np.random.default_rng([seed, SPLITS[split], scene_index, 1000])
    arrangements, moved = [base], [[]]
    for _ in range(1, visits):
        scene, pairs = swap_objects(arrangements[-1], swaps, rng)
        arrangements.append(scene)
        moved.append([(int(a), int(b), PAPER_15_CLASSES[base.instance_category[a] - 1],
                       PAPER_15_CLASSES[base.instance_category[b] - 1]) for a, b in pairs])
    nav = largest_component(base.nav_free)
    path: List[np.ndarray] = []
    e = 0
    while len(path) < frames_per_visit:
        if e >= 100 + frames_per_visit:
            raise ValueError(f"scene {scene_index}: fewer than {frames_per_visit} clear frames in {e} episodes")
        episode_rng = np.random.default_rng([seed, SPLITS[split], scene_index, e + 1])
        poses = interpolate_poses(sample_episode(base, episode_rng, episode_steps, nav, camera_height), substeps)
        clear = ~_blocked(arrangements, np.array([pose[:2, 3] for pose in poses]))
        path += [pose for pose, ok in zip(poses, clear) if ok]
        e += 1
    path = path[:frames_per_visit]
    frames = episode_steps * substeps
    width, height = size
    min_area = min_instance_area(width, height)
    folders = []
    for v, scene in enumerate(arrangements, start=1):
        folder = os.path.join(output, f"visit_{v}")
        for sub in ("rgb", "depth"):
            os.makedirs(os.path.join(folder, sub), exist_ok=True)
        renderer = Renderer(scene, width, height, hfov)
        render_rng = np.random.default_rng([seed, SPLITS[split], scene_index, 2000 + v])
        walk = path if v < 3 else [turned_around(pose) for pose in reversed(path)]
        writer = EmbodiedCocoWriter(PAPER_15_CLASSES, info={
            "info": {"description": f"visit {v} of {place} (tools/visits_experiment.py)", "seed": seed},
            "moved": moved[v - 1], "embedding_file": "mp3d_clip.npy"})
        for n, pose in enumerate(walk):
            fr = renderer.render(pose, render_rng)
            stem = f"{n:04d}"
            rgb_rel, depth_rel = f"rgb/{stem}.jpg", f"depth/{stem}.png"
            Image.fromarray(fr["rgb"]).save(os.path.join(folder, rgb_rel), quality=92)
            write_depth_png(os.path.join(folder, depth_rel), fr["depth"], DEPTH_SCALE)
            image_id = writer.add_image(rgb_rel, depth_rel, height, width, fr["K"], pose, place, n // frames,
                                        n % frames, DEPTH_SCALE)
            for a in frame_annotations(fr["instance"], scene, min_area):
                writer.add_annotation(image_id, a.pop("category_id"), a.pop("bbox"), a.pop("segmentation"),
                                      a.pop("area"), **a)
        writer.save(os.path.join(folder, "annotations.json"))
        folders.append(folder)
    return {"place": place, "folders": folders, "moved": moved, "frames": len(path), "episodes_walked": e,
            "turned_around_visit": 3 if visits >= 3 else None}
