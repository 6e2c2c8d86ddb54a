#!/usr/bin/env python
"""The demo of ``make demo``, on the embedded synthetic default.

INTERIM: training and AP50 evaluation (issue 6) are not built yet, so there is no trained detector to
compare with and without memory. Until then this demo runs the largest real end-to-end path that
exists, and says so in its output:

1. generates a small synthetic RGB-D split (cached under ``datasets/synthetic/demo_*``) with
   ``tools/make_synthetic.py``'s generator: an in-distribution test scene and an out-of-distribution one;
2. **memory recall with oracle detections** — walks each scene's episodes in order; for every frame it
   first *reads* the memory at the pixels of the frame's ground-truth objects, classifies each object by
   the class embedding nearest to its memory features, and only then *writes* the frame's objects (their
   masks, with the CLIP text embedding of their class as z_o). The printed table is the fraction of
   objects the memory recalls correctly before the detector sees them, with the memory persisting over
   the scene (the paper's protocol) vs. reset every episode. It exercises geometry, the growable grid and
   both object memories end to end; the detector is replaced by ground truth, so it measures memory and
   geometry, not detection;
3. runs the DETIC-style embodied detector (CenterNet2 + zero-shot CLIP head, **untrained weights**) over
   the test stream with ``EmbodiedPredictor``, memory on and off, and prints the per-frame time ratio;
4. writes ``output/demo/semantic_map.png`` (the memory as an explicit semantic map, Section VI) and
   ``output/demo/memory_readback.png`` (a frame, its ground truth, and the classes read back from memory).
"""
import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import detic_memory  # noqa: E402  (first: makes the python-only detectron2 importable)
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from detic_memory.data.classes import embedding_metadata  # noqa: E402
from detic_memory.data.format import decode_segmentation, load_json, read_depth, read_rgb  # noqa: E402
from detic_memory.data.register import load_embodied_json  # noqa: E402
from detic_memory.data.synthetic.generate import generate_split  # noqa: E402
from detic_memory.memory import ExplicitObjectMemory, ObjectObservations  # noqa: E402
from detic_memory.modeling import load_text_embeddings  # noqa: E402

PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128], [220, 190, 255], [170, 110, 40],
     [128, 0, 0], [170, 255, 195]], dtype=np.uint8,
)


def make_split(name, split, seed, args):
    folder = os.path.join(REPO, "datasets", "synthetic", f"demo_{name}")
    json_file = os.path.join(folder, "annotations.json")
    if os.path.isfile(json_file):
        print(f"[demo] using the cached synthetic split {folder}")
    else:
        print(f"[demo] generating the synthetic {split} split {folder}")
        generate_split(
            folder, split=split, scenes=1, episodes_per_scene=args.episodes, frames_per_episode=args.frames,
            size=(args.width, args.height), seed=seed,
        )
    return json_file


def class_names(json_file):
    return [c["name"] for c in sorted(load_json(json_file)["categories"], key=lambda c: c["id"])]


def class_embeddings(names):
    """L2-normalised CLIP text embeddings of ``names`` (the rows the dataset metadata names)."""
    meta = embedding_metadata(names)
    if not meta:
        raise SystemExit("[demo] needs the CLIP text embeddings in ../shared/data/clip/")
    table = load_text_embeddings(meta["embedding_file"], meta["embedding_rows"])
    return table / table.norm(dim=1, keepdim=True)


def frame_tensors(record):
    """depth, intrinsics, pose, GT masks and GT classes of one dataset dict (load_embodied_json)."""
    depth = torch.from_numpy(read_depth(record["depth_file_name"], record["depth_scale"]))
    height, width = record["height"], record["width"]
    anns = record["annotations"]
    masks = [torch.from_numpy(decode_segmentation(a["segmentation"], height, width).astype(bool)) for a in anns]
    masks = torch.stack(masks) if masks else torch.zeros(0, height, width, dtype=torch.bool)
    labels = torch.tensor([a["category_id"] for a in anns], dtype=torch.long)
    intrinsics = torch.tensor(record["intrinsics"], dtype=torch.float32)
    return depth, intrinsics, torch.tensor(record["pose"], dtype=torch.float32), masks, labels


