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
    return snaps


# ------------------------------------------------------------------------------------------------ detector
def detector_forward_time(device, repeats):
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

    return timed(run, device, repeats=repeats, warmup=1)


# ------------------------------------------------------------------------------------------------ main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--repeats", type=int, default=15, help="timed repeats of the memory write+read")
    ap.add_argument("--detector-repeats", type=int, default=3)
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

    per_frame = {}
    for c in checkpoints:
        st = snaps[c]
        x, y, th = path[int(round(c / STEP))]
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th, device=device)[None]
        cells_before, area = st.num_cells, st.observed_area_m2
        used, held = used_bytes(st), st.nbytes()
        t_write = timed(lambda: mem.write([st], depth, Kb, pose, obs), device, args.repeats, warmup=3)
        t_read = timed(lambda: mem.read([st], depth, Kb, pose, FPN_SIZES), device, args.repeats, warmup=3)
        t_both = timed(lambda: (mem.write([st], depth, Kb, pose, obs), mem.read([st], depth, Kb, pose, FPN_SIZES)),
                       device, args.repeats, warmup=2)
        per_frame[c] = t_both
        print(f"map after {c:5.0f} m: cells={cells_before:7d} object_rows={st.num_feature_rows:6d} "
              f"area={area:8.1f} m^2 | write={t_write * 1e3:7.2f} ms read={t_read * 1e3:6.2f} ms "
              f"write+read={t_both * 1e3:7.2f} ms | bytes/m^2 used={used / area:8.0f} held={held / area:8.0f}")
    growth = per_frame[checkpoints[-1]] / per_frame[checkpoints[0]]
    print(f"per-frame growth {checkpoints[0]:.0f} m -> {checkpoints[-1]:.0f} m: {growth:.3f}x (target <= 1.2)")

    # informational: the baselines on the same frame (200 m maps)
    exp = ExplicitObjectMemory(torch.randn(1203, 512, generator=gen).to(device), occupancy_thresh=0.4).to(device)
    sx = prefill(exp, path, K, gen, device, (200.0,))[200.0]
    x, y, th = path[-1]
    pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th, device=device)[None]
    t_exp = timed(lambda: (exp.write([sx], depth, Kb, pose, obs), exp.read([sx], depth, Kb, pose, FPN_SIZES)),
                  device, args.repeats, warmup=2)
    pix = ImplicitPixelMemory(pixel_dim=256, hidden_dim=256).to(device)
    sp = prefill(pix, path, K, gen, device, (200.0,), pixel=True)[200.0]
    p3 = torch.randn(1, 256, *FPN_SIZES[0], generator=gen).to(device)

    def pix_step():
        with torch.no_grad():
            pix.write([sp], depth, Kb, pose, p3)
            pix.read([sp], depth, Kb, pose, FPN_SIZES)

    t_pix = timed(pix_step, device, args.repeats, warmup=2)
    print(f"explicit object memory (1203 classes), 200 m map: write+read={t_exp * 1e3:.2f} ms "
          f"cells={sx.num_cells} bytes/m^2 used={used_bytes(sx) / sx.observed_area_m2:.0f}")
    print(f"implicit pixel memory (GRU 256, P3 features), 200 m map: write+read={t_pix * 1e3:.2f} ms "
          f"cells={sp.num_cells} bytes/m^2 used={used_bytes(sp) / sp.observed_area_m2:.0f}")

    t_det = detector_forward_time(device, args.detector_repeats)
    ratio = per_frame[checkpoints[-1]] / t_det
    print(f"R50-FPN Faster R-CNN forward {W}x{H}: {t_det * 1e3:.1f} ms (median of {args.detector_repeats})")
    print(f"implicit object memory write+read at the {checkpoints[-1]:.0f} m map: {per_frame[checkpoints[-1]] * 1e3:.2f} ms")
    print(f"total benchmark time {time.perf_counter() - t_start:.1f} s")
    print(f"memory_overhead_ratio={ratio:.5f}")


if __name__ == "__main__":
    main()
