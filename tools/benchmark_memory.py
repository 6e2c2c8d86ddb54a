#!/usr/bin/env python
"""Cost of the implicit object memory relative to a base detector's forward, measured in one run.

Measures, on the chosen device (default: CUDA if available, else CPU):

* the median time of one R50-FPN Faster R-CNN forward (Detectron2 model zoo
  ``COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml``, random weights) on a 640x480 image;
* the median time of one implicit-object-memory write (30 detections with masks, full-resolution depth) plus
  one read at the FPN sizes of strides 8, 16, 32, 64, 128 on the same 640x480 frame, for maps pre-filled along a
  simulated exploration path of 10 m, 50 m and 200 m;
* the memory's storage per observed square metre;
* for information, the same frame through the explicit object memory (1203 classes) and the implicit pixel
  memory (GRU, P3 features).

The last line is ``memory_overhead_ratio=<write+read at the 200 m map / detector forward>``.
Targets: ratio <= 0.05, and per-frame time at 200 m <= 1.2x the time at 10 m.

Usage: python tools/benchmark_memory.py [--device cpu|cuda] [--repeats 15] [--detector-repeats 3]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta, scale_intrinsics  # noqa: E402
from detic_memory.memory import (  # noqa: E402
    ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory, ObjectObservations,
)

H, W = 480, 640
FPN_SIZES = [(math.ceil(H / s), math.ceil(W / s)) for s in (8, 16, 32, 64, 128)]
CAMERA_HEIGHT = 1.0
STEP = 0.25  # metres between frames along the path


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device, repeats, warmup):
    for _ in range(warmup):
        fn()
    sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


# ------------------------------------------------------------------------------------------------ synthetic world
def simulate_path(length_m, gen):
    """A smoothly wandering robot path: (x, y, theta) every STEP metres."""
    n = int(round(length_m / STEP)) + 1
    x = y = 0.0
    theta = 0.0
    out = []
    for k in range(n):
        out.append((x, y, theta))
        theta += float(torch.randn((), generator=gen)) * 0.08
        if k % 20 == 19:  # a turn every 5 m
            theta += float(torch.empty(()).uniform_(-1.2, 1.2, generator=gen))
        x += STEP * math.cos(theta)
        y += STEP * math.sin(theta)
    return out


def indoor_depth(h, w, K, gen, device):
    """Depth of a camera 1 m above a floor looking horizontally at walls 2.5-7 m away."""
    fy, cy = float(K[1, 1]), float(K[1, 2])
    v = torch.arange(h, dtype=torch.float32, device=device)[:, None]
    u = torch.arange(w, dtype=torch.float32, device=device)[None, :]
    floor = torch.where(v > cy, CAMERA_HEIGHT * fy / (v - cy).clamp(min=1e-3), torch.full_like(v, float("inf")))
    phase = float(torch.rand((), generator=gen)) * 6.28
    wall = 4.75 + 2.25 * torch.sin(u / w * 3.0 + phase)
    return torch.minimum(floor, wall).expand(h, w).contiguous()


def random_masks(n, h, w, min_size, max_size, gen, device):
    masks = torch.zeros(n, h, w, dtype=torch.bool, device=device)
    sizes = torch.randint(min_size, max_size + 1, (n, 2), generator=gen)
    for k in range(n):  # building the synthetic input only (not timed)
        sh, sw = int(sizes[k, 0]), int(sizes[k, 1])
        y0 = int(torch.randint(0, max(1, h - sh), (1,), generator=gen))
        x0 = int(torch.randint(0, max(1, w - sw), (1,), generator=gen))
        masks[k, y0 : y0 + sh, x0 : x0 + sw] = True
    return masks


def used_bytes(state):
    """Bytes of the state's content (its state_dict tensors: only the used rows)."""
    return sum(v.numel() * v.element_size() for v in state.state_dict().values() if torch.is_tensor(v))


