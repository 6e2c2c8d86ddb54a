"""Write a synthetic embodied split to disk in the project's dataset format.

Layout of ``output`` (the split folder)::

    annotations.json                      COCO JSON with the embodied image fields (datasets/README.md)
    rgb/<scene_id>/<episode>_<frame>.jpg  RGB
    depth/<scene_id>/<episode>_<frame>.png  16-bit depth, millimetres (depth_scale 1000)

Deterministic: scene ``s`` of split ``x`` with seed ``S`` depends only on (S, x, s), and episode ``e`` of it only
on (S, x, s, e); generating more scenes or episodes keeps the earlier ones identical.
"""
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Dict, List, Tuple

import numpy as np
from PIL import Image

from detic_memory.data.classes import PAPER_15_CLASSES
from detic_memory.data.format import EmbodiedCocoWriter, encode_mask, mask_to_xywh, write_depth_png

from .paths import largest_component, sample_episode
from .render import Renderer
from .scene import build_scene
from .styles import style_for_split

__all__ = ["SPLITS", "scene_id_for", "render_episode", "frame_annotations", "generate_split", "generate_split_cached"]

SPLITS = {"train": 0, "val": 1, "test": 2, "ood": 3}
DEPTH_SCALE = 1000.0


def scene_id_for(split: str, index: int) -> str:
    return f"synth_{split}_{index:04d}"


def min_instance_area(width: int, height: int) -> int:
    """Smallest visible area (pixels) an instance needs to be annotated: 0.04 % of the image, at least 16."""
    return max(16, int(round(0.0004 * width * height)))


def render_episode(scene, renderer: Renderer, nav, seed: int, split: str, scene_index: int, episode: int,
                   frames: int, camera_height: float = 1.25):
    """Poses and rendered frames of one episode (a list of dicts from :meth:`Renderer.render` plus ``pose``)."""
    rng = np.random.default_rng([seed, SPLITS[split], scene_index, episode + 1])
    poses = sample_episode(scene, rng, frames, nav, camera_height)
    out = []
    for pose in poses:
        frame = renderer.render(pose, rng)
        frame["pose"] = pose
        out.append(frame)
    return out


def frame_annotations(instance: np.ndarray, scene, min_area: int) -> List[Dict]:
    """The annotations of a rendered frame's instance map: every labelled instance with at least ``min_area``
    visible pixels (category_id, bbox XYWH, RLE segmentation, area, instance_id, truncated)."""
    anns = []
    ids, counts = np.unique(instance, return_counts=True)
    for iid, cnt in zip(ids, counts):
        cat = int(scene.instance_category[iid]) if iid > 0 else 0
        if cat == 0 or cnt < min_area:
            continue
        mask = instance == iid
        truncated = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        anns.append(dict(category_id=cat, bbox=mask_to_xywh(mask), segmentation=encode_mask(mask), area=float(cnt),
                         instance_id=int(iid), truncated=truncated))
    return anns


def _scene_job(args) -> Tuple[List[Dict], List[Dict], int]:
    (output, split, seed, s_idx, episodes, frames, width, height, hfov, cam_h, quality, progress_q) = args
    style = style_for_split(split)
    scene = build_scene(np.random.default_rng([seed, SPLITS[split], s_idx]), style)
    nav = largest_component(scene.nav_free)
    renderer = Renderer(scene, width, height, hfov)
    sid = scene_id_for(split, s_idx)
    os.makedirs(os.path.join(output, "rgb", sid), exist_ok=True)
    os.makedirs(os.path.join(output, "depth", sid), exist_ok=True)
    min_area = min_instance_area(width, height)
    images, anns = [], []
    for e in range(episodes):
        for f, fr in enumerate(render_episode(scene, renderer, nav, seed, split, s_idx, e, frames, cam_h)):
            stem = f"{e:03d}_{f:02d}"
            rgb_rel = f"rgb/{sid}/{stem}.jpg"
            depth_rel = f"depth/{sid}/{stem}.png"
            Image.fromarray(fr["rgb"]).save(os.path.join(output, rgb_rel), quality=quality)
            write_depth_png(os.path.join(output, depth_rel), fr["depth"], DEPTH_SCALE)
            local_id = len(images)
            images.append(dict(file_name=rgb_rel, depth_file_name=depth_rel, height=height, width=width,
                               intrinsics=fr["K"], pose=fr["pose"], scene_id=sid, episode_id=e, frame_index=f,
                               depth_scale=DEPTH_SCALE))
            anns += [dict(image=local_id, **a) for a in frame_annotations(fr["instance"], scene, min_area)]
            if progress_q is not None:
                progress_q.put(1)
    return images, anns, s_idx


