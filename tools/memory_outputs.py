#!/usr/bin/env python
"""Everything the memories compute on a fixed sequence of frames, saved, or compared bit for bit with a saved run:
the check that a change to the memories' code changes no output (on CPU).

    python tools/memory_outputs.py record /tmp/memory_outputs.pt     # at the code to compare against
    python tools/memory_outputs.py compare /tmp/memory_outputs.pt    # after the change: torch.equal on everything

The sequence: the synthetic R18 detector (random weights, W_m Xavier-initialised so that the memory changes the
features and the detections) at 160x120, every detection written (tau_s 0), through ``EmbodiedPredictor``: two
streams interleaved over frames far apart on the soak's circle (new cells every frame), then a batch of two frames of
both streams through the model at once; for the implicit object memory (box path, mask path, float16 storage), the
explicit object memory (box and mask paths), both box paths again with the box write a GPU runs
(``MODEL.MEMORY.BOX_WRITE dense``), and the implicit pixel memory, each with ``MODEL.MEMORY.MAX_CELLS`` small enough
that the states evict. Recorded after every call: the detections (boxes, scores, classes, z_o, masks), every tensor
of every stream's state, and the memory read's outputs (``read_projected``'s W_m z_m maps and ``read``'s z_m maps on
the same arguments). Exit status 1 when anything differs; a record without some of these runs compares the others.
"""
from __future__ import annotations

import argparse
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import detic_memory  # noqa: E402,F401
from detic_memory.config import load_config  # noqa: E402
from detic_memory.memory.state import MemoryState  # noqa: E402
from detic_memory.paths import resolve_project_path  # noqa: E402
from detic_memory.runtime.predictor import EmbodiedPredictor  # noqa: E402
from embodied_bench.soak import lap_frames  # noqa: E402

ARMS = {
    "implicit_object_box": ("Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml", False, ()),
    "implicit_object_mask": ("Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml", True, ()),
    "implicit_object_box_fp16": ("Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml", False,
                                 ("MODEL.MEMORY.STORAGE_DTYPE", "float16")),
    "explicit_object_box": ("Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml", False, ()),
    "explicit_object_mask": ("Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml", True, ()),
    # the box write a GPU runs (box_write.py's dense passes), on the CPU
    "implicit_object_box_dense": ("Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml", False,
                                  ("MODEL.MEMORY.BOX_WRITE", "dense")),
    "explicit_object_box_dense": ("Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml", False,
                                  ("MODEL.MEMORY.BOX_WRITE", "dense")),
    # the pixel memory writes at its first level's resolution (stride 8): fewer cells a frame
    "implicit_pixel": ("Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml", False, ("MODEL.MEMORY.MAX_CELLS", "300")),
}
MAX_CELLS = 1500  # a frame here sees several hundred cells: the states evict within a few frames
FRAMES = 6  # per stream, before the batch


def _state_tensors(state):
    out = {name: getattr(state, name).clone() for name in ("keys", "counts", "feature_index", "last_seen",
                                                           "features", "sorted_keys", "sorted_rows")}
    out.update({"aux." + k: v.clone() for k, v in state.aux.items()})
    out["sizes"] = torch.tensor([state.num_cells, state.num_feature_rows, state.frame])
    return out


def _instances(inst):
    out = {"boxes": inst.pred_boxes.tensor.clone(), "scores": inst.scores.clone(),
           "classes": inst.pred_classes.clone(), "embeddings": inst.pred_embeddings.clone()}
    if inst.has("pred_masks"):
        out["masks"] = inst.pred_masks.clone()
    return out


def _inputs(frame, stream_id, index):
    rgb, depth, K, pose = frame
    return {"image": torch.as_tensor(rgb.astype("float32").transpose(2, 0, 1)), "height": rgb.shape[0],
            "width": rgb.shape[1], "depth": torch.from_numpy(depth.copy()), "intrinsics": torch.as_tensor(K).float(),
            "pose": torch.as_tensor(pose).float(), "stream_id": stream_id, "episode_id": 0, "frame_index": index}


