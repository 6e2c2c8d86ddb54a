#!/usr/bin/env python
"""What spatial memory costs a user, end to end: the paper's detector through ``EmbodiedPredictor`` with memory
against the same detector, same weights, through Detectron2's ``DefaultPredictor`` without it.

    python tools/benchmark_memory.py [--frames 10] [--device cpu|cuda] [--quick]
    python tools/benchmark_memory.py --soak 10000 [--json docs/results/soak.json]   # a long run's memory and time
    python tools/benchmark_memory.py --batch 4 [--frames 10]   # a batch of 4 streams against 4 single calls
    python tools/benchmark_memory.py --ops [--json docs/results/ops.json]   # kernels and syncs a GPU would see

The detector is the paper's (``configs/Detic-C2_R50_FPN_MP3D15*.yaml``: CenterNet2 R50-FPN P3-P7, zero-shot cascade
heads, d2 = 512) at 640x480, 30 detections a frame, all of them written (tau_s 0 here: a trained detector writes its
confident detections, and 30 is the benchmark's budget). Its weights are random with GroupNorm in the ResNet and the
FPN (FrozenBN's identity statistics let random activations grow without bound through 50 layers); W_m is
zero-initialised, so both arms detect the same boxes and do the same work after the backbone.

Frames are a synthetic indoor walk (floor 1 m below the camera, walls 2.5-7 m away, 0.25 m between frames). The
memory arm's stream starts from a memory written along 10 m or 200 m of path; base and memory frames are
interleaved in one run (the machine may be shared; the base first on even frames and last on odd ones) and each
figure is a median over ``--frames`` frames. A ratio is the median of the per-frame ratios (each frame's arms timed
one after the other); the ratio of the two arms' medians is printed and recorded beside it.

Sections (skip with --quick: only the first):
1. the implicit object memory, box path (the headline ratio) and mask path (``MODEL.MASK_ON True``), with the time
   split per stage: the memory read, the object embeddings z_o, the write, and the rest (geometry checks, depth
   resize and padding);
2. every memory type (explicit object, implicit pixel, MAMBA and MAMBA pixel-only with full banks) on the box path,
   with each one's storage;
3. the per-frame time at 200 m of path over that at 10 m, and the storage per 100 m^2 observed (fp32, fp16);
4. one training step with memory (precomputed memory read, W_m trained) over one without, and the
   precomputation's throughput (frames/s of detection + write, nothing read).

``--batch N`` instead times ``EmbodiedPredictor.batch`` of N frames (N streams, one frame each) against N single
calls of the same frames on a second predictor with the same weights and memories (``--frames`` repeats after 2
warm-up ones, the two arms' order alternating), and checks that both give the same detections.

``--ops`` instead counts, on CPU, the ATen ops that the memory's stages (read, z_o, write) and the base detector
dispatch per frame (:mod:`embodied_bench.op_counts`): the kernel-launching ones and those that force a host-device
synchronisation on CUDA, by name, for the box path and the mask path of the synthetic R18 detector at 160x120 with 50
detections a frame, all written, the box path with each of the box write's algorithms (``dense``, what CUDA runs;
``grid``, what CPU runs) (``docs/results/ops.json``, rendered in ``docs/results.md``).

``--json FILE`` also writes every figure to a file (``docs/results/cost.json``: the ``cost`` experiment, rendered in
``docs/results.md``). The last line is ``memory_overhead_ratio=<end-to-end time with memory / without, implicit
object memory, box path, 640x480, 200 m map>``.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import os
import statistics
import sys
import time
from collections import Counter

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from detectron2.config import get_cfg  # noqa: E402
from detectron2.engine import DefaultPredictor  # noqa: E402

import detic_memory  # noqa: E402,F401  (registers the plugin)
from detic_memory import add_detic_memory_config  # noqa: E402
from detic_memory.geometry import (  # noqa: E402
    intrinsics_from_fov,
    pose_from_xyz_theta,
    scale_intrinsics,
    subsample_pixels,
)
from detic_memory.io import atomic_write_json as write_json  # noqa: E402
from detic_memory.memory import ObjectObservations  # noqa: E402
from detic_memory.modeling import embodied_detector  # noqa: E402
from detic_memory.paths import PROJECT_ROOT  # noqa: E402
from detic_memory.runtime.predictor import EmbodiedPredictor  # noqa: E402
from embodied_bench.provenance import git_commit  # noqa: E402

H, W = 480, 640
CAMERA_HEIGHT = 1.0
STEP = 0.25  # metres between frames along the path
DETECTIONS = 30
CONFIGS = {
    None: "Detic-C2_R50_FPN_MP3D15.yaml",
    "implicit_object": "Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml",
    "explicit_object": "Detic-C2_R50_FPN_MP3D15_ExplicitObjectMemory.yaml",
    "implicit_pixel": "Detic-C2_R50_FPN_MP3D15_ImplicitPixelMemory.yaml",
    "mamba": "Detic-C2_R50_FPN_MP3D15_Mamba.yaml",
    "mamba_pixel": "Detic-C2_R50_FPN_MP3D15_MambaPixel.yaml",
}
MAMBA = ("mamba", "mamba_pixel")


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(values):
    return 1e3 * statistics.median(values) if values else float("nan")


# ------------------------------------------------------------------------------------------------ synthetic world
def simulate_path(length_m, gen):
    """A smoothly wandering robot path: (x, y, theta) every STEP metres."""
    n = int(round(length_m / STEP)) + 1
    x = y = theta = 0.0
    out = []
    for k in range(n):
        out.append((x, y, theta))
        theta += float(torch.randn((), generator=gen)) * 0.08
        if k % 20 == 19:  # a turn every 5 m
            theta += float(torch.empty(()).uniform_(-1.2, 1.2, generator=gen))
        x += STEP * math.cos(theta)
        y += STEP * math.sin(theta)
    return out


def indoor_depth(h, w, K, gen):
    """Depth of a camera 1 m above a floor looking horizontally at walls 2.5-7 m away."""
    fy, cy = float(K[1, 1]), float(K[1, 2])
    v = torch.arange(h, dtype=torch.float32)[:, None]
    u = torch.arange(w, dtype=torch.float32)[None, :]
    floor = torch.where(v > cy, CAMERA_HEIGHT * fy / (v - cy).clamp(min=1e-3), torch.full_like(v, float("inf")))
    phase = float(torch.rand((), generator=gen)) * 6.28
    wall = 4.75 + 2.25 * torch.sin(u / w * 3.0 + phase)
    return torch.minimum(floor, wall).expand(h, w).contiguous()


def make_frames(n, path_end, K, gen):
    """n frames continuing the path from ``path_end``: (rgb uint8 HxWx3, depth HxW, pose 4x4) as numpy."""
    x, y, theta = path_end
    frames = []
    for _ in range(n):
        x, y = x + STEP * math.cos(theta), y + STEP * math.sin(theta)
        theta += float(torch.randn((), generator=gen)) * 0.08
        depth = indoor_depth(H, W, K, gen)
        shade = (255 * (depth / 10.0).clamp(0, 1)).to(torch.uint8)
        noise = torch.randint(0, 64, (H, W, 3), generator=gen, dtype=torch.uint8)
        rgb = (shade[..., None] // 2 + noise).numpy()
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, theta).numpy()
        frames.append((rgb, depth.numpy(), pose))
    return frames


def prefill(memory, path, K, gen, checkpoints, device, feature_dim, dtype=torch.float32):
    """Write one 80x60 frame per path step; snapshot the state at the given path lengths (metres)."""
    h, w = 60, 80
    Ks = scale_intrinsics(K, (H, W), (h, w))
    state = memory.init_state(device=device, dtype=dtype)
    snaps = {}
    for k, (x, y, th) in enumerate(path):
        depth = indoor_depth(h, w, Ks, gen).to(device)
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th).to(device)
        with torch.no_grad():
            if memory.kind == "implicit_pixel":
                features = torch.randn(1, memory.pixel_dim, 15, 20, generator=gen).to(device)
                memory.write([state], depth[None], Ks[None].to(device), pose[None], features)
            else:
                boxes = torch.tensor([[5.0, 5.0, 25.0, 40.0], [30, 10, 45, 50], [50, 20, 60, 55], [62, 5, 78, 45]])
                obs = ObjectObservations(torch.randn(4, feature_dim, generator=gen).to(device),
                                         torch.full((4,), 0.9, device=device), boxes=boxes.to(device))
                memory.write([state], depth[None], Ks[None].to(device), pose[None], [obs])
        travelled = k * STEP
        for c in checkpoints:
            if c not in snaps and travelled >= c - 1e-9:
                snaps[c] = state.clone()
    return snaps


# ------------------------------------------------------------------------------------------------ models
def paper_config(memory_type, device, mask=False, write_stride=None):
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(PROJECT_ROOT, "configs", CONFIGS[memory_type]))
    cfg.MODEL.DEVICE = str(device)
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.RESNETS.NORM = "GN"
    cfg.MODEL.FPN.NORM = "GN"
    cfg.MODEL.MASK_ON = bool(mask)
    cfg.INPUT.MIN_SIZE_TEST = H
    cfg.INPUT.MAX_SIZE_TEST = W
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    cfg.TEST.DETECTIONS_PER_IMAGE = DETECTIONS
    if memory_type is not None:
        cfg.MODEL.MEMORY.SCORE_THRESH = 0.0
        cfg.MODEL.MEMORY.PRECOMPUTED_PATH = ""
        if write_stride is not None:
            cfg.MODEL.MEMORY.WRITE_STRIDE = int(write_stride)
    cfg.freeze()
    return cfg


def base_weights(device, mask):
    torch.manual_seed(0)
    predictor = DefaultPredictor(paper_config(None, device, mask))
    return predictor, {k: v.clone() for k, v in predictor.model.state_dict().items()}


def memory_predictor(memory_type, device, weights, mask=False, write_stride=None):
    predictor = EmbodiedPredictor(paper_config(memory_type, device, mask, write_stride))
    missing, unexpected = predictor.model.load_state_dict(copy.deepcopy(weights), strict=False)
    own = ("backbone.memory_proj.", "backbone.memory.")
    if unexpected or any(not k.startswith(own) for k in missing):
        raise RuntimeError(f"weights do not map onto the memory model: missing {missing}, unexpected {unexpected}")
    return predictor


class StageHooks:
    """The memory's stages inside one predictor call -- read, z_o embeddings, write -- each run through
    ``wrap(stage, fn)``: :class:`StageTimer` times them, ``--ops`` counts their ATen ops
    (:class:`embodied_bench.op_counts.OpCounter`)."""

    STAGES = ("read", "embeddings", "write")

    def __init__(self, predictor, wrap):
        self._wrap = wrap
        memory = predictor.model.memory
        # the spatial memories' read (z_m and W_m z_m) and write; MAMBA's attention reads and bank writes
        for stage, names in (("read", ("read_projected", "enhance_pixels", "enhance_instances")),
                             ("write", ("write", "write_pixels", "write_instances"))):
            for method in names:
                if hasattr(memory, method):
                    setattr(memory, method, wrap(stage, getattr(memory, method)))

    @contextlib.contextmanager
    def embeddings(self):
        original = embodied_detector.compute_object_embeddings
        embodied_detector.compute_object_embeddings = self._wrap("embeddings", original)
        try:
            yield
        finally:
            embodied_detector.compute_object_embeddings = original


class StageTimer(StageHooks):
    """Wall time of the memory's stages inside one predictor call: read, z_o embeddings, write."""

    def __init__(self, predictor, device):
        self.device = device
        self.times = {stage: 0.0 for stage in self.STAGES}
        super().__init__(predictor, self._timed)

    def _timed(self, stage, fn):
        def timed(*args, **kwargs):
            sync(self.device)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                sync(self.device)
                self.times[stage] += time.perf_counter() - t0
        return timed

    def take(self):
        out, self.times = self.times, {k: 0.0 for k in self.times}
        return out