def generate_split(output: str, split: str = "train", scenes: int = 1, episodes_per_scene: int = 50,
                   frames_per_episode: int = 20, size: Tuple[int, int] = (640, 480), seed: int = 0,
                   hfov: float = 90.0, camera_height: float = 1.25, jpeg_quality: int = 92, workers: int = 1,
                   progress: bool = True) -> Dict:
    """Render ``scenes`` x ``episodes_per_scene`` x ``frames_per_episode`` frames into ``output``.

    Returns statistics: frames, seconds, frames_per_second, bytes on disk, annotations.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    width, height = size
    os.makedirs(output, exist_ok=True)
    total = scenes * episodes_per_scene * frames_per_episode
    t0 = time.time()
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=total, desc=f"synthetic {split}", unit="frame")
        except ImportError:  # pragma: no cover
            bar = None
    results = []
    jobs = [(output, split, seed, s, episodes_per_scene, frames_per_episode, width, height, hfov, camera_height,
             jpeg_quality) for s in range(scenes)]
    if workers <= 1 or scenes <= 1:
        class _Q:
            def put(self, n):
                if bar is not None:
                    bar.update(n)

        for job in jobs:
            results.append(_scene_job(job + (_Q(),)))
    else:
        import multiprocessing as mp

        with mp.Manager() as manager:
            q = manager.Queue()
            with ProcessPoolExecutor(max_workers=workers) as ex:
                futs = [ex.submit(_scene_job, job + (q,)) for job in jobs]
                done = 0
                while done < total:
                    q.get()
                    done += 1
                    if bar is not None:
                        bar.update(1)
                results = [f.result() for f in futs]
    if bar is not None:
        bar.close()
    elapsed = time.time() - t0

    style = style_for_split(split)
    writer = EmbodiedCocoWriter(PAPER_15_CLASSES, info={
        "info": {"description": f"detic_memory synthetic embodied scenes, split {split}", "version": "1.0",
                 "generator": "tools/make_synthetic.py", "seed": seed, "width": width, "height": height,
                 "hfov_deg": hfov, "camera_height": camera_height, "episodes_per_scene": episodes_per_scene,
                 "frames_per_episode": frames_per_episode},
        "style": style.name,
        "split": split,
        "embedding_file": "mp3d_clip.npy",
    })
    for images, anns, _ in sorted(results, key=lambda r: r[2]):
        ids = [writer.add_image(**im) for im in images]
        for a in anns:
            a = dict(a)
            image_id = ids[a.pop("image")]
            writer.add_annotation(image_id, a.pop("category_id"), a.pop("bbox"), a.pop("segmentation"),
                                  a.pop("area"), **a)
    writer.save(os.path.join(output, "annotations.json"))
    nbytes = 0
    for root, _, files in os.walk(output):
        nbytes += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return {"frames": total, "seconds": elapsed, "frames_per_second": total / max(elapsed, 1e-9), "bytes": nbytes,
            "bytes_per_1000_frames": nbytes / max(total, 1) * 1000, "annotations": len(writer.annotations),
            "output": output}


SPLIT_STAMP = "split_stamp.json"


def generate_split_cached(output: str, split: str, scenes: int, episodes_per_scene: int, frames_per_episode: int,
                          size: Tuple[int, int], seed: int, workers: int = 1, progress: bool = True) -> bool:
    """:func:`generate_split` unless ``output`` already holds the split these arguments make (a stamp file records
    them next to ``annotations.json``). Returns True when it generated the split."""
    import json

    from detic_memory.io import atomic_write

    key = dict(split=split, scenes=scenes, episodes=episodes_per_scene, frames=frames_per_episode, size=list(size),
               seed=seed)
    stamp = os.path.join(output, SPLIT_STAMP)
    if os.path.isfile(stamp) and os.path.isfile(os.path.join(output, "annotations.json")):
        with open(stamp) as f:
            if json.load(f) == key:
                return False
    generate_split(output, split=split, scenes=scenes, episodes_per_scene=episodes_per_scene,
                   frames_per_episode=frames_per_episode, size=tuple(size), seed=seed, workers=workers,
                   progress=progress)
    atomic_write(stamp, lambda f: f.write(json.dumps(key).encode()))
    return True