def run_arm(config, mask, opts):
    cfg = load_config(resolve_project_path(os.path.join("configs", "synthetic", config)),
                      ["MODEL.WEIGHTS", "", "MODEL.DEVICE", "cpu", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                       "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.PROJ_INIT", "xavier", "MODEL.MASK_ON",
                       str(mask), "MODEL.MEMORY.MAX_CELLS", str(MAX_CELLS), *opts])  # later options win
    torch.manual_seed(0)
    predictor = EmbodiedPredictor(cfg)
    memory = predictor.model.memory
    reads = []
    read_projected = memory.read_projected

    def recorded(states, depth, intrinsics, pose, sizes, weight, camera=None):
        maps = read_projected(states, depth, intrinsics, pose, sizes, weight, camera=camera)
        with torch.no_grad():
            plain = memory.read(states, depth, intrinsics, pose, sizes, camera=camera)
        reads.append({"projected": [m.clone() for m in maps], "read": [m.clone() for m in plain]})
        return maps

    memory.read_projected = recorded
    evictions = []
    compact = MemoryState._compact

    def counted(self, keep, n_keep):
        evictions.append(self.num_cells - n_keep)
        return compact(self, keep, n_keep)

    MemoryState._compact = counted
    try:
        return _walk(predictor, reads, evictions)
    finally:
        MemoryState._compact = compact


def _walk(predictor, reads, evictions):
    store = predictor.memory_store

    def states():
        return {sid: _state_tensors(store.get(sid)) for sid in store.stream_ids}

    lap = lap_frames(20)
    steps = []
    streams = ("a", "b")
    for k in range(FRAMES):
        for s, stream in enumerate(streams):
            rgb, depth, K, pose = lap[(3 * k + 10 * s) % len(lap)]
            inst = predictor(rgb, depth, K, pose, stream_id=stream)
            steps.append({"instances": _instances(inst), "read": reads.pop(), "states": states()})
    with torch.no_grad():  # a batch of both streams
        outs = predictor.model([_inputs(lap[(3 * FRAMES + 10 * s) % len(lap)], stream, FRAMES)
                                for s, stream in enumerate(streams)])
    steps.append({"instances": [_instances(o["instances"]) for o in outs], "read": reads.pop(), "states": states()})
    return {"steps": steps, "cells": [store.get(sid).num_cells for sid in streams],
            "frames": [store.get(sid).frame for sid in streams], "evicted_cells": list(evictions)}


def record():
    return {name: run_arm(*arm) for name, arm in ARMS.items()}


def differences(a, b, where=""):
    """Paths at which ``a`` and ``b`` differ (tensors by torch.equal, with dtype and shape)."""
    if isinstance(a, torch.Tensor):
        same = isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return [] if same else [where]
    if isinstance(a, dict):
        if not isinstance(b, dict) or set(a) != set(b):
            return [where + " (keys)"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, (list, tuple)):
        if not isinstance(b, (list, tuple)) or len(a) != len(b):
            return [where + " (length)"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}/{i}")]
    return [] if a == b else [where]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("record", "compare"))
    ap.add_argument("path")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1") or 1))
    outputs = record()
    for name, arm in outputs.items():
        print(f"{name}: cells {arm['cells']}, frames {arm['frames']}, evictions (cells) {arm['evicted_cells']}")
    if args.mode == "record":
        torch.save(outputs, args.path)
        print(f"wrote {args.path}")
        return 0
    saved = torch.load(args.path, weights_only=False)
    missing = [name for name in outputs if name not in saved]
    if missing:  # a record made before these arms: the others are compared
        print("not in the record (not compared): " + ", ".join(missing))
    diffs = differences(saved, {name: arm for name, arm in outputs.items() if name in saved})
    for d in diffs[:40]:
        print("differs:", d)
    print("bit for bit: " + ("yes" if not diffs else f"NO ({len(diffs)} tensors differ)"))
    return 1 if diffs else 0


if __name__ == "__main__":
    from detic_memory.cli import run_tool

    sys.exit(run_tool(main))