def timed_call(fn, device):
    sync(device)
    t0 = time.perf_counter()
    out = fn()
    sync(device)
    return time.perf_counter() - t0, out


def compare(base, arms, frames, K, device, warmup=2):
    """Interleave the base and each memory arm over the same frames. ``arms``: name -> (predictor, stream). Returns
    per-frame times {name: [s]}, stage times {name: {stage: [s]}} and the detections per frame."""
    times = {"base": []}
    stages = {}
    timers = {}
    by_predictor = {}
    for name, (predictor, _) in arms.items():
        times[name] = []
        stages[name] = {"read": [], "embeddings": [], "write": []}
        if id(predictor) not in by_predictor:  # arms on one predictor (streams of one memory) share its timer
            by_predictor[id(predictor)] = StageTimer(predictor, device)
        timers[name] = by_predictor[id(predictor)]
    detections = []
    for k, (rgb, depth, pose) in enumerate(frames):
        record = k >= warmup

        def run_base():
            t, out = timed_call(lambda: base(np.ascontiguousarray(rgb[:, :, ::-1])), device)
            if record:
                times["base"].append(t)
                detections.append(len(out["instances"]))

        # the base first on even frames, last on odd ones: a drift or an after-effect of the arm before (caches, the
        # allocator, the clock) falls on both sides alike
        if k % 2 == 0:
            run_base()
        for name, (predictor, stream) in arms.items():
            timer = timers[name]
            with timer.embeddings():
                t, _ = timed_call(lambda: predictor(rgb, depth, K, pose, stream_id=stream), device)
            split = timer.take()
            if record:
                times[name].append(t)
                for stage, value in split.items():
                    stages[name][stage].append(value)
        if k % 2 == 1:
            run_base()
    return times, stages, detections


