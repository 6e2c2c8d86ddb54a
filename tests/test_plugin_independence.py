"""The plugin without the benchmark: detic_memory, every one of its submodules and a memory model's inference run in an
interpreter where embodied_bench cannot be imported."""
import json
import os
import subprocess
import sys

import pytest

from helpers import REPO, SYNTHETIC_IMPLICIT_OBJECT

# Runs in a fresh interpreter. The finder goes first on sys.meta_path, before anything is imported: every import of
# embodied_bench (or of one of its submodules) fails and is recorded, also one that a module catches.
WITHOUT_THE_BENCHMARK = r"""
import importlib, importlib.abc, json, pkgutil, sys

attempts = []


class NoBenchmark(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "embodied_bench" or name.startswith("embodied_bench."):
            attempts.append(name)
            raise ImportError(f"{name} is the benchmark, not the plugin", name=name)
        return None


sys.meta_path.insert(0, NoBenchmark())

import torch

import detic_memory

failed = {}


def walk_error(name):
    failed[name] = repr(sys.exc_info()[1])


submodules = []
for info in pkgutil.walk_packages(detic_memory.__path__, "detic_memory.", onerror=walk_error):
    submodules.append(info.name)
    try:
        importlib.import_module(info.name)
    except Exception as e:
        failed[info.name] = repr(e)

from detic_memory import build_model
from detic_memory.config import load_config
from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta

config_file, opts = sys.argv[1], sys.argv[2:]
torch.manual_seed(0)
model = build_model(load_config(config_file, opts)).eval()
H, W = 48, 64
frame = {"image": torch.rand(3, H, W, generator=torch.Generator().manual_seed(0)) * 255, "height": H, "width": W,
         "depth": torch.full((H, W), 2.0), "intrinsics": intrinsics_from_fov(90.0, W, H),
         "pose": pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0), "stream_id": "room"}
with torch.no_grad():
    instances = model([frame])[0]["instances"]
state = model.memory_store.get("room")
print(json.dumps({
    "plugin": detic_memory.__file__, "submodules": submodules, "failed": failed, "attempts": attempts,
    "detections": len(instances), "finite": bool(torch.isfinite(instances.pred_boxes.tensor).all()
                                                 and torch.isfinite(instances.scores).all()),
    "cells": int(state.num_cells), "benchmark_loaded": sorted(m for m in sys.modules if m.startswith("embodied_bench")),
}))
"""

# Random weights, 48 x 64 frames, every detection kept and written to memory.
OPTS = ["MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.DEVICE", "cpu",
        "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST", "64", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
        "MODEL.CENTERNET.INFERENCE_TH", "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0"]


@pytest.mark.slow
def test_the_plugin_imports_and_detects_with_memory_without_the_benchmark():
    proc = subprocess.run([sys.executable, "-c", WITHOUT_THE_BENCHMARK, SYNTHETIC_IMPLICIT_OBJECT, *OPTS], cwd=REPO,
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert os.path.samefile(result["plugin"], os.path.join(REPO, "detic_memory", "__init__.py"))  # this checkout's
    # the walk found the plugin's packages and modules (a sample of each), and every one of them imported
    for name in ("detic_memory.memory.box_write", "detic_memory.modeling.memory_backbone", "detic_memory.engine.launch",
                 "detic_memory.runtime.stream_runner", "detic_memory.maps.files", "detic_memory.data.streams.rosbag",
                 "detic_memory.data.converters.paper_hdf5", "detic_memory.runtime.predictor", "detic_memory.visualization"):
        assert name in result["submodules"], name
    assert result["failed"] == {}
    assert result["attempts"] == []  # no module tried to import the benchmark, not even inside a try
    assert result["detections"] > 0 and result["finite"]
    assert result["cells"] > 0
    assert result["benchmark_loaded"] == []
