"""The cost benchmark's command line (``tools/benchmark_memory.py``; :mod:`embodied_bench.cost`)."""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

from detic_memory.geometry import intrinsics_from_fov
from detic_memory.io import atomic_write_json as write_json

from ..provenance import git_commit
from . import __doc__ as DESCRIPTION
from .ops import run_ops
from .timing import CostRecord, batch_comparison, compare, paired_ratio, training_step_ratio, write_fidelity
from .workload import (
    DETECTIONS,
    MAMBA,
    H,
    W,
    base_weights,
    full_banks,
    make_frames,
    memory_predictor,
    paper_config,
    prefill,
    simulate_path,
    stored_bytes,
)


def _report_soak(figures: dict, json_path: str, prefix: str) -> int:
    """A soak's figures printed as JSON (and written to ``json_path``), then its two headline figures a line."""
    print(json.dumps(figures))
    if json_path:
        write_json(json_path, figures)
    print(f"{prefix}_growth_beyond_memory_mb={figures.get('growth_beyond_memory_mb')} "
          f"{prefix}_time_drift_percent={figures['time_drift_percent']}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=DESCRIPTION.strip().split("\n")[0])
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
    ap.add_argument("--soak-stream", type=int, default=0, metavar="N",
                    help="instead: a soak of run_stream itself over N frames, autosaving and evicting all along "
                         "(embodied_bench/stream_soak.py)")
    ap.add_argument("--soak-autosave-every", type=int, default=1000, help="--soak-stream's autosave period")
    ap.add_argument("--soak-max-cells", type=int, default=2000, help="--soak-stream's MODEL.MEMORY.MAX_CELLS")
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
    if args.soak_stream:
        from embodied_bench.stream_soak import STREAM_SOAK_DESCRIPTION, run_stream_soak

        command = " ".join(["tools/benchmark_memory.py", "--soak-stream", str(args.soak_stream),
                            "--soak-autosave-every", str(args.soak_autosave_every), "--soak-max-cells",
                            str(args.soak_max_cells)] + (["--json", args.json] if args.json else []))
        figures = dict(experiment="soak_stream", kind="soak", rows=[], command=command, commit=git_commit(),
                       description=STREAM_SOAK_DESCRIPTION,
                       **run_stream_soak(args.soak_stream, autosave_every=args.soak_autosave_every,
                                         max_cells=args.soak_max_cells, device=args.device))
        return _report_soak(figures, args.json, "soak_stream")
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
        return _report_soak(figures, args.json, "soak")
    device = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    record = CostRecord()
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
    ratios = {s: record.report(names[s], times, stages) for s in strides}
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
        record.report("implicit_object (mask)", times_m, stages_m)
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
                record.figures[f"{memory_type}_banks_mb"] = stored_bytes(snap) / 1e6
            predictor.memory_store.set("200m", snap)
            arms[memory_type] = (predictor, "200m")
        times_t, stages_t, _ = compare(base, arms, frames, Kn, device)
        for name in arms:
            record.report(name, times_t, stages_t, storage[name])
        del arms

        # 3. growth with the path, storage
        print("3. path length and storage (implicit object memory)")
        times_g, stages_g, _ = compare(base, {"10m": (implicit, "10m"), "200m": (implicit, "200m")}, frames, Kn,
                                       device)
        record.report("10m", times_g, stages_g)
        record.report("200m", times_g, stages_g)
        growth = paired_ratio(times_g, "200m", "10m")
        print(f"  per-frame time at 200 m / at 10 m: {growth:.3f} (target <= 1.1)")
        record.figures["growth_200m_over_10m"] = growth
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
            record.figures[f"implicit_object_mb_per_100m2_{length:.0f}m"] = {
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
        record.figures.update(training_step_ratio=train["implicit_object"] / train["base"],
                                 precompute_frames_per_s=1.0 / statistics.median(write_only))

    total = time.perf_counter() - t_start
    print(f"total benchmark time {total:.1f} s")
    print(f"memory_overhead_ratio={headline:.4f}")
    if args.json:
        record.figures["memory_overhead_ratio"] = headline
        write_json(args.json, {"experiment": os.path.splitext(os.path.basename(args.json))[0], "kind": "benchmark",
                               "command": "tools/benchmark_memory.py " + " ".join(argv if argv is not None
                                                                                   else sys.argv[1:]),
                               "commit": commit, "device": str(device), "threads": torch.get_num_threads(),
                               "image": [W, H], "detections": DETECTIONS, "frames": args.frames,
                               "wall_time_s": round(total, 1), **record.as_json()})
        print(f"wrote {args.json}")
