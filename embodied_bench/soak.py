"""A soak run: one ``EmbodiedPredictor`` over many frames looping over one area, as a robot patrolling a room for
hours (``tools/benchmark_memory.py --soak N``).

The detector is the synthetic benchmark's (``configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml``,
160 x 120 frames; random weights unless ``--weights``), every detection written (tau_s 0; the config's 50 a frame).
The camera walks a circle of ``radius`` metres in ``period`` frames, looking outwards at walls 2.5-7 m away over a
floor 1.25 m below, so after the first lap the memory holds the area and stops growing: what grows after that is a
leak. Frames are made once per position of the lap and reused.

Reported: the process's resident memory (``/proc/self/statm``) after the warm-up (the first tenth) and at the end, the
memory state's own bytes at both, the growth of the resident memory beyond the memory's own growth, and the median
per-frame time of the first and last tenths (their ratio: the drift).
"""
import gc
import math
import os
import statistics
import time
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from detic_memory import EmbodiedPredictor
from detic_memory.config import load_config
from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta
from detic_memory.paths import resolve_project_path

__all__ = ["SOAK_CONFIG", "SOAK_DESCRIPTION", "resident_bytes", "lap_frames", "median_ms", "drift_figures", "run_soak"]

SOAK_DESCRIPTION = (
    "A long run: one EmbodiedPredictor (the synthetic R18 detector at 160x120, random weights, every detection written "
    "to the implicit object memory) over frames looping over one area, a lap of 200 frames on a 1.5 m circle, so "
    "the map stops growing after the first lap (embodied_bench/soak.py). Goals: resident memory growth after the "
    "warm-up (the first tenth) under 50 MB beyond the memory's own growth, per-frame time drift (last tenth over "
    "first) under 10 %.")

SOAK_CONFIG = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"
W, H = 160, 120
CAMERA_HEIGHT = 1.25


def resident_bytes() -> Optional[int]:
    """The process's resident set size in bytes (Linux ``/proc/self/statm``), or None where it cannot be read."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def lap_frames(period: int, radius: float = 1.5, seed: int = 0, size: Tuple[int, int] = (W, H)) -> List[tuple]:
    """The ``period`` frames of one lap at ``size`` (W, H; the soak's 160 x 120 by default): (rgb uint8 H x W x 3,
    depth H x W metres, K 3 x 3, pose 4 x 4)."""
    W, H = size
    gen = np.random.default_rng(seed)
    K = intrinsics_from_fov(90.0, W, H).numpy()
    v = np.arange(H, dtype=np.float32)[:, None]
    u = np.arange(W, dtype=np.float32)[None, :]
    floor = np.where(v > K[1, 2], CAMERA_HEIGHT * K[1, 1] / np.maximum(v - K[1, 2], 1e-3), np.inf)
    frames = []
    for k in range(period):
        angle = 2 * math.pi * k / period
        wall = 4.75 + 2.25 * np.sin(u / W * 3.0 + 2.0 * angle)
        depth = np.minimum(floor, wall).astype(np.float32)
        shade = (255 * np.clip(depth / 10.0, 0, 1)).astype(np.uint8)
        rgb = (shade[..., None] // 2 + gen.integers(0, 64, (H, W, 3), dtype=np.uint8)).astype(np.uint8)
        pose = pose_from_xyz_theta(radius * math.cos(angle), radius * math.sin(angle), CAMERA_HEIGHT, angle).numpy()
        frames.append((rgb, depth, K, pose))
    return frames


def median_ms(values: Sequence[float]) -> float:
    return round(1e3 * statistics.median(values), 3)


def drift_figures(seconds: Sequence[float], warm: Dict, end: Dict) -> Dict:
    """What a soak reports of its per-frame ``seconds`` (the medians of the first and last tenths, their drift) and of
    its marks ``warm`` and ``end`` (``resident_bytes`` and ``memory_bytes`` after the warm-up and at the end): the
    resident memory's growth, the memory state's, and the growth beyond it (where the resident size is known)."""
    tenth = len(seconds) // 10
    first, last = median_ms(seconds[:tenth]), median_ms(seconds[-tenth:])
    out = {"first_tenth_ms": first, "last_tenth_ms": last, "time_drift_percent": round(100 * (last / first - 1), 2)}
    if warm["resident_bytes"] is not None and end["resident_bytes"] is not None:
        growth = end["resident_bytes"] - warm["resident_bytes"]
        memory_growth = end["memory_bytes"] - warm["memory_bytes"]
        out["resident_growth_mb"] = round(growth / 1e6, 3)
        out["memory_growth_mb"] = round(memory_growth / 1e6, 3)
        out["growth_beyond_memory_mb"] = round((growth - memory_growth) / 1e6, 3)
    return out


def run_soak(frames: int, period: int = 200, weights: str = "", device: str = "cpu", config_file: str = SOAK_CONFIG,
             opts: Sequence[str] = (), say=print) -> Dict:
    """Run the soak (see the module's documentation) over ``frames`` frames; returns the figures."""
    if frames < 20:
        raise ValueError(f"--soak {frames}: at least 20 frames (a tenth of them is the warm-up)")
    cfg = load_config(resolve_project_path(config_file),
                      ["MODEL.WEIGHTS", weights, "MODEL.DEVICE", device, "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                       "MODEL.MEMORY.SCORE_THRESH", "0.0", *opts])
    torch.manual_seed(0)
    predictor = EmbodiedPredictor(cfg)
    lap = lap_frames(period)
    tenth = frames // 10
    seconds: List[float] = []
    marks = {}
    start = time.perf_counter()
    for n in range(frames):
        rgb, depth, K, pose = lap[n % period]
        t0 = time.perf_counter()
        instances = predictor(rgb, depth, K, pose, stream_id="patrol")
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        seconds.append(time.perf_counter() - t0)
        del instances
        if n + 1 in (tenth, frames):
            gc.collect()
            state = predictor.memory_store.get("patrol")
            marks[n + 1] = {"resident_bytes": resident_bytes(), "memory_bytes": state.nbytes(),
                            "cells": state.num_cells, "feature_rows": state.num_feature_rows}
            say(f"[soak] frame {n + 1}/{frames}: resident {marks[n + 1]['resident_bytes'] / 2 ** 20:.1f} MiB, "
                f"memory {marks[n + 1]['memory_bytes'] / 2 ** 20:.2f} MiB, {state.num_cells} cells, "
                f"{time.perf_counter() - start:.0f} s")
    warm, end = marks[tenth], marks[frames]
    return {"frames": frames, "period": period, "device": device, "image": f"{W}x{H}",
            "threads": torch.get_num_threads(), "weights": weights or "random", "after_warmup": warm, "end": end,
            "seconds": round(time.perf_counter() - start, 1), **drift_figures(seconds, warm, end)}