def prefill(mem, path, K_full, gen, device, checkpoints, d2=512, pixel=False):
    """Write one low-resolution frame per path step; snapshot the state at the given path lengths (metres)."""
    h, w = 60, 80
    Ks = scale_intrinsics(K_full, (H, W), (h, w))
    st = mem.init_state(device=device)
    snaps = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # untimed; many small ops: one thread is faster and robust to a shared CPU
    for k, (x, y, th) in enumerate(path):
        depth = indoor_depth(h, w, Ks, gen, device)
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th, device=device)
        with torch.no_grad():
            if pixel:
                # P5-like 15 x 20 features keep the GRU prefill fast (the timed frame uses P3, 60 x 80)
                mem.write([st], depth[None], Ks[None], pose[None], torch.randn(1, mem.pixel_dim, 15, 20, device=device))
            else:
                masks = random_masks(4, h, w, 5, 20, gen, device)
                obs = ObjectObservations(torch.randn(4, d2, device=device), torch.full((4,), 0.9, device=device), masks=masks)
                mem.write([st], depth[None], Ks[None], pose[None], [obs])
        travelled = k * STEP
        for c in checkpoints:
            if c not in snaps and travelled >= c - 1e-9:
                snaps[c] = st.clone()
    torch.set_num_threads(threads)
    return snaps


# ------------------------------------------------------------------------------------------------ detector
def build_detector_forward(device):
    """A callable running one no-grad forward of a random-weight model-zoo R50-FPN Faster R-CNN on 640x480."""
    import detic_memory  # noqa: F401  (makes a python-only detectron2 importable)
    from detectron2 import model_zoo
    from detectron2.config import get_cfg
    from detectron2.modeling import build_model

    cfg = get_cfg()
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE = str(device)
    cfg.MODEL.WEIGHTS = ""
    model = build_model(cfg).eval()
    image = torch.randint(0, 256, (3, H, W), generator=torch.Generator().manual_seed(0)).float().to(device)
    inputs = [{"image": image, "height": H, "width": W}]

    def run():
        with torch.no_grad():
            model(inputs)

    return run


def once(fn, device):
    sync(device)
    t0 = time.perf_counter()
    fn()
    sync(device)
    return time.perf_counter() - t0


