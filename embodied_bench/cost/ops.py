"""``--ops``: the ATen ops the memory's stages and the base detector dispatch per frame, counted on CPU
(:mod:`embodied_bench.op_counts`; :mod:`embodied_bench.cost`)."""
from __future__ import annotations

import contextlib
import os
import statistics
from collections import Counter

import numpy as np
import torch
from detectron2.engine import DefaultPredictor

from detic_memory.config import load_config
from detic_memory.io import atomic_write_json as write_json
from detic_memory.memory.devices import runs_as_on
from detic_memory.paths import resolve_project_path
from detic_memory.runtime.predictor import EmbodiedPredictor

from ..provenance import git_commit
from .timing import StageHooks

OPS_CONFIG = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"
OPS_BASE_CONFIG = "configs/synthetic/Detic-C2_R18_Synthetic.yaml"
OPS_DESCRIPTION = (
    "What the memory dispatches per frame, counted on CPU with a TorchDispatchMode (embodied_bench/op_counts.py). "
    "Whole: an EmbodiedPredictor call less a BasePredictor call with the same weights on the same frame (everything "
    "the predictor does with memory that it does without), at 160x120 with the synthetic R18 detector and 50 "
    "detections a frame and at 640x480 with the paper's R50 detector (configs/Detic-C2_R50_FPN_MP3D15_"
    "ImplicitObjectMemory.yaml) and 100, every detection written (a box detected for several classes once: the "
    "distinct boxes), on the CUDA path (the dense box write) and the CPU path (the grid). The dense box write alone "
    "at 640x480 on 100 distinct boxes of 20-320 x 20-270 pixels: its chunks within MODEL.MEMORY.BOX_WRITE_MAX_MIB as "
    "the CPU and a GPU size them, its ops and its working memory (the CPU allocator's trace, and that trace less "
    "what kthvalue allocates on the CPU, which a GPU's selects in place). By stage (each path as its device runs it: "
    "the box pooling again and the dense write's chunks as on CUDA for the CUDA path): "
    "ATen ops of the memory's stages (read: z_m and W_m z_m; z_o; write) and of the base detector on the same frame, "
    "kernel-launching (views and allocations apart) and sync-forcing on CUDA, by name. The synthetic R18 detector "
    "(configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml, random weights, W_m zero) at 160x120, "
    "every detection written (tau_s 0: 50 a frame); the box path with each box write (detic_memory/memory/box_write.py: "
    "'dense', what CUDA runs, and 'grid', what CPU runs; the same memory) and the mask path (MODEL.MASK_ON True).")


def ops_config(config_file, mask, opts=()):

    return load_config(resolve_project_path(config_file),
                       ["MODEL.WEIGHTS", "", "MODEL.DEVICE", "cpu", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                        "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MASK_ON", str(bool(mask)), *opts])


def with_base_weights(predictor, base_model):
    """``predictor`` (an :class:`EmbodiedPredictor`) with ``base_model``'s weights, its own W_m and memory as they
    are; an error where the base's weights do not map onto it."""
    weights = {k: v.clone() for k, v in base_model.state_dict().items()}
    missing, unexpected = predictor.model.load_state_dict(weights, strict=False)
    if unexpected or any(not k.startswith(("backbone.memory_proj.", "backbone.memory.")) for k in missing):
        raise RuntimeError(f"weights do not map onto the memory model: missing {missing}, unexpected {unexpected}")
    return predictor