RECORD = {"rows": [], "figures": {}}  # what --json writes: one row per timed arm, the other figures by name


def full_banks(memory, device, gen):
    """A MAMBA state whose banks are at capacity (random entries): every read samples its full READ_KEYS, as after
    a long walk."""
    state = memory.init_state(device=device)
    for name, bank in state.banks.items():
        bank.entries = torch.randn(memory.capacity, bank.dim, generator=gen).to(device)
    return state


def stored_bytes(state):
    """Bytes of a memory state as saved (its state_dict's tensors: no spare capacity)."""
    return sum(v.numel() * v.element_size() for v in state.state_dict().values() if torch.is_tensor(v))


def paired_ratio(times, name, reference="base"):
    """The median over frames of ``name``'s time over ``reference``'s on the same frame (timed one after the other):
    the estimate of the ratio that the interleaving makes robust. A ratio of the two arms' separate medians also
    carries the difference between the frames each median falls on (single frames vary by up to +-20 % here)."""
    return statistics.median([m / b for m, b in zip(times[name], times[reference])])


def report(name, times, stages, storage_mb_per_100m2=None):
    """Print and record one arm; returns its paired ratio (:func:`paired_ratio`)."""
    t_base, t_mem = statistics.median(times["base"]), statistics.median(times[name])
    ratios = [m / b for m, b in zip(times[name], times["base"])]
    split = " ".join(f"{s}={median_ms(v):7.1f} ms" for s, v in stages[name].items())
    rest = statistics.median([m - b - sum(stages[name][s][i] for s in stages[name])
                              for i, (m, b) in enumerate(zip(times[name], times["base"]))])
    staged = sum(statistics.median(v) for v in stages[name].values())
    paired = paired_ratio(times, name)
    print(f"  {name:34s} base={t_base * 1e3:7.1f} ms memory={t_mem * 1e3:7.1f} ms "
          f"ratio={paired:.3f} (per-frame ratios' median; {min(ratios):.3f}-{max(ratios):.3f}; ratio of the "
          f"medians {t_mem / t_base:.3f}) | {split} rest={rest * 1e3:6.1f} ms | "
          f"1 + stages / base = {1 + staged / t_base:.3f}")
    RECORD["rows"].append({"model": name, "base_ms": t_base * 1e3, "memory_ms": t_mem * 1e3, "ratio": paired,
                           "ratio_of_medians": t_mem / t_base, "ratio_min": min(ratios), "ratio_max": max(ratios),
                           "stages_ms": {s: median_ms(v) for s, v in stages[name].items()}, "rest_ms": rest * 1e3,
                           "stages_ratio": 1 + staged / t_base, "frames": len(times[name]),
                           "storage_mb_per_100m2": storage_mb_per_100m2})
    return paired