def memory_recall(json_file, persist, embeddings):
    """Fraction of GT objects whose memory read (before their frame is written) gives their class."""
    records = load_embodied_json(json_file)
    memory = ExplicitObjectMemory(embeddings, occupancy_thresh=0.4, score_thresh=0.3)
    state = memory.init_state()
    recalled, total, last_episode, last = 0, 0, None, None
    for record in tqdm(records, desc=f"memory recall ({persist})", unit="frame", leave=False, mininterval=2.0):
        if persist == "episode" and record["episode_id"] != last_episode:
            state = memory.init_state()
        last_episode = record["episode_id"]
        depth, K, pose, masks, labels = frame_tensors(record)
        z_m = memory.read([state], depth[None], K[None], pose[None], [depth.shape])[0][0]  # (d2, H, W)
        if len(labels):
            # class of each object = the class embedding most of its memory pixels read back
            pixel_class = torch.where(z_m.abs().sum(0) > 0, (embeddings @ z_m.flatten(1)).argmax(0).view(depth.shape), -1)
            for mask, label in zip(masks, labels):
                votes = pixel_class[mask & (pixel_class >= 0)]
                total += 1
                if votes.numel() and torch.bincount(votes, minlength=len(embeddings)).argmax() == label:
                    recalled += 1
        observations = ObjectObservations(features=embeddings[labels], scores=torch.ones(len(labels)), masks=masks)
        memory.write([state], depth[None], K[None], pose[None], [observations])
        last = (record, z_m, masks, labels)
    return recalled / max(total, 1), total, memory, state, last


def save_semantic_map(memory, state, names, path):
    from PIL import Image

    cells = state.cells()
    labels = memory.cell_labels(state)
    lo = cells.min(0).values
    size = (cells.max(0).values - lo + 1).tolist()
    picture = np.zeros((size[0], size[1], 3), dtype=np.uint8)
    picture[:] = 40
    seen = (cells - lo).numpy()
    picture[seen[:, 0], seen[:, 1]] = 110  # observed, no object
    occupied = (labels >= 0).numpy()
    picture[seen[occupied, 0], seen[occupied, 1]] = PALETTE[labels[occupied].numpy() % len(PALETTE)]
    picture = np.flipud(np.transpose(picture, (1, 0, 2)))  # x to the right, y up
    scale = max(1, 480 // max(picture.shape[:2]))
    Image.fromarray(np.ascontiguousarray(picture)).resize(
        (picture.shape[1] * scale, picture.shape[0] * scale), Image.NEAREST
    ).save(path)
    present = sorted(set(labels[occupied].tolist()))
    return [names[i] for i in present]


def save_readback(last, embeddings, path):
    from PIL import Image

    record, z_m, masks, labels = last
    rgb = read_rgb(record["file_name"])
    gt = np.zeros_like(rgb)
    for mask, label in zip(masks.numpy(), labels.numpy()):
        gt[mask] = PALETTE[label % len(PALETTE)]
    has = (z_m.abs().sum(0) > 0).numpy()
    readback = np.zeros_like(rgb)
    cls = (embeddings @ z_m.flatten(1)).argmax(0).view(z_m.shape[1:]).numpy()
    readback[has] = PALETTE[cls[has] % len(PALETTE)]
    Image.fromarray(np.concatenate([rgb, gt, readback], axis=1)).save(path)


def detector_timing(json_file, frames):
    """Median per-frame time of the base detector and of the same detector with memory (same weights)."""
    from detectron2.config import get_cfg

    from detic_memory import EmbodiedPredictor, add_detic_memory_config, build_model

    images = load_embodied_json(json_file)[:frames]
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(REPO, "configs", "Detic-C2_R50_FPN_MP3D15.yaml"))
    cfg.MODEL.DEVICE = "cuda" if torch.cuda.is_available() else "cpu"
    cfg.MODEL.RESNETS.DEPTH = 18  # CPU-sized
    cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 64
    cfg.INPUT.MIN_SIZE_TEST = images[0]["height"]
    torch.manual_seed(0)
    base = build_model(cfg).eval()
    cfg.MODEL.MEMORY.ENABLED = True
    predictor = EmbodiedPredictor(cfg)
    predictor.model.load_state_dict(base.state_dict(), strict=False)  # same weights (W_m stays 0)
    base_times, memory_times = [], []
    for image in tqdm(images, desc="detector, memory off / on", unit="frame", leave=False, mininterval=2.0):
        rgb = read_rgb(image["file_name"])
        depth = read_depth(image["depth_file_name"], image["depth_scale"])
        inputs = {"image": torch.as_tensor(rgb.transpose(2, 0, 1).astype("float32")),
                  "height": rgb.shape[0], "width": rgb.shape[1]}
        start = time.perf_counter()
        with torch.no_grad():
            base([inputs])
        base_times.append(time.perf_counter() - start)
        start = time.perf_counter()
        predictor(rgb, depth, image["intrinsics"], image["pose"], stream_id=image["scene_id"])
        memory_times.append(time.perf_counter() - start)
    return statistics.median(base_times[1:] or base_times), statistics.median(memory_times[1:] or memory_times)