def count_ops(mask, frames=3, warmup=3, opts=(), box_write="dense"):
    """Per-frame op counts (:func:`embodied_bench.op_counts.summarise`) of the memory's stages and of the base
    detector on the same frames of the soak's lap (:func:`embodied_bench.soak.lap_frames`): the stream is written
    along ``warmup`` frames first. ``box_write``: the box write's algorithm while counting
    (``MODEL.MEMORY.BOX_WRITE``), by default the one CUDA runs ("dense"; "auto" on CPU runs
    the grid). Returns ``{"base": ..., "read": ..., "embeddings": ..., "write": ..., "rest": ...,
    "memory": ...}``: ``rest`` is the memory model's call outside the three stages (the base model's own work, the
    frame's checks, depth resizing and padding), ``memory`` the three stages together."""
    from detic_memory.memory.box_write import AUTO_CHOICE_ON
    from embodied_bench.op_counts import OpCounter, summarise
    from embodied_bench.soak import lap_frames

    torch.manual_seed(0)
    base = DefaultPredictor(ops_config(OPS_BASE_CONFIG, mask, opts))
    predictor = with_base_weights(EmbodiedPredictor(ops_config(OPS_CONFIG, mask, (*opts, "MODEL.MEMORY.BOX_WRITE",
                                                                                box_write))), base.model)
    counter = OpCounter()
    StageHooks(predictor, counter.wrap)
    lap = lap_frames(200)
    detections = []
    for k in range(warmup + frames):
        rgb, depth, K, pose = lap[k]
        counting = k >= warmup
        with counter if counting else contextlib.nullcontext(), runs_as_on(AUTO_CHOICE_ON[box_write].lower()):
            with counter.stage("memory model"):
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


# the two sizes the whole count is taken at: (config with memory, its base, (W, H), detections a frame)
WHOLE_SIZES = (
    ("configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml", "configs/synthetic/Detic-C2_R18_Synthetic.yaml",
     (160, 120), 50),
    ("configs/Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml", "configs/Detic-C2_R50_FPN_MP3D15.yaml",
     (640, 480), 100),
)


def _difference(counts: Counter, base: Counter) -> Counter:
    """``counts`` less ``base``, name by name, negative differences kept (ops the base runs more often)."""
    out = Counter()
    for name in set(counts) | set(base):
        if counts[name] != base[name]:
            out[name] = counts[name] - base[name]
    return out


def count_whole(config_file, base_config_file, size, detections, frames=3, warmup=3, box_write="dense", opts=()):
    """What the memory adds to a frame, whole: the ops of an :class:`EmbodiedPredictor` call less those of a
    :class:`~detic_memory.runtime.predictor.BasePredictor` call with the same weights on the same frame (the soak's
    lap at ``size``, W x H, the stream written along ``warmup`` frames first; ``detections`` a frame, every one
    written). Returns the classified difference per frame (:func:`embodied_bench.op_counts.summarise`) with both
    calls' own kernels and syncs."""
    from detic_memory.memory.box_write import AUTO_CHOICE_ON
    from detic_memory.runtime.predictor import BasePredictor
    from embodied_bench.op_counts import OpCounter, summarise
    from embodied_bench.soak import lap_frames

    w, h = size
    common = ("INPUT.MIN_SIZE_TEST", str(min(w, h)), "INPUT.MAX_SIZE_TEST", str(max(w, h)),
              "TEST.DETECTIONS_PER_IMAGE", str(detections), *opts)
    base = BasePredictor(ops_config(base_config_file, False, common))
    predictor = with_base_weights(EmbodiedPredictor(ops_config(config_file, False, (*common, "MODEL.MEMORY.BOX_WRITE",
                                                                                  box_write))), base.model)
    counter = OpCounter()
    lap = lap_frames(20, size=size)
    written, boxes = [], []
    for k in range(warmup + frames):
        rgb, depth, K, pose = lap[k % len(lap)]
        counting = k >= warmup
        # the box write and the pooling again as the path counted runs them (the CUDA path's on CPU too)
        with counter if counting else contextlib.nullcontext(), runs_as_on(AUTO_CHOICE_ON[box_write].lower()):
            with counter.stage("embodied"):
                out = predictor(rgb, depth, K, pose, stream_id="ops")
            with counter.stage("base"):
                base(rgb)
        if counting:
            written.append(len(out))
            # the boxes the box write takes: one per distinct box (a box detected for several classes is written once)
            boxes.append(int(torch.unique(out.pred_boxes.tensor, dim=0).shape[0]))
    embodied, plain = counter.summary("embodied"), counter.summary("base")
    whole = summarise(_difference(counter.counts["embodied"], counter.counts["base"]),
                      _difference(counter.syncs["embodied"], counter.syncs["base"]))
    for value in (whole, embodied, plain):
        for key in ("ops", "kernels", "views", "allocations", "syncs", "host_ops"):
            value[key] = round(value[key] / frames, 2)
        for key in ("kernels_by_name", "syncs_by_name"):
            value[key] = {name: round(n / frames, 2) for name, n in value[key].items()}
    return {"config": config_file, "base_config": base_config_file, "image": list(size), "box_write": box_write,
            "frames": frames, "warmup_frames": warmup, "detections": statistics.median(written),
            "distinct_boxes": statistics.median(boxes), "whole": whole,
            "embodied": {k: embodied[k] for k in ("kernels", "syncs")}, "base": {k: plain[k] for k in ("kernels", "syncs")}}