# ------------------------------------------------------------------------------------------------ write stride
def write_fidelity(predictor, frames, K, stride):
    """The memory written at every ``stride``-th pixel against the memory written at every pixel, from the same
    detections of the same frames: per frame (each written alone), the share of the cells seen (V > 0) and of the
    cells holding an object feature that differ between the two; over the walk (all frames accumulated), the same
    two shares and the relative error of |M| = M / V on the cells both hold, ||dM|| / ||M||."""
    memory = predictor.model.memory

    def cell_sets(state):
        keys = state.keys[: state.num_cells]
        return keys, keys[state.feature_index[: state.num_cells] >= 0]

    def differing(a, b):
        return (torch.numel(a) + torch.numel(b) - 2 * int(torch.isin(a, b).sum())) / max(torch.numel(a), 1)

    per_frame = {"seen": [], "features": []}
    walk = {1: memory.init_state(), stride: memory.init_state()}
    for rgb, depth, pose in frames:
        with torch.no_grad():
            inst = predictor(rgb, depth, K, pose, stream_id="fidelity")
        obs = ObjectObservations(inst.pred_embeddings, inst.scores, boxes=inst.pred_boxes.tensor)
        d, k, p = torch.from_numpy(depth)[None], torch.from_numpy(K).float()[None], torch.from_numpy(pose)[None]
        alone = {}
        for s in (1, stride):
            ds, ks = subsample_pixels(d, k, s)
            alone[s] = memory.init_state()
            memory.write([alone[s], walk[s]], ds.expand(2, -1, -1), ks.expand(2, -1, -1), p.expand(2, -1, -1),
                         [obs.subsample(s)] * 2)
        (seen_a, feat_a), (seen_b, feat_b) = cell_sets(alone[1]), cell_sets(alone[stride])
        per_frame["seen"].append(differing(seen_a, seen_b))
        per_frame["features"].append(differing(feat_a, feat_b))
    (seen_a, feat_a), (seen_b, feat_b) = cell_sets(walk[1]), cell_sets(walk[stride])
    common = feat_a[torch.isin(feat_a, feat_b)]
    ma = walk[1].cell_values()[walk[1].lookup(common)]
    mb = walk[stride].cell_values()[walk[stride].lookup(common)]
    return {"frame_seen": statistics.median(per_frame["seen"]), "frame_features": statistics.median(per_frame["features"]),
            "walk_seen": differing(seen_a, seen_b), "walk_features": differing(feat_a, feat_b),
            "walk_error": float((ma - mb).norm() / ma.norm().clamp(min=1e-12))}


# ------------------------------------------------------------------------------------------------ training
def training_step_ratio(device, repeats, gen):
    """Median time of one SGD step (2 frames of 640x480) with memory (precomputed memory read, W_m trained) over the
    same step without memory."""
    from detectron2.structures import Boxes, Instances
    from detectron2.utils.events import EventStorage

    from detic_memory.modeling import build_model

    def batch(with_geometry):
        K = intrinsics_from_fov(90.0, W, H)
        items = []
        for i in range(2):
            inst = Instances((H, W))
            inst.gt_boxes = Boxes(torch.tensor([[100.0, 120, 260, 400], [380, 60, 600, 300]]))
            inst.gt_classes = torch.tensor([1, 4])
            item = {"image": torch.randint(0, 256, (3, H, W), generator=gen).float(), "height": H, "width": W,
                    "instances": inst}
            if with_geometry:
                item.update(depth=indoor_depth(H, W, K, gen), intrinsics=K.float(),
                            pose=pose_from_xyz_theta(0.3 * i, 0.0, CAMERA_HEIGHT, 0.0).float(), stream_id="scene",
                            episode_id=0)
            items.append(item)
        return items

    results = {}
    for arm in ("base", "implicit_object"):
        cfg = paper_config(None if arm == "base" else arm, device).clone()
        torch.manual_seed(0)
        model = build_model(cfg)
        model.train()
        if arm != "base":
            path = simulate_path(10.0, gen)
            K = intrinsics_from_fov(90.0, W, H)
            snaps = prefill(model.memory, path, K, gen, (10.0,), device, model.memory.out_dim)
            model.memory_store.set("scene", snaps[10.0])
            torch.nn.init.normal_(model.backbone.memory_proj.weight, std=0.01)
        params = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.SGD(params, lr=1e-5, momentum=0.9)
        data = batch(arm != "base")
        times = []

        def step():
            losses = model(data)
            loss = sum(losses.values())
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        with EventStorage(0):
            for k in range(repeats + 1):
                t, _ = timed_call(step, device)
                if k > 0:
                    times.append(t)
        results[arm] = statistics.median(times)
    return results


