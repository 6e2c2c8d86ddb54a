"""Helpers that several test modules share: the repository's paths, the tiny training setup (options, datasets,
config), a small predictor's config, a paper-format HDF5 episode written by hand, and loading a script of tools/ as
a module.

Test modules import it as ``import helpers`` / ``from helpers import ...``: pytest puts tests/ (the folder of the
rootdir's conftest.py) on ``sys.path``. Fixtures built from these helpers are in conftest.py.
"""
import importlib.util
import os
import sys

import h5py
import numpy as np
import torch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYNTHETIC_BASE = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic.yaml")
SYNTHETIC_IMPLICIT_OBJECT = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")

# A narrower FPN and box head for the tests' trainings (64 channels, 64-wide fully connected layers): 12.3 M
# parameters instead of the synthetic R18's 18.1 M, so each checkpoint they write is a third smaller (148 MB, with
# the optimiser's state).
NARROW = ["MODEL.FPN.OUT_CHANNELS", "64", "MODEL.ROI_BOX_HEAD.FC_DIM", "64"]

# Trainings of a few iterations on 64 x 48 frames: checkpoint at iteration 1, evaluate at 1 and after the last.
TINY = NARROW + [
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
    from detic_memory.config import load_config

    return (load or load_config)(config_file, TINY + ["DATASETS.TRAIN", f"('{TINY_TRAIN}',)", "DATASETS.TEST",
                                            f"('{TINY_VAL}',)", "OUTPUT_DIR", str(output_dir)] + list(opts))


def predictor_cfg(max_cells=4_000_000, on_full="evict"):
    """An EmbodiedPredictor's config: a random-weight Faster R-CNN R18-FPN of 3 classes on small inputs (at most 48
    pixels a side), on CPU, keeping every detection and writing it to an implicit object memory of ``max_cells``
    cells (``MODEL.MEMORY.ON_FULL on_full``), read through a Xavier-initialised W_m."""
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    from detic_memory import add_detic_memory_config

    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE, cfg.MODEL.WEIGHTS = "cpu", ""
    cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 18, 64
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 3
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0  # random weights: keep every detection, so memory is written
    cfg.MODEL.RPN.POST_NMS_TOPK_TEST = 20
    cfg.TEST.DETECTIONS_PER_IMAGE = 10
    cfg.INPUT.MIN_SIZE_TEST, cfg.INPUT.MAX_SIZE_TEST = 32, 48
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.PROJ_INIT = "xavier"  # memory changes the features: the read path is exercised too
    cfg.MODEL.MEMORY.SCORE_THRESH = 0.0
    cfg.MODEL.MEMORY.MAX_CELLS = max_cells
    cfg.MODEL.MEMORY.ON_FULL = on_full
    return cfg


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


# A wall frame for small random-weight models (tests/bench/test_bench_diagnostics.py, tests/geometry/test_sensor_noise.py).
H, W = 96, 128
K = torch.tensor([[64.0, 0.0, 63.5], [0.0, 64.0, 47.5], [0.0, 0.0, 1.0]])


def cfg_with_oracle(mode, zero_shot=False):
    """A small Faster R-CNN (R18-FPN, random weights) with implicit object memory writing every detection, and the
    benchmark's ORACLE_WRITE ``mode``; ``zero_shot``: the DETIC-style classifier over the 20 Matterport3D rows."""
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    from detic_memory import add_detic_memory_config
    from embodied_bench.diagnostics import add_benchmark_config

    cfg = get_cfg()
    add_detic_memory_config(cfg)
    add_benchmark_config(cfg)
    cfg.merge_from_file(model_zoo.get_config_file("COCO-Detection/faster_rcnn_R_50_FPN_1x.yaml"))
    cfg.MODEL.DEVICE, cfg.MODEL.WEIGHTS = "cpu", ""
    cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.RES2_OUT_CHANNELS = 18, 64
    cfg.MODEL.ROI_HEADS.NUM_CLASSES = 20 if zero_shot else 3
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    if zero_shot:  # DETIC-style classifier over the 20 Matterport3D rows
        cfg.MODEL.ROI_HEADS.NAME = "ZeroShotROIHeads"
        cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH = "datasets/metadata/mp3d_clip.npy"
    cfg.MODEL.MEMORY.ENABLED = True
    cfg.MODEL.MEMORY.SCORE_THRESH = 0.0  # every detection would be written, were the oracle not on
    cfg.MODEL.MEMORY.ORACLE_WRITE = mode
    return cfg


def wall_frame(with_truth=True):
    from detectron2.structures import Boxes, Instances

    from detic_memory.geometry import pose_from_xyz_theta

    """A wall at 2 m (depth is z-distance); one ground-truth box over image columns 0..63, class 3."""
    item = {"image": torch.rand(3, H, W, generator=torch.Generator().manual_seed(0)) * 255, "height": H, "width": W,
            "depth": torch.full((H, W), 2.0), "intrinsics": K.clone(), "pose": pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0),
            "stream_id": "room", "episode_id": 0}
    if with_truth:
        truth = Instances((H, W))
        truth.gt_boxes = Boxes(torch.tensor([[0.0, 0.0, 64.0, 96.0]]))
        truth.gt_classes = torch.tensor([3])
        item["instances"] = truth
    return item