def _path_label(row):
    if row["path"] != "box":
        return f"{row['path']} path"
    from detic_memory.memory.box_write import AUTO_CHOICE_ON

    on = AUTO_CHOICE_ON.get(row.get("box_write"))
    return f"box path, box write {row.get('box_write')!r}" + (f" (what {on} runs)" if on else "")


def dense_box_write_peak(size=(640, 480), boxes=100, device="cpu", seed=0, as_on=None) -> dict:
    """The working memory of the dense box write (:func:`~detic_memory.memory.box_write.box_cell_counts_dense`, what
    CUDA runs) over ``boxes`` distinct boxes of 20-320 x 20-270 pixels at random in a frame of ``size`` (W, H) with
    depths of 0.5-5.5 m, at the default ``MODEL.MEMORY.BOX_WRITE_MAX_MIB``; its chunks sized as on ``as_on``
    (``"cuda"``: a GPU's chunks on the CPU) or on ``device``.

    Measured on CUDA by ``torch.cuda.max_memory_allocated`` beyond what was allocated before; on the CPU by the
    allocator's trace (``torch.profiler`` with ``profile_memory``), its live bytes at their largest, and that trace
    less what is allocated inside ``kthvalue`` (``peak_bytes_without_selection_copies``: on CPU ``kthvalue`` copies
    its input and makes int64 indices, CUDA's selects in place). With the chunks, the call's kernel-launching and
    sync-forcing ops (:class:`~embodied_bench.op_counts.OpCounter`; the sync is the call's own read of the bound a
    memory's write reads with the frame's cells)."""
    from torch.profiler import ProfilerActivity, profile

    from detic_memory.memory import box_write
    from embodied_bench.op_counts import OpCounter

    w, h = size
    g = torch.Generator().manual_seed(seed)
    depth = (torch.rand(h, w, generator=g) * 5 + 0.5).to(device)
    valid = (torch.rand(h, w, generator=g) > 0.1).to(device)
    n_cells = 900
    index = torch.randint(0, n_cells, (h * w,), generator=g, dtype=torch.int32).to(device)
    x0, y0 = torch.rand(boxes, generator=g) * (w - 140), torch.rand(boxes, generator=g) * (h - 100)
    box = torch.stack([x0, y0, x0 + 20 + torch.rand(boxes, generator=g) * 300,
                       y0 + 20 + torch.rand(boxes, generator=g) * 250], 1).to(device)
    args = (box, depth, valid, index, n_cells, 0.25)
    on = as_on or torch.device(device).type
    with runs_as_on(on):
        step = box_write.DenseBoxSpans(box, valid).boxes_per_chunk(boxes, n_cells, index.element_size())
        with OpCounter() as counter:
            box_write.box_cell_counts_dense(*args)
        ops = counter.summary("other")
        row = {"image": [w, h], "boxes": boxes, "device": str(device), "chunks_as_on": on,
               "chunks": -(-boxes // step), "boxes_per_chunk": step, "max_mib": box_write.defaults.BOX_WRITE_MAX_MIB,
               "kernels": ops["kernels"], "syncs": ops["syncs"]}
        if torch.device(device).type == "cuda":
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            before = torch.cuda.memory_allocated()
            box_write.box_cell_counts_dense(*args)
            torch.cuda.synchronize()
            row.update(peak_bytes=int(torch.cuda.max_memory_allocated() - before),
                       measured_by="torch.cuda.max_memory_allocated")
            return row
        with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
            box_write.box_cell_counts_dense(*args)
    events = list(prof.events())
    selections = [e.time_range for e in events if e.name == "aten::kthvalue"]

    def peak(keep):
        # allocations at their op's start, frees at their event's end, in time order: the live bytes at their largest
        changes = sorted((e for e in events if e.self_cpu_memory_usage and keep(e)),
                         key=lambda e: e.time_range.end if e.self_cpu_memory_usage < 0 else e.time_range.start)
        live = most = 0
        for e in changes:
            live += e.self_cpu_memory_usage
            most = max(most, live)
        return int(most)

    def outside_selection(e):
        return not any(r.start <= e.time_range.start <= r.end for r in selections)

    row.update(peak_bytes=peak(lambda e: True), peak_bytes_without_selection_copies=peak(outside_selection),
               measured_by="the CPU allocator's trace (torch.profiler, profile_memory)")
    return row


def peak_text(peak: dict) -> str:
    """One line of :func:`dense_box_write_peak`'s result."""
    text = (f"the dense box write at {peak['image'][0]}x{peak['image'][1]} with {peak['boxes']} boxes, chunks as on "
            f"{peak['chunks_as_on']} ({peak['chunks']} of {peak['boxes_per_chunk']} boxes, {peak['kernels']:g} "
            f"kernel-launching ops): at most {peak['peak_bytes'] / 2 ** 20:.1f} MiB on {peak['device']} "
            f"({peak['measured_by']})")
    if "peak_bytes_without_selection_copies" in peak:
        text += (f", {peak['peak_bytes_without_selection_copies'] / 2 ** 20:.1f} MiB without kthvalue's copies on "
                 "the CPU")
    return text


def print_whole(row):
    w = row["whole"]
    names = ", ".join(f"{n} {c:g}" for n, c in w["syncs_by_name"].items())
    print(f"  whole, {row['image'][0]}x{row['image'][1]}, {row['detections']:g} detections "
          f"({row['distinct_boxes']:g} distinct boxes), box write "
          f"{row['box_write']!r}: {w['kernels']:g} kernel-launching ops and {w['syncs']:g} sync-forcing ops a frame "
          f"more than the base ({row['embodied']['kernels']:g} against {row['base']['kernels']:g}); syncs: {names}")


def print_ops(row):
    print(f"  {_path_label(row)} ({row['detections']} detections a frame, {row['frames']} frames), per frame:")
    print(f"    {'stage':12s} {'kernels':>8s} {'views':>6s} {'allocs':>6s} {'syncs':>6s}  sync-forcing ops")
    for stage in ("read", "embeddings", "write", "memory", "rest", "base"):
        r = row[stage]
        names = ", ".join(f"{n} {c:g}" for n, c in r["syncs_by_name"].items())
        print(f"    {stage:12s} {r['kernels']:8g} {r['views']:6g} {r['allocations']:6g} {r['syncs']:6g}  {names}")


def run_ops(args, argv):
    commit = git_commit()
    whole = []
    # what the memory adds to a frame, whole: the CUDA path (the dense box write) and the CPU path (the grid)
    for config_file, base_config_file, size, detections in WHOLE_SIZES:
        for algorithm in ("dense", "grid"):
            row = count_whole(config_file, base_config_file, size, detections, frames=args.ops_frames,
                              box_write=algorithm)
            print_whole(row)
            whole.append(row)
    # the dense box write's working memory as the CPU chunks it, and with a GPU's chunks
    peaks = [dense_box_write_peak(), dense_box_write_peak(as_on="cuda")]
    for peak in peaks:
        print(f"  {peak_text(peak)}")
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
                               "config": OPS_CONFIG, "device": "cpu", "image": [160, 120], "whole": whole,
                               "dense_box_write_peaks": peaks, "rows": rows})
        print(f"wrote {args.json}")
    cuda = [row["whole"] for row in whole if row["box_write"] == "dense"]
    print(f"whole_kernels_per_frame={max(r['kernels'] for r in cuda):g} "
          f"whole_syncs_per_frame={max(r['syncs'] for r in cuda):g} (the CUDA path, the larger of the sizes)")
    return 0