# ------------------------------------------------------------------------------------------------ batches
def batch_comparison(n, repeats, device, warmup=2):
    """Per-frame time of ``EmbodiedPredictor.batch`` over ``n`` streams (one frame each) against ``n`` single calls
    of the same frames, on two predictors with the same weights whose streams start from the same 10 m memory."""
    gen = torch.Generator().manual_seed(0)
    K = intrinsics_from_fov(90.0, W, H)
    Kn = K.numpy()
    print(f"device={device} torch={torch.__version__} threads={torch.get_num_threads()} image={W}x{H} "
          f"detections={DETECTIONS} batch={n} repeats={repeats}")
    path = simulate_path(10.0, gen)
    _, weights = base_weights(device, mask=False)
    single, batched = (memory_predictor("implicit_object", device, weights) for _ in range(2))
    snap = prefill(single.model.memory, path, K, gen, (10.0,), device, single.model.memory.out_dim)[10.0]
    streams = [f"robot{i}" for i in range(n)]
    for predictor in (single, batched):
        for stream in streams:
            predictor.memory_store.set(stream, snap.clone())
    frames = make_frames((warmup + repeats) * n, path[-1], K, gen)
    times = {"single": [], "batch": []}
    same = True
    for r in range(warmup + repeats):
        group = [dict(rgb=rgb, depth=depth, intrinsics=Kn, pose=pose, stream_id=stream)
                 for stream, (rgb, depth, pose) in zip(streams, frames[r * n:(r + 1) * n])]
        arms = {"single": lambda: [single(**f) for f in group], "batch": lambda: batched.batch(group)}
        outputs = {}
        for name in (("single", "batch") if r % 2 == 0 else ("batch", "single")):
            t, outputs[name] = timed_call(arms[name], device)
            if r >= warmup:
                times[name].append(t / n)
        for a, b in zip(outputs["single"], outputs["batch"]):
            same = same and all(torch.equal(getattr(a, f).tensor if f == "pred_boxes" else getattr(a, f),
                                            getattr(b, f).tensor if f == "pred_boxes" else getattr(b, f))
                                for f in ("pred_boxes", "scores", "pred_classes", "pred_embeddings"))
    ratio = statistics.median([b / s for s, b in zip(times["single"], times["batch"])])
    figures = {"batch": n, "repeats": repeats, "single_ms_per_frame": median_ms(times["single"]),
               "batch_ms_per_frame": median_ms(times["batch"]), "batch_per_frame_ratio": ratio,
               "identical_detections": bool(same)}
    print(f"  {n} single calls: {figures['single_ms_per_frame']:.1f} ms a frame; one batch of {n}: "
          f"{figures['batch_ms_per_frame']:.1f} ms a frame; ratio {ratio:.3f} (median of {repeats} repeats' ratios); "
          f"detections identical: {same}")
    return figures


# ------------------------------------------------------------------------------------------------ op counts
OPS_CONFIG = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"
OPS_BASE_CONFIG = "configs/synthetic/Detic-C2_R18_Synthetic.yaml"
OPS_DESCRIPTION = (
    "What the memory dispatches per frame, counted on CPU with a TorchDispatchMode (embodied_bench/op_counts.py): "
    "ATen ops of the memory's stages (read: z_m and W_m z_m; z_o; write) and of the base detector on the same frame, "
    "kernel-launching (views and allocations apart) and sync-forcing on CUDA, by name. The synthetic R18 detector "
    "(configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml, random weights, W_m zero) at 160x120, "
    "every detection written (tau_s 0: 50 a frame); the box path with each box write (detic_memory/memory/box_write.py: "
    "'dense', what CUDA runs, and 'grid', what CPU runs; the same memory) and the mask path (MODEL.MASK_ON True).")


def ops_config(config_file, mask, opts=()):
    from detic_memory.config import load_config
    from detic_memory.paths import resolve_project_path

    return load_config(resolve_project_path(config_file),
                       ["MODEL.WEIGHTS", "", "MODEL.DEVICE", "cpu", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                        "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MASK_ON", str(bool(mask)), *opts])