# ------------------------------------------------------------------------------------------------ main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--repeats", type=int, default=21, help="timed memory write+read per map size")
    ap.add_argument("--detector-repeats", type=int, default=3, help="timed detector forwards (interleaved)")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    t_start = time.perf_counter()
    print(f"device={device} torch={torch.__version__} threads={torch.get_num_threads()} image={W}x{H} "
          f"fpn_sizes={FPN_SIZES}")

    K = intrinsics_from_fov(90.0, W, H, device=device)  # fx = fy = 320
    # the timed frame: full-resolution depth and 30 mask detections (d2 = 512), at the end of the path
    depth = indoor_depth(H, W, K, gen, device)[None]
    masks = random_masks(30, H, W, 30, 150, gen, device)
    feats = torch.randn(30, 512, generator=gen).to(device)
    scores = (0.3 + 0.7 * torch.rand(30, generator=gen)).clamp(min=0.31).to(device)
    obs = [ObjectObservations(feats, scores, masks=masks)]
    Kb = K[None]

    checkpoints = (10.0, 50.0, 200.0)
    path = simulate_path(max(checkpoints), gen)
    mem = ImplicitObjectMemory(feature_dim=512, cell_size=0.2, score_thresh=0.3, max_depth=10.0)
    t0 = time.perf_counter()
    snaps = prefill(mem, path, K, gen, device, checkpoints)
    print(f"prefill: {len(path)} frames along {max(checkpoints):.0f} m in {time.perf_counter() - t0:.1f} s")

    frames = {}
    for c in checkpoints:
        x, y, th = path[int(round(c / STEP))]
        frames[c] = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th, device=device)[None]
    stats = {c: (snaps[c].num_cells, snaps[c].num_feature_rows, snaps[c].observed_area_m2, used_bytes(snaps[c]),
                 snaps[c].nbytes()) for c in checkpoints}

    detector = build_detector_forward(device)
    # warm-up everything, then interleave the detector forwards with the memory steps so that both see the same
    # machine load (this machine's CPUs may be shared)
    detector()
    for c in checkpoints:
        for _ in range(3):
            mem.write([snaps[c]], depth, Kb, frames[c], obs)
            mem.read([snaps[c]], depth, Kb, frames[c], FPN_SIZES)
    t_det, t_w, t_r = [], {c: [] for c in checkpoints}, {c: [] for c in checkpoints}
    per_round = max(1, args.repeats // args.detector_repeats)
    for _ in range(args.detector_repeats):
        t_det.append(once(detector, device))
        for _ in range(per_round):
            for c in checkpoints:
                st, pose = snaps[c], frames[c]
                t_w[c].append(once(lambda: mem.write([st], depth, Kb, pose, obs), device))
                t_r[c].append(once(lambda: mem.read([st], depth, Kb, pose, FPN_SIZES), device))
    t_det = statistics.median(t_det)
    per_frame = {}
    for c in checkpoints:
        cells, rows, area, used, held = stats[c]
        w_, r_ = statistics.median(t_w[c]), statistics.median(t_r[c])
        per_frame[c] = statistics.median([a + b for a, b in zip(t_w[c], t_r[c])])
        print(f"map after {c:5.0f} m: cells={cells:7d} object_rows={rows:6d} area={area:8.1f} m^2 | "
              f"write={w_ * 1e3:7.2f} ms read={r_ * 1e3:6.2f} ms write+read={per_frame[c] * 1e3:7.2f} ms "
              f"({len(t_w[c])} samples) | bytes/m^2 used={used / area:6.0f} held={held / area:6.0f}")
    growth = per_frame[checkpoints[-1]] / per_frame[checkpoints[0]]
    print(f"per-frame growth {checkpoints[0]:.0f} m -> {checkpoints[-1]:.0f} m: {growth:.3f}x (target <= 1.2)")

    # informational: the baselines on the same frame (200 m maps)
    exp = ExplicitObjectMemory(torch.randn(1203, 512, generator=gen).to(device), occupancy_thresh=0.4).to(device)
    sx = prefill(exp, path, K, gen, device, (200.0,))[200.0]
    pose = frames[checkpoints[-1]]
    t_exp = timed(lambda: (exp.write([sx], depth, Kb, pose, obs), exp.read([sx], depth, Kb, pose, FPN_SIZES)),
                  device, 5, warmup=2)
    pix = ImplicitPixelMemory(pixel_dim=256, hidden_dim=256).to(device)
    sp = prefill(pix, path, K, gen, device, (200.0,), pixel=True)[200.0]
    p3 = torch.randn(1, 256, *FPN_SIZES[0], generator=gen).to(device)

    def pix_step():
        with torch.no_grad():
            pix.write([sp], depth, Kb, pose, p3)
            pix.read([sp], depth, Kb, pose, FPN_SIZES)

    t_pix = timed(pix_step, device, 5, warmup=2)
    print(f"explicit object memory (1203 classes), 200 m map: write+read={t_exp * 1e3:.2f} ms "
          f"cells={sx.num_cells} bytes/m^2 used={used_bytes(sx) / sx.observed_area_m2:.0f}")
    print(f"implicit pixel memory (GRU 256, P3 features), 200 m map: write+read={t_pix * 1e3:.2f} ms "
          f"cells={sp.num_cells} bytes/m^2 used={used_bytes(sp) / sp.observed_area_m2:.0f}")

    ratio = per_frame[checkpoints[-1]] / t_det
    print(f"R50-FPN Faster R-CNN forward {W}x{H}: {t_det * 1e3:.1f} ms (median of {args.detector_repeats}, "
          f"interleaved with the memory steps)")
    print(f"implicit object memory write+read at the {checkpoints[-1]:.0f} m map: {per_frame[checkpoints[-1]] * 1e3:.2f} ms")
    print(f"total benchmark time {time.perf_counter() - t_start:.1f} s")
    print(f"memory_overhead_ratio={ratio:.5f}")


if __name__ == "__main__":
    main()