def read_back(model, item):
    """The memory of stream "room" read back at the frame's own pixels."""
    state = model.memory_store.get("room")
    return model.memory.read([state], item["depth"][None], item["intrinsics"][None], item["pose"][None], [(H, W)])[0][0]


def write_tiny_clip(path, jit=False, seed=0):
    """A CLIP model of the real architecture family (512-d text projection, CLIP's 49 408-token vocabulary and 77-token
    context) with one small random text and vision layer, saved where ``clip.load`` reads real weights: a state dict,
    or with ``jit`` a traced TorchScript archive, as OpenAI's ViT-B-32.pt is."""
    import clip.model

    torch.manual_seed(seed)
    model = clip.model.CLIP(embed_dim=512, image_resolution=32, vision_layers=1, vision_width=64, vision_patch_size=16,
                            context_length=77, vocab_size=49408, transformer_width=64, transformer_heads=1,
                            transformer_layers=1).eval()
    if jit:
        torch.jit.trace_module(model, {"encode_text": torch.zeros(1, 77, dtype=torch.long)}).save(path)
    else:
        torch.save(model.state_dict(), path)
    return path


# The synthetic configs of each memory type (configs/synthetic/).
SYNTHETIC_CONFIGS = {
    "implicit_object": "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml",
    "explicit_object": "Detic-C2_R18_Synthetic_ExplicitObjectMemory.yaml",
    "implicit_pixel": "Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml",
    "mamba": "Detic-C2_R18_Synthetic_Mamba.yaml",
    "mamba_pixel": "Detic-C2_R18_Synthetic_MambaPixel.yaml",
}
SYNTHETIC_K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])


def synthetic_predictor(memory_type="implicit_object", *opts):
    """The synthetic config of ``memory_type`` with random weights (seed 0), every detection kept and written, W_m
    Xavier-initialised (the read changes the features), on 48 x 64 frames."""
    from detic_memory import EmbodiedPredictor
    from detic_memory.config import load_config

    cfg = load_config(os.path.join(REPO, "configs", "synthetic", SYNTHETIC_CONFIGS[memory_type]),
                      ["MODEL.WEIGHTS", "", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH",
                       "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.MEMORY.MAMBA.WRITE_SCORE", "0.0",
                       "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST", "64", "TEST.DETECTIONS_PER_IMAGE", "10",
                       "MODEL.MEMORY.PROJ_INIT", "xavier", *opts])
    torch.manual_seed(0)
    return EmbodiedPredictor(cfg)


def random_frame(stream, index, size=(48, 64)):
    """Frame ``index`` of robot ``stream``: random colours and depth (1-3 m), a pose turning 0.4 rad a frame."""
    rng = np.random.default_rng(100 * stream + index)
    depth = rng.uniform(1.0, 3.0, size).astype(np.float32)
    from detic_memory.geometry import pose_from_xyz_theta

    pose = pose_from_xyz_theta(0.3 * stream, 0.0, 1.25, 0.4 * index).numpy()
    return dict(rgb=rng.integers(0, 256, size + (3,), dtype=np.uint8), depth=depth, intrinsics=SYNTHETIC_K, pose=pose,
                stream_id=f"robot{stream}")


def write_synthetic_recording(path, fmt="tum", episodes=1, frames=3, size="64x48", *extra):
    """One synthetic test scene written by ``tools/make_synthetic.py`` as a recording of format ``fmt`` (``dataset``,
    ``tum``, ``rosbag``, ``rosbag2``, ``mcap``) at ``path``: ``episodes`` episodes of ``frames`` frames of ``size``,
    with ``extra`` arguments; returns ``path``."""
    path = str(path)
    assert load_tool("make_synthetic").main(["--format", fmt, "--output", path, "--split", "test", "--scenes", "1",
                                             "--episodes-per-scene", str(episodes), "--frames-per-episode",
                                             str(frames), "--size", size, *extra]) == 0
    return path