def count_ops(mask, frames=3, warmup=3, opts=(), box_write="dense"):
    """Per-frame op counts (:func:`embodied_bench.op_counts.summarise`) of the memory's stages and of the base
    detector on the same frames of the soak's lap (:func:`embodied_bench.soak.lap_frames`): the stream is written
    along ``warmup`` frames first. ``box_write``: the box write's algorithm while counting
    (``MODEL.MEMORY.BOX_WRITE``), by default the one CUDA runs ("dense"; "auto" on CPU runs
    the grid). Returns ``{"base": ..., "read": ..., "embeddings": ..., "write": ..., "rest": ...,
    "memory": ...}``: ``rest`` is the memory model's call outside the three stages (the base model's own work, the
    frame's checks, depth resizing and padding), ``memory`` the three stages together."""
    from embodied_bench.op_counts import OpCounter, summarise
    from embodied_bench.soak import lap_frames

    torch.manual_seed(0)
    base = DefaultPredictor(ops_config(OPS_BASE_CONFIG, mask, opts))
    weights = {k: v.clone() for k, v in base.model.state_dict().items()}
    predictor = EmbodiedPredictor(ops_config(OPS_CONFIG, mask, (*opts, "MODEL.MEMORY.BOX_WRITE", box_write)))
    missing, unexpected = predictor.model.load_state_dict(weights, strict=False)
    if unexpected or any(not k.startswith(("backbone.memory_proj.", "backbone.memory.")) for k in missing):
        raise RuntimeError(f"weights do not map onto the memory model: missing {missing}, unexpected {unexpected}")
    counter = OpCounter()
    hooks = StageHooks(predictor, counter.wrap)
    lap = lap_frames(200)
    detections = []
    for k in range(warmup + frames):
        rgb, depth, K, pose = lap[k]
        counting = k >= warmup
        with counter if counting else contextlib.nullcontext():
            with counter.stage("memory model"), hooks.embeddings():
                out = predictor(rgb, depth, K, pose, stream_id="ops")
            with counter.stage("base"):
                base(np.ascontiguousarray(rgb[:, :, ::-1]))
        if counting:
            detections.append(len(out))
    result = {stage: counter.summary(stage) for stage in ("base", "read", "embeddings", "write")}
    result["rest"] = counter.summary("memory model")
    memory_counts, memory_syncs = Counter(), Counter()
    for stage in StageHooks.STAGES:
        memory_counts.update(counter.counts[stage])
        memory_syncs.update(counter.syncs[stage])
    result["memory"] = summarise(memory_counts, memory_syncs)
    for value in result.values():  # per frame
        for key in ("ops", "kernels", "views", "allocations", "syncs", "host_ops"):
            value[key] = round(value[key] / frames, 2)
        for key in ("kernels_by_name", "syncs_by_name"):
            value[key] = {name: round(n / frames, 2) for name, n in value[key].items()}
    return {"path": "mask" if mask else "box", "box_write": box_write, "frames": frames, "warmup_frames": warmup,
            "detections": statistics.median(detections), **result}


def _path_label(row):
    if row["path"] != "box":
        return f"{row['path']} path"
    from detic_memory.memory.box_write import AUTO_CHOICE_ON

    on = AUTO_CHOICE_ON.get(row.get("box_write"))
    return f"box path, box write {row.get('box_write')!r}" + (f" (what {on} runs)" if on else "")


def print_ops(row):
    print(f"  {_path_label(row)} ({row['detections']} detections a frame, {row['frames']} frames), per frame:")
    print(f"    {'stage':12s} {'kernels':>8s} {'views':>6s} {'allocs':>6s} {'syncs':>6s}  sync-forcing ops")
    for stage in ("read", "embeddings", "write", "memory", "rest", "base"):
        r = row[stage]
        names = ", ".join(f"{n} {c:g}" for n, c in r["syncs_by_name"].items())
        print(f"    {stage:12s} {r['kernels']:8g} {r['views']:6g} {r['allocations']:6g} {r['syncs']:6g}  {names}")


def run_ops(args, argv):
    commit = git_commit()
    rows = []
    # the box path with each box write (box_write.algorithm: "dense" on CUDA, "grid" on CPU), then the mask path
    for mask, algorithm in ((False, "dense"), (False, "grid"), (True, "dense")):
        row = count_ops(mask, frames=args.ops_frames, box_write=algorithm)
        print_ops(row)
        rows.append(row)
    if args.json:
        command = " ".join(["tools/benchmark_memory.py", "--ops"]
                           + (["--ops-frames", str(args.ops_frames)] if args.ops_frames != 3 else [])
                           + ["--json", args.json])
        write_json(args.json, {"experiment": os.path.splitext(os.path.basename(args.json))[0], "kind": "ops",
                               "description": OPS_DESCRIPTION, "command": command, "commit": commit,
                               "config": OPS_CONFIG, "device": "cpu", "image": [160, 120], "rows": rows})
        print(f"wrote {args.json}")
    print(f"memory_kernels_per_frame={rows[0]['memory']['kernels']} memory_syncs_per_frame={rows[0]['memory']['syncs']}")
    return 0


