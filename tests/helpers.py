"""Helpers that several test modules share: the repository's paths, the tiny training setup (options, datasets,
config), a paper-format HDF5 episode written by hand, and loading a script of tools/ as a module.

Test modules import it as ``import helpers`` / ``from helpers import ...``: pytest puts tests/ (the folder of the
rootdir's conftest.py) on ``sys.path``. Fixtures built from these helpers are in conftest.py.
"""
import importlib.util
import os
import sys

import h5py
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYNTHETIC_BASE = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic.yaml")
SYNTHETIC_IMPLICIT_OBJECT = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")

# Trainings of a few iterations on 64 x 48 frames: checkpoint at iteration 1, evaluate at 1 and after the last.
TINY = [
    "INPUT.MIN_SIZE_TRAIN", "(48,)", "INPUT.MAX_SIZE_TRAIN", "64", "INPUT.MIN_SIZE_TEST", "48",
    "INPUT.MAX_SIZE_TEST", "64", "DATALOADER.FRAMES_PER_EPISODE", "2", "SOLVER.WARMUP_ITERS", "1",
    "SOLVER.STEPS", "()", "SOLVER.MAX_ITER", "3", "SOLVER.CHECKPOINT_PERIOD", "2", "TEST.EVAL_PERIOD", "2",
    "SOLVER.BASE_LR", "0.001", "SEED", "0",
]

# The datasets of generate_tiny_datasets, as registered.
TINY_TRAIN, TINY_VAL = "tiny_train", "tiny_val"


def generate_tiny_datasets(root):
    """2 training scenes and 1 validation scene, 2 episodes x 3 frames each, 64 x 48, under ``root/synthetic/``
    (``train``, ``val``: the layout of ``DETIC_MEMORY_DATASETS``), registered as TINY_TRAIN and TINY_VAL."""
    from detic_memory.data import register_embodied_dataset
    from embodied_bench.synthetic.generate import generate_split

    for split, scenes, name in (("train", 2, TINY_TRAIN), ("val", 1, TINY_VAL)):
        folder = os.path.join(str(root), "synthetic", split)
        generate_split(folder, split, scenes, 2, 3, (64, 48), seed=5, progress=False)
        register_embodied_dataset(name, os.path.join(folder, "annotations.json"))
    return root


def tiny_cfg(config_file, output_dir, *opts, load=None):
    """``config_file`` with TINY, trained on TINY_TRAIN and tested on TINY_VAL, writing to ``output_dir``; ``load``:
    the load_config to use (default the plugin's)."""
    from detic_memory.engine import load_config

    return (load or load_config)(config_file, TINY + ["DATASETS.TRAIN", f"('{TINY_TRAIN}',)", "DATASETS.TEST",
                                            f"('{TINY_VAL}',)", "OUTPUT_DIR", str(output_dir)] + list(opts))


def write_paper_hdf5_episode(path, F=3, H=48, W=64):
    """One episode of ``F`` frames in the paper's HDF5 format: depth stored as 0.2 (2 m; 0 at pixel (0, 0)), one
    "picture" (class 3) per frame with the box (10, 5, 30, 25) and a mask in its left half, every frame at the
    Habitat position (1, 1.25, -2) with the identity rotation. Returns the RGB frames (F, H, W, 3)."""
    yy, xx = np.mgrid[0:H, 0:W]
    rgb = np.stack([np.stack([xx * 3, yy * 4, (xx + yy + 40 * f) % 255], -1) for f in range(F)]).astype(np.uint8)
    depth = np.full((F, H, W), 0.2, np.float32)  # 2 m
    depth[:, 0, 0] = 0.0
    seg = np.zeros((F, H, W), np.uint8)
    seg[:, 5:25, 10:20] = 4  # class index 3 ("picture") + 1, inside the box's left half
    dets = [b"{'gt_boxes': tensor([[10., 5., 30., 25.]]), 'gt_classes': tensor([3])}"] * F
    with h5py.File(path, "w") as f:
        f["rgb"] = rgb
        f["depth"] = depth
        f["sensor_positions"] = np.array([[1.0, 1.25, -2.0]] * F)
        f["sensor_rotations"] = np.array([[0, 0, 0, 1.0]] * F)
        f["segmentation_data"] = seg
        f["detection_data"] = np.array(dets, dtype=h5py.string_dtype())
    return rgb


def load_tool(name):
    """The script ``tools/<name>.py`` as a module (its ``main``), without putting tools/ on ``sys.path``."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, os.path.join(REPO, "tools", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # as an import would (dataclasses and pickling look the module up by name)
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