def main(argv=None):
    parser = argparse.ArgumentParser(description="make demo (interim; see the module docstring)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--detector-frames", type=int, default=8)
    parser.add_argument("--output", default=os.path.join(REPO, "output", "demo"))
    args = parser.parse_args(argv)
    start = time.time()
    print("[demo] INTERIM demo: training and AP50 evaluation are not built yet (issue 6); this runs memory recall\n"
          "[demo] with oracle (ground-truth) detections and times the untrained embodied detector.")
    os.makedirs(args.output, exist_ok=True)
    splits = {"test": make_split("test", "test", 1000, args), "ood": make_split("ood", "ood", 2000, args)}

    rows = []
    for name, json_file in splits.items():
        names = class_names(json_file)
        embeddings = class_embeddings(names)
        for persist in ("scene", "episode"):
            recall, total, memory, state, last = memory_recall(json_file, persist, embeddings)
            rows.append((name, persist, recall, total, state.num_cells, state.observed_area_m2))
            if name == "test" and persist == "scene":
                present = save_semantic_map(memory, state, names, os.path.join(args.output, "semantic_map.png"))
                save_readback(last, embeddings, os.path.join(args.output, "memory_readback.png"))

    print("\nMemory recall with oracle detections (fraction of ground-truth objects whose class the memory")
    print("reads back correctly before their frame is written; not AP50):")
    print(f"{'split':<6} {'memory persists':<16} {'recall':>7} {'objects':>8} {'cells':>7} {'area m2':>8}")
    for name, persist, recall, total, cells, area in rows:
        print(f"{name:<6} {'scene' if persist == 'scene' else 'per episode':<16} {100 * recall:>6.1f}% {total:>8d} {cells:>7d} {area:>8.1f}")
    print(f"\n[demo] semantic map of the test scene's memory: {os.path.join(args.output, 'semantic_map.png')}"
          f" (classes present: {', '.join(present)})")
    print(f"[demo] frame / ground truth / classes read from memory: {os.path.join(args.output, 'memory_readback.png')}")

    base_time, memory_time = detector_timing(splits["test"], args.detector_frames)
    print(f"\nUntrained DETIC-style embodied detector (CenterNet2 R18-FPN, zero-shot CLIP head), "
          f"{args.width}x{args.height}, median per frame:")
    print(f"  memory off {1000 * base_time:.0f} ms | memory on (read + write) {1000 * memory_time:.0f} ms | "
          f"ratio {memory_time / base_time:.3f}")
    summary = {"recall": [dict(zip(("split", "persist", "recall", "objects", "cells", "area_m2"), r)) for r in rows],
               "detector_ms": {"memory_off": 1000 * base_time, "memory_on": 1000 * memory_time}}
    with open(os.path.join(args.output, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(f"[demo] done in {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