# ------------------------------------------------------------------------------------------------ main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--frames", type=int, default=10, help="timed frames per comparison (after 2 warm-up frames)")
    ap.add_argument("--quick", action="store_true", help="only the headline comparison (section 1, box path)")
    ap.add_argument("--training-repeats", type=int, default=3)
    ap.add_argument("--strides", type=int, nargs="*", default=[1, 2, 4],
                    help="MODEL.MEMORY.WRITE_STRIDE values timed beside the config's own (section 1)")
    ap.add_argument("--json", default="", help="also write every figure to this JSON file (the 'cost' experiment)")
    ap.add_argument("--soak", type=int, default=0, metavar="N",
                    help="instead: a soak run of N frames looping over one area (embodied_bench/soak.py): resident "
                         "memory after the warm-up and at the end, the memory's own bytes, per-frame time drift")
    ap.add_argument("--soak-period", type=int, default=200, help="frames of one lap of the soak's loop")
    ap.add_argument("--soak-weights", default="", help="the soak detector's weights (default random)")
    ap.add_argument("--soak-opts", nargs="*", default=[], metavar="KEY VALUE",
                    help="config overrides of the soak's detector, e.g. MODEL.MEMORY.MAX_CELLS 4000 (a bounded map "
                         "that evicts all along)")
    ap.add_argument("--batch", type=int, default=0, metavar="N",
                    help="instead: the per-frame time of EmbodiedPredictor.batch over N streams against N single calls")
    ap.add_argument("--ops", action="store_true",
                    help="instead: count the ATen ops (kernel-launching, sync-forcing on CUDA) the memory's stages and "
                         "the base detector dispatch per frame, box and mask paths (embodied_bench/op_counts.py)")
    ap.add_argument("--ops-frames", type=int, default=3, help="frames counted by --ops (after 3 warm-up frames)")
    args = ap.parse_args(argv)
    if args.ops:
        return run_ops(args, argv)
    if args.batch:
        figures = batch_comparison(args.batch, args.frames, torch.device(args.device))
        if args.json:
            write_json(args.json, dict(experiment=os.path.splitext(os.path.basename(args.json))[0], kind="benchmark",
                                       command="tools/benchmark_memory.py " + " ".join(
                                           argv if argv is not None else sys.argv[1:]),
                                       commit=git_commit(), device=args.device, threads=torch.get_num_threads(),
                                       image=[W, H], detections=DETECTIONS, frames=args.frames, rows=[],
                                       figures=figures))
        print(f"batch_per_frame_ratio={figures['batch_per_frame_ratio']:.4f}")
        return 0
    if args.soak:
        from embodied_bench.soak import SOAK_DESCRIPTION, run_soak

        command = " ".join(["tools/benchmark_memory.py", "--soak", str(args.soak)]
                           + (["--soak-period", str(args.soak_period)] if args.soak_period != 200 else [])
                           + (["--soak-opts", *args.soak_opts] if args.soak_opts else [])
                           + (["--json", args.json] if args.json else []))
        name = "soak_bounded" if args.soak_opts else "soak"
        figures = dict(experiment=name, kind="soak", rows=[], command=command, commit=git_commit(),
                       description=SOAK_DESCRIPTION + (f" Here with {' '.join(args.soak_opts)}." if args.soak_opts
                                                        else ""),
                       **run_soak(args.soak, period=args.soak_period, weights=args.soak_weights, device=args.device,
                                  opts=args.soak_opts))
        print(json.dumps(figures))
        if args.json:
            write_json(args.json, figures)
        print(f"soak_growth_beyond_memory_mb={figures.get('growth_beyond_memory_mb')} "
              f"soak_time_drift_percent={figures['time_drift_percent']}")
        return 0
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    t_start, commit = time.perf_counter(), git_commit()  # the code this run starts with
    print(f"device={device} torch={torch.__version__} threads={torch.get_num_threads()} image={W}x{H} "
          f"detections={DETECTIONS} frames={args.frames}")
    K = intrinsics_from_fov(90.0, W, H)  # fx = fy = 320
    path = simulate_path(200.0, gen)
    frames = make_frames(args.frames + 2, path[-1], K, gen)
    Kn = K.numpy()

    # 1. implicit object memory, box path (the headline: the config's write stride; the others beside it)
    configured = int(paper_config("implicit_object", device).MODEL.MEMORY.WRITE_STRIDE)
    strides = sorted({configured, *args.strides})
    print(f"1. implicit object memory (the paper's method), 200 m map; the config's MODEL.MEMORY.WRITE_STRIDE is "
          f"{configured}")
    base, weights = base_weights(device, mask=False)
    implicit = {s: memory_predictor("implicit_object", device, weights, write_stride=s) for s in strides}
    snaps = prefill(implicit[configured].model.memory, path, K, gen, (10.0, 200.0), device,
                    implicit[configured].model.memory.out_dim)
    for predictor in implicit.values():
        predictor.memory_store.set("200m", snaps[200.0].clone())
        predictor.memory_store.set("10m", snaps[10.0].clone())
    names = {s: f"implicit_object (box, stride {s})" for s in strides}
    times, stages, detections = compare(base, {names[s]: (implicit[s], "200m") for s in strides}, frames, Kn, device)
    ratios = {s: report(names[s], times, stages) for s in strides}
    headline = ratios[configured]
    print(f"  detections per frame: median {statistics.median(detections)}")
    for s in strides:
        if s > 1:
            f = write_fidelity(implicit[1] if 1 in implicit else implicit[s], frames, Kn, s)
            print(f"  stride {s} vs every pixel: cells seen differing {100 * f['frame_seen']:.2f} % a frame, "
                  f"{100 * f['walk_seen']:.2f} % over the walk; cells with features differing "
                  f"{100 * f['frame_features']:.2f} % a frame, {100 * f['walk_features']:.2f} % over the walk; "
                  f"|M| relative error over the walk {100 * f['walk_error']:.2f} %")
    implicit = implicit[configured]
    if not args.quick:
        base_m, weights_m = base_weights(device, mask=True)
        implicit_m = memory_predictor("implicit_object", device, weights_m, mask=True, write_stride=configured)
        implicit_m.memory_store.set("200m", snaps[200.0].clone())
        times_m, stages_m, _ = compare(base_m, {"implicit_object (mask)": (implicit_m, "200m")}, frames, Kn, device)
        report("implicit_object (mask)", times_m, stages_m)
        del base_m, implicit_m

        # 2. every memory type, box path
        print("2. each memory type, box path, 200 m map (MAMBA: banks at capacity)")
        arms, storage = {}, {}
        for memory_type in ("explicit_object", "implicit_pixel", "mamba", "mamba_pixel"):
            predictor = memory_predictor(memory_type, device, weights)
            memory = predictor.model.memory
            if memory_type in MAMBA:
                snap = full_banks(memory, device, gen)
                storage[memory_type] = None  # a fixed size, whatever the area: in the note below
            else:
                dim = memory.out_dim if memory_type != "implicit_pixel" else 0
                snap = prefill(memory, path, K, gen, (200.0,), device, dim)[200.0]
                storage[memory_type] = stored_bytes(snap) / snap.observed_area_m2 * 100 / 1e6
            if memory_type in MAMBA:
                print(f"  {memory_type}: banks {', '.join(f'{n} {len(b)} x {b.dim}' for n, b in snap.banks.items())}"
                      f" = {stored_bytes(snap) / 1e6:.1f} MB (fixed: capacity {memory.capacity} per bank)")
                RECORD["figures"][f"{memory_type}_banks_mb"] = stored_bytes(snap) / 1e6
            predictor.memory_store.set("200m", snap)
            arms[memory_type] = (predictor, "200m")
        times_t, stages_t, _ = compare(base, arms, frames, Kn, device)
        for name in arms:
            report(name, times_t, stages_t, storage[name])
        del arms

        # 3. growth with the path, storage
        print("3. path length and storage (implicit object memory)")
        times_g, stages_g, _ = compare(base, {"10m": (implicit, "10m"), "200m": (implicit, "200m")}, frames, Kn,
                                       device)
        report("10m", times_g, stages_g)
        report("200m", times_g, stages_g)
        growth = paired_ratio(times_g, "200m", "10m")
        print(f"  per-frame time at 200 m / at 10 m: {growth:.3f} (target <= 1.1)")
        RECORD["figures"]["growth_200m_over_10m"] = growth
        # the same walk written into float32 and float16 storage (MODEL.MEMORY.STORAGE_DTYPE), identical inputs
        memory = implicit.model.memory
        stored = {dt: prefill(memory, path, K, torch.Generator().manual_seed(1), (10.0, 200.0), device, memory.out_dim,
                              dtype=dt) for dt in (torch.float32, torch.float16)}
        for length in (10.0, 200.0):
            full, half = stored[torch.float32][length], stored[torch.float16][length]
            area = full.observed_area_m2
            size = {dt: stored_bytes(s) for dt, s in ((torch.float32, full), (torch.float16, half))}
            m_full, m_half = full.cell_values(), half.clone().to(dtype=torch.float32).cell_values()
            error = float((m_half - m_full).norm() / m_full.norm())
            RECORD["figures"][f"implicit_object_mb_per_100m2_{length:.0f}m"] = {
                "float32": size[torch.float32] / area * 100 / 1e6, "float16": size[torch.float16] / area * 100 / 1e6,
                "float16_relative_error": error}
            print(f"  after {length:5.0f} m: cells={full.num_cells} object_rows={full.num_feature_rows} "
                  f"area={area:.1f} m^2 | MB per 100 m^2: float32 {size[torch.float32] / area * 100 / 1e6:.2f}, "
                  f"float16 {size[torch.float16] / area * 100 / 1e6:.2f} (|M| relative error {100 * error:.3f} %)")

        # 4. training and precomputation
        print("4. training step (2 frames, SGD) and precomputation")
        train = training_step_ratio(device, args.training_repeats, gen)
        print(f"  step without memory {train['base'] * 1e3:.0f} ms, with memory {train['implicit_object'] * 1e3:.0f} "
              f"ms: ratio {train['implicit_object'] / train['base']:.3f}")
        name = names[configured]
        write_only = [t - r for t, r in zip(times[name], stages[name]["read"])]
        print(f"  precomputation (detect + write, no read): {1.0 / statistics.median(write_only):.2f} frames/s")
        RECORD["figures"].update(training_step_ratio=train["implicit_object"] / train["base"],
                                 precompute_frames_per_s=1.0 / statistics.median(write_only))

    total = time.perf_counter() - t_start
    print(f"total benchmark time {total:.1f} s")
    print(f"memory_overhead_ratio={headline:.4f}")
    if args.json:
        RECORD["figures"]["memory_overhead_ratio"] = headline
        write_json(args.json, {"experiment": os.path.splitext(os.path.basename(args.json))[0], "kind": "benchmark",
                               "command": "tools/benchmark_memory.py " + " ".join(argv if argv is not None
                                                                                   else sys.argv[1:]),
                               "commit": commit, "device": str(device), "threads": torch.get_num_threads(),
                               "image": [W, H], "detections": DETECTIONS, "frames": args.frames,
                               "wall_time_s": round(total, 1), **RECORD})
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
