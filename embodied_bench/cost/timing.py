"""Timing the cost benchmark's arms: the memory's stages inside one predictor call through the plugin's hooks
(:class:`StageHooks`), the base and the memory arms interleaved over the same frames (:func:`compare`), their paired
ratios and the record ``--json`` writes (:class:`CostRecord`), the write stride's fidelity, one training step, and
batches against single calls (:mod:`embodied_bench.cost`)."""
from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta, subsample_pixels
from detic_memory.memory import ObjectObservations

from .workload import (
    CAMERA_HEIGHT,
    DETECTIONS,
    H,
    W,
    base_weights,
    indoor_depth,
    make_frames,
    memory_predictor,
    paper_config,
    prefill,
    simulate_path,
)


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(values):
    return 1e3 * statistics.median(values) if values else float("nan")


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
        # the object embeddings z_o of the frame's detections (EmbodiedDetector.object_embeddings)
        model = predictor.model
        model.object_embeddings = wrap("embeddings", model.object_embeddings)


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
            t, _ = timed_call(lambda: predictor(rgb, depth, K, pose, stream_id=stream), device)
            split = timer.take()
            if record:
                times[name].append(t)
                for stage, value in split.items():
                    stages[name][stage].append(value)
        if k % 2 == 1:
            run_base()
    return times, stages, detections


def paired_ratio(times, name, reference="base"):
    """The median over frames of ``name``'s time over ``reference``'s on the same frame (timed one after the other):
    the estimate of the ratio that the interleaving makes robust. A ratio of the two arms' separate medians also
    carries the difference between the frames each median falls on (single frames vary by up to +-20 % here)."""
    return statistics.median([m / b for m, b in zip(times[name], times[reference])])


class CostRecord:
    """What ``--json`` writes: one row per timed arm (:meth:`report`) and the other figures by name."""

    def __init__(self):
        self.rows, self.figures = [], {}

    def as_json(self) -> dict:
        return {"rows": self.rows, "figures": self.figures}

    def report(self, name, times, stages, storage_mb_per_100m2=None):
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
        self.rows.append({"model": name, "base_ms": t_base * 1e3, "memory_ms": t_mem * 1e3, "ratio": paired,
                               "ratio_of_medians": t_mem / t_base, "ratio_min": min(ratios), "ratio_max": max(ratios),
                               "stages_ms": {s: median_ms(v) for s, v in stages[name].items()}, "rest_ms": rest * 1e3,
                               "stages_ratio": 1 + staged / t_base, "frames": len(times[name]),
                               "storage_mb_per_100m2": storage_mb_per_100m2})
        return paired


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
