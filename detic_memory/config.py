"""The plugin's config keys, Detectron2 style: one function, :func:`add_detic_memory_config`, adds every key with its
default (each default is defined here, once, where its key is added).

Typical use::

    from detectron2.config import get_cfg
    from detic_memory import add_detic_memory_config

    cfg = get_cfg()
    add_detic_memory_config(cfg)       # all of the plugin's keys (and CenterNet2's, if installed)
    cfg.merge_from_file("configs/...yaml")

A config asks for memory with ``MODEL.META_ARCHITECTURE: EmbodiedDetector`` and names the detector it makes embodied
in ``MODEL.MEMORY.BASE_META_ARCHITECTURE``: Detectron2's own ``build_model`` (so ``DefaultTrainer`` and any project's
``train_net.py``) builds it. ``MODEL.MEMORY.ENABLED True`` is a shorthand of this project's tools and of
:func:`detic_memory.build_model`: it makes ``MODEL.META_ARCHITECTURE`` itself embodied (:func:`memory_enabled`).
"""
import difflib
import logging
import os
import re
from typing import Callable, List, Sequence

import torch
from detectron2.config import CfgNode, get_cfg

from .memory import defaults as memory_defaults

CN = CfgNode

# The paper's lambda (Eq. 8) per memory type (Section V.A).
PAPER_MEMORY_WEIGHTS = {
    "implicit_object": 5.0,
    "explicit_object": 100.0,
    "implicit_pixel": 20.0,
    # MAMBA adds its attention's output as is (the residual of Sun et al.): lambda 1
    "mamba": 1.0,
    "mamba_pixel": 1.0,
}
MEMORY_TYPES = ("implicit_object", "explicit_object", "implicit_pixel", "mamba", "mamba_pixel")
MAMBA_TYPES = ("mamba", "mamba_pixel")
OBJECT_MEMORY_TYPES = ("implicit_object", "explicit_object")
PERSIST_MODES = ("scene", "episode")
OBJECT_EMBEDDINGS = ("scored", "final_box")
WRITE_REGIONS = ("auto", "box")
STORAGE_DTYPES = ("float32", "float16")
ON_FULL_MODES = memory_defaults.ON_FULL_MODES
BOX_WRITES = memory_defaults.BOX_WRITES
NOISE_KEYS = ("DEPTH_STD", "POSITION_STD", "HEADING_STD")
MEMORY_PROTOCOLS = ("scene", "episode", "scene_x2")
# The episode ranges (first, last; 1-based, inclusive) of the long-term stage breakdown (TEST.AP50_STAGES).
DEFAULT_STAGES = ((1, 10), (11, 25), (26, 50), (51, 100))


def _add_memory_keys(cfg):
    """``MODEL.MEMORY.*``, ``SOLVER.MEMORY_LR_FACTOR``, ``SOLVER.MEMORY_ONLY_ITERS`` and ``TEST.AMP.*``."""
    cfg.MODEL.MEMORY = CN()
    m = cfg.MODEL.MEMORY
    # The shorthand of this project's tools and of detic_memory.build_model: True makes MODEL.META_ARCHITECTURE
    # embodied. MODEL.META_ARCHITECTURE "EmbodiedDetector" (the shipped configs' way) is memory on whatever this says.
    m.ENABLED = False
    # With MODEL.META_ARCHITECTURE "EmbodiedDetector": the meta-architecture it makes embodied
    # (GeneralizedRCNN, Detic's CustomRCNN, ...; any with ROI box heads).
    m.BASE_META_ARCHITECTURE = "GeneralizedRCNN"
    # implicit_object (the paper's method), explicit_object, implicit_pixel; the MAMBA baseline (feature banks and
    # attention, no geometry): mamba (pixel and instance banks), mamba_pixel (pixel bank only).
    m.TYPE = "implicit_object"
    # Only when MODEL.BACKBONE.NAME is "MemoryBackbone" in an embodied model: the backbone it wraps
    # (the same model as MODEL.BACKBONE.NAME <that backbone>). Otherwise unused: the embodied model
    # wraps MODEL.BACKBONE.NAME itself.
    m.BASE_BACKBONE = ""
    # Ground-plane cell size in metres (the paper: 0.2 m).
    m.CELL_SIZE = memory_defaults.CELL_SIZE
    # Up axis of the world frame: "z" (default), "y" or "x", optionally signed ("-y").
    m.UP_AXIS = memory_defaults.UP_AXIS
    # Depth beyond this range (metres) is no return, like 0, negative, NaN and inf.
    m.MAX_DEPTH = memory_defaults.MAX_DEPTH
    # tau_s: only detections with score > SCORE_THRESH are written (Eq. 4).
    m.SCORE_THRESH = memory_defaults.SCORE_THRESH
    # tau_o: occupancy threshold of the explicit object memory (Eq. 11).
    m.OCCUPANCY_THRESH = 0.4
    # lambda of Eq. 8; a negative value means the paper's value for TYPE (5 / 100 / 20).
    m.WEIGHT = -1.0
    # Backbone levels enhanced by memory; [] = every level the backbone computes directly
    # (for an FPN: the lateral levels), the levels of its top block (P6/P7) are then computed
    # from the enhanced features.
    m.IN_FEATURES = []
    # d2: size of the object embeddings z_o stored in memory; 0 = infer from the box predictor.
    m.FEATURE_DIM = 0
    # Hidden size of the implicit pixel memory's GRU (d3).
    m.PIXEL_HIDDEN_DIM = 256
    # "scene": a stream's memory persists across its episodes; "episode": reset at each new episode.
    m.PERSIST = "scene"
    # Implicit object memory: L2-normalise each object embedding z_o before it is written, so that every object
    # pixel weighs the same in its cell's average whatever the length of its z_o. Detic's z_o are unit vectors
    # already (its classifier normalises them); this project's zero-shot heads' are not (their classifier takes
    # the cosine, so the length carries no class evidence). Off: z_o are written as the box predictor gives them.
    m.NORMALIZE_OBJECT_FEATURES = False
    # The object embedding z_o of a final detection (written to the object memories, and its pred_embeddings):
    # "scored" = the feature the last box stage's classifier scored for the proposal the detection came from (Eq. 3;
    # kept from the forward pass, no extra work); "final_box" = the final box pooled again through the last stage's
    # box head (a second ROI pass).
    m.OBJECT_EMBEDDING = "scored"
    # The object memories write every WRITE_STRIDE-th pixel of the frame in each direction (the middle pixel of each
    # stride x stride block; its depth, mask value and box test as in the full image): 1 = every pixel (Eq. 5-7
    # exactly). A larger stride makes the write's cost fall with its square; each cell's average F is then taken
    # over the kept pixels, and a cell seen only by skipped pixels counts no view (tools/benchmark_memory.py
    # measures how much the written memory differs).
    m.WRITE_STRIDE = 1
    # The pixels each detection writes to the object memories (Eq. 5): "auto" = the pixels of its instance mask when
    # the detector predicts masks (MODEL.MASK_ON, the paper's write), else the pixels of its box within
    # BOX_DEPTH_TOLERANCE of the box's median depth; "box" = always the box and depth band, masks or not (the
    # box-only detectors' write, cheaper than pasting masks; measures what masks add).
    m.WRITE_REGION = "auto"
    # Storage of each stream's memory features (M, or the pixel memory's hidden states): "float32", or "float16" for
    # half the memory (about 1.6 MB per 100 m^2 observed with d2 = 512); writes and reads compute in float32, and each
    # write's sum is rounded to float16 (tools/benchmark_memory.py measures the error of |M| this gives).
    m.STORAGE_DTYPE = "float32"
    # Forgetting between visits of a place (beyond the paper): when a memory file is loaded for a new visit
    # (EmbodiedPredictor.load_memory, tools/run_stream.py --memory), every cell's view count V and feature sum M are
    # multiplied by DECAY (V rounded, at least 1): each cell keeps its mean M / V, and the new visit's observations
    # weigh more against it, so that objects moved since are overwritten sooner. 1 = remember all (the paper).
    # Object memories only.
    m.DECAY = 1.0
    # Sensor noise on the geometry (the paper's robustness experiment; 0 = none): Gaussian noise added to every depth
    # pixel (metres), to the camera position on the ground plane (metres, per frame) and to its heading about the up
    # axis (radians, per frame), before the frame's memory read and write -- at test, in training and when the memory
    # is precomputed, so that a model trained with noise sees it everywhere. The paper's sigma: 0.1 m, 0.1 m,
    # 0.01 rad (detic_memory.geometry.perturb_depth_and_pose). SEED seeds the noise (reproducible walks).
    m.NOISE = CN()
    m.NOISE.DEPTH_STD = 0.0
    m.NOISE.POSITION_STD = 0.0
    m.NOISE.HEADING_STD = 0.0
    m.NOISE.SEED = 0
    # Box-only detectors: a box pixel belongs to the object if its depth is within this many
    # metres of the object's median depth in the box.
    m.BOX_DEPTH_TOLERANCE = memory_defaults.DEPTH_TOLERANCE
    # Limit on the number of ground-plane cells of one stream.
    m.MAX_CELLS = memory_defaults.MAX_CELLS
    # A frame whose new cells would pass MAX_CELLS: "evict" first drops the cells seen least recently (never one the
    # frame views; ties: the cell observed first goes first), in one batch of the write's shortfall plus
    # EVICT_FRACTION x MAX_CELLS cells, then writes; "error" raises MemoryCapacityError, the memory unchanged. A
    # frame that alone views more than MAX_CELLS cells: "evict" skips it (counted, run_stream's summary.json
    # "frames_over_capacity"), "error" raises.
    m.ON_FULL = memory_defaults.ON_FULL
    m.EVICT_FRACTION = memory_defaults.EVICT_FRACTION
    # The box write's algorithm (box-only detections of the object memories): "auto" (the grid on CPU, fewer flops;
    # the dense pass elsewhere, a fixed number of kernels and no host read), "grid" or "dense". The counts are equal.
    m.BOX_WRITE = memory_defaults.BOX_WRITE
    # The dense box write's working memory at most, MiB: it takes a frame's boxes in chunks that fit (on a GPU three
    # chunks at 640x480 with 100 boxes of up to 320x270 pixels; each chunk launches 8 kernels).
    m.BOX_WRITE_MAX_MIB = memory_defaults.BOX_WRITE_MAX_MIB
    # Initialisation of W_m: "zeros" (the wrapped model starts as the base model) or "xavier".
    m.PROJ_INIT = "zeros"
    # Memory file of tools/precompute_memory.py (the training scenes' memory written by the base
    # detector), loaded before training; "" = none (training starts from empty memories).
    m.PRECOMPUTED_PATH = ""
    # MAMBA (TYPE mamba / mamba_pixel; Sun et al. 2021, with the settings of the paper's experiments)
    m.MAMBA = CN()
    m.MAMBA.HEADS = 16  # attention heads of every enhancement
    m.MAMBA.CAPACITY = 20_000  # entries per bank; beyond it random old entries are replaced
    m.MAMBA.READ_KEYS = 2_000  # entries sampled at random for each read
    m.MAMBA.PIXELS_PER_BOX = 100  # random feature pixels written per detection and level
    m.MAMBA.WRITE_SCORE = 0.2  # detections scoring at least this write their pixels
    m.MAMBA.TOP_PROPOSALS = 75  # proposals whose box-head features the instance bank takes per frame
    m.MAMBA.SEED = 0  # of the banks' random writes, replacements and reads
    # Learning rate of the memory layers = SOLVER.BASE_LR * SOLVER.MEMORY_LR_FACTOR
    # (the paper: 1e-5 base, 1e-4 memory).
    cfg.SOLVER.MEMORY_LR_FACTOR = 10.0
    # A warm-up with the base detector frozen: for the first this-many iterations only the memory layers learn
    # (every other parameter group at learning rate 0), then everything trains as the schedule says. 0 = off.
    cfg.SOLVER.MEMORY_ONLY_ITERS = 0
    if "OPTIMIZER" not in cfg.SOLVER:
        # "SGD" (the paper) or "ADAMW" (Detic's key; the CPU synthetic configs train from scratch with it).
        cfg.SOLVER.OPTIMIZER = "SGD"
    if "AMP" not in cfg.TEST:
        # Inference under autocast (EmbodiedPredictor's calls), as SOLVER.AMP.ENABLED is for training (Detectron2's
        # AMPTrainer): the detector computes in DTYPE, "float16", "bfloat16" or "" (the device's autocast default:
        # float16 on CUDA, bfloat16 on CPU); the memories read and write in float32 (detic_memory.modeling.precision).
        cfg.TEST.AMP = CN()
        cfg.TEST.AMP.ENABLED = False
        cfg.TEST.AMP.DTYPE = ""
    return cfg


def _add_zero_shot_keys(cfg):
    """The DETIC-style zero-shot classifier's keys under ``MODEL.ROI_BOX_HEAD``, with Detic's names: each is added
    unless Detic's own ``add_detic_config`` added it already."""
    h = cfg.MODEL.ROI_BOX_HEAD
    if "ZEROSHOT_WEIGHT_PATH" not in h:
        # .npy file, one row per class (C x D): text embeddings of the class names.
        h.ZEROSHOT_WEIGHT_PATH = ""
        # Embedding size D (512 for CLIP ViT-B/32).
        h.ZEROSHOT_WEIGHT_DIM = 512
        # Temperature T of Eq. 3 on the cosine similarity (DETIC: 50).
        h.NORM_TEMP = 50.0
    if "ZEROSHOT_WEIGHT_ROWS" not in h:
        # Rows of the .npy file to use, in class order; [] = all rows.
        h.ZEROSHOT_WEIGHT_ROWS = []
    if "USE_SIGMOID_CE" not in h:
        h.USE_SIGMOID_CE = True
    if "MULT_PROPOSAL_SCORE" not in h:
        h.MULT_PROPOSAL_SCORE = False
    return cfg


def _add_data_keys(cfg):
    """The embodied data pipeline's and evaluation's keys (keys that exist are kept):

    ``INPUT.DATASET_MAPPER_NAME``  mapper from ``detic_memory.data.mapper.MAPPER_REGISTRY``
                                   ("EmbodiedDatasetMapper", or Detectron2's "DatasetMapper")
    ``DATALOADER.EPISODES_PER_BATCH``  whole episodes per training iteration, all workers together (paper: 2)
    ``DATALOADER.FRAMES_PER_EPISODE``  frames of each episode in a batch, in order (paper: 20)
    ``DATALOADER.EPISODE_CLIP``    "random" or "start": which window of a longer episode a batch takes
    ``TEST.MEMORY_PROTOCOL``       one of :data:`MEMORY_PROTOCOLS`: "scene" (memory persists over a scene's episodes,
                                   the paper's default), "episode" (reset every episode), "scene_x2" (two passes)
    ``TEST.AP50_STAGES``           episode ranges [first, last] (1-based, inclusive) of the per-stage AP50 of
                                   long-term runs (default :data:`DEFAULT_STAGES`)
    """
    i, d, t = cfg.INPUT, cfg.DATALOADER, cfg.TEST
    defaults = [
        (i, "DATASET_MAPPER_NAME", "EmbodiedDatasetMapper"),
        (d, "EPISODES_PER_BATCH", 2),
        (d, "FRAMES_PER_EPISODE", 20),
        (d, "EPISODE_CLIP", "random"),
        (t, "MEMORY_PROTOCOL", "scene"),
        (t, "AP50_STAGES", [list(stage) for stage in DEFAULT_STAGES]),
    ]
    for node, key, value in defaults:
        if key not in node:
            setattr(node, key, value)
    return cfg


def add_detic_memory_config(cfg):
    """Add every key the plugin uses (memory, zero-shot head, embodied data and evaluation), and CenterNet2's keys
    when ``centernet2`` is installed. Calling it again leaves the config as it is."""
    try:
        from centernet.config import add_centernet_config
    except ImportError:  # CenterNet2 is optional
        add_centernet_config = None
    if add_centernet_config is not None and "CENTERNET" not in cfg.MODEL:
        add_centernet_config(cfg)
    _add_zero_shot_keys(cfg)
    if "MEMORY" not in cfg.MODEL:
        _add_memory_keys(cfg)
    _add_data_keys(cfg)
    return cfg


def memory_weight(cfg):
    """lambda of Eq. 8 for this config: MODEL.MEMORY.WEIGHT, or the paper's value for its type."""
    m = cfg.MODEL.MEMORY
    if m.WEIGHT >= 0:
        return float(m.WEIGHT)
    if m.TYPE not in PAPER_MEMORY_WEIGHTS:
        raise ValueError(
            f"MODEL.MEMORY.TYPE={m.TYPE!r} has no paper default for MODEL.MEMORY.WEIGHT; set it"
        )
    return PAPER_MEMORY_WEIGHTS[m.TYPE]


def _number(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float))


def check_memory_config(cfg):
    """Raise a clear error for invalid ``MODEL.MEMORY`` values."""
    m = cfg.MODEL.MEMORY
    if m.TYPE not in MEMORY_TYPES:
        raise ValueError(f"MODEL.MEMORY.TYPE={m.TYPE!r}: expected one of {MEMORY_TYPES}")
    if m.PERSIST not in PERSIST_MODES:
        raise ValueError(f"MODEL.MEMORY.PERSIST={m.PERSIST!r}: expected one of {PERSIST_MODES}")
    for key in ("CELL_SIZE", "MAX_DEPTH"):
        if not m[key] > 0:
            raise ValueError(f"MODEL.MEMORY.{key}={m[key]!r} must be > 0")
    if not 0 <= m.SCORE_THRESH <= 1:
        raise ValueError(f"MODEL.MEMORY.SCORE_THRESH={m.SCORE_THRESH!r} must be in [0, 1]")
    if m.TYPE in MAMBA_TYPES:
        if m.PRECOMPUTED_PATH:
            raise ValueError(f"MODEL.MEMORY.TYPE={m.TYPE!r} fills its banks online (training writes each batch's "
                             "ground-truth pixels and proposals); it reads no MODEL.MEMORY.PRECOMPUTED_PATH")
        b = m.MAMBA
        for key in ("HEADS", "CAPACITY", "READ_KEYS", "PIXELS_PER_BOX", "TOP_PROPOSALS"):
            if not (isinstance(b[key], int) and b[key] >= 1):
                raise ValueError(f"MODEL.MEMORY.MAMBA.{key}={b[key]!r} must be an integer >= 1")
        if not 0 <= b.WRITE_SCORE <= 1:
            raise ValueError(f"MODEL.MEMORY.MAMBA.WRITE_SCORE={b.WRITE_SCORE!r} must be in [0, 1]")
    if m.BOX_WRITE not in BOX_WRITES:
        raise ValueError(f"MODEL.MEMORY.BOX_WRITE={m.BOX_WRITE!r}: expected one of {BOX_WRITES}")
    if not (_number(m.BOX_WRITE_MAX_MIB) and 0 < m.BOX_WRITE_MAX_MIB < float("inf")):
        raise ValueError(f"MODEL.MEMORY.BOX_WRITE_MAX_MIB={m.BOX_WRITE_MAX_MIB!r} must be a finite number of MiB > 0 "
                         "(the dense box write's working memory at most)")
    if not (_number(m.BOX_DEPTH_TOLERANCE) and m.BOX_DEPTH_TOLERANCE >= 0):
        raise ValueError(f"MODEL.MEMORY.BOX_DEPTH_TOLERANCE={m.BOX_DEPTH_TOLERANCE!r} must be a number of metres >= 0 "
                         "(the depth band around a box's median depth that its object owns)")
    if m.ON_FULL not in ON_FULL_MODES:
        raise ValueError(f"MODEL.MEMORY.ON_FULL={m.ON_FULL!r}: expected one of {ON_FULL_MODES}")
    if not (_number(m.EVICT_FRACTION) and 0 <= m.EVICT_FRACTION <= 1):
        raise ValueError(f"MODEL.MEMORY.EVICT_FRACTION={m.EVICT_FRACTION!r} must be in [0, 1] (the fraction of "
                         "MAX_CELLS an eviction frees beyond what the write needs)")
    if m.PROJ_INIT not in ("zeros", "xavier"):
        raise ValueError(f"MODEL.MEMORY.PROJ_INIT={m.PROJ_INIT!r}: expected 'zeros' or 'xavier'")
    if not (isinstance(m.WRITE_STRIDE, int) and m.WRITE_STRIDE >= 1):
        raise ValueError(f"MODEL.MEMORY.WRITE_STRIDE={m.WRITE_STRIDE!r} must be an integer >= 1")
    if m.STORAGE_DTYPE not in STORAGE_DTYPES:
        raise ValueError(f"MODEL.MEMORY.STORAGE_DTYPE={m.STORAGE_DTYPE!r}: expected one of {STORAGE_DTYPES}")
    if m.OBJECT_EMBEDDING not in OBJECT_EMBEDDINGS:
        raise ValueError(f"MODEL.MEMORY.OBJECT_EMBEDDING={m.OBJECT_EMBEDDING!r}: expected one of {OBJECT_EMBEDDINGS}")
    if not (_number(m.DECAY) and 0 < m.DECAY <= 1):
        raise ValueError(f"MODEL.MEMORY.DECAY={m.DECAY!r} must be in (0, 1] (1: no forgetting)")
    if m.DECAY != 1 and m.TYPE not in OBJECT_MEMORY_TYPES:
        raise ValueError(f"MODEL.MEMORY.DECAY={m.DECAY!r} scales the object memories' M and V; MODEL.MEMORY.TYPE "
                         f"{m.TYPE!r} has neither")
    for key in NOISE_KEYS:
        value = m.NOISE[key]
        if not (_number(value) and 0 <= value < float("inf")):
            raise ValueError(f"MODEL.MEMORY.NOISE.{key}={value!r} must be a finite number >= 0 (0: no noise)")
    if m.WRITE_REGION not in WRITE_REGIONS:
        raise ValueError(f"MODEL.MEMORY.WRITE_REGION={m.WRITE_REGION!r}: expected one of {WRITE_REGIONS}")
    if m.WRITE_REGION != "auto" and m.TYPE not in OBJECT_MEMORY_TYPES:
        raise ValueError(f"MODEL.MEMORY.WRITE_REGION={m.WRITE_REGION!r} chooses the pixels the object memories "
                         f"write; MODEL.MEMORY.TYPE={m.TYPE!r} writes none per detection")
    if m.PERSIST == "episode" and m.PRECOMPUTED_PATH:
        raise ValueError(
            f"MODEL.MEMORY.PERSIST='episode' with MODEL.MEMORY.PRECOMPUTED_PATH={m.PRECOMPUTED_PATH!r}: a precomputed "
            "memory holds whole scenes, and 'episode' would discard it at every new episode. Use PERSIST 'scene' to "
            "train on it (evaluate with memory reset every episode with TEST.MEMORY_PROTOCOL 'episode')"
        )


# ----------------------------------------------------------------------------------------------------------------
# The config of a run: Detectron2's defaults, the plugin's keys, a config file and KEY VALUE overrides

def _add_detic_keys(cfg):
    """Detic's (and CenterNet2's) config keys, when Detic is installed; False otherwise."""
    try:
        from centernet.config import add_centernet_config
        from detic.config import add_detic_config
    except ImportError:
        return False
    if "CENTERNET" not in cfg.MODEL:
        add_centernet_config(cfg)
    add_detic_config(cfg)
    return True


def _unknown_keys(cfg, data: dict, prefix: str = ""):
    """Dotted keys of the YAML mapping ``data`` that ``cfg`` does not have."""
    unknown = []
    for key, value in data.items():
        if key == "_BASE_":
            continue
        if key not in cfg:
            unknown.append(prefix + key)
        elif isinstance(value, dict) and isinstance(cfg[key], CfgNode):
            unknown += _unknown_keys(cfg[key], value, prefix + key + ".")
    return unknown


def new_config(config_file: str = "", add_keys: Sequence[Callable] = ()):
    """Detectron2's defaults and the plugin's keys (:func:`add_detic_memory_config`), then each ``add_keys``
    function's (another package's ``add_*_config``), for ``config_file``.

    A Detic config (one that uses keys Detic adds, e.g. ``MODEL.TIMM`` or ``WITH_IMAGE_LABELS``) gets Detic's keys and
    defaults first, as Detic's own ``train_net.py`` gives them, when Detic is installed; other configs keep the
    plugin's defaults whether Detic is installed or not."""
    cfg = get_cfg()
    if config_file:
        probe = get_cfg()
        add_detic_memory_config(probe)
        for add in add_keys:
            add(probe)
        if _unknown_keys(probe, CfgNode.load_yaml_with_base(config_file, allow_unsafe=True)):
            _add_detic_keys(cfg)  # without Detic the merge below names the unknown key
    add_detic_memory_config(cfg)
    for add in add_keys:
        add(cfg)
    return cfg


def load_config(config_file: str = "", opts: Sequence[str] = (), freeze: bool = True,
                add_keys: Sequence[Callable] = ()):
    """:func:`new_config` (with ``add_keys``) + ``config_file`` + ``opts`` (a flat KEY VALUE list).

    A CUDA device on a machine without CUDA falls back to the CPU (with a warning), so every config runs
    anywhere."""
    if config_file and not os.path.isfile(config_file):
        raise FileNotFoundError(f"config file {config_file}: no such file (the shipped configs are in configs/, "
                                "e.g. configs/synthetic/ for CPU-sized models)")
    cfg = new_config(config_file, add_keys)
    if config_file:
        with _named_key_errors(cfg, f"{config_file}"):
            cfg.merge_from_file(config_file)
    opts = list(opts)
    if len(opts) % 2:
        raise ConfigError(f"config overrides {opts}: an odd number of words; they come in pairs, KEY VALUE")
    with _named_key_errors(cfg, "the command line's overrides"):
        cfg.merge_from_list(opts)
    use_available_device(cfg)
    if freeze:
        cfg.freeze()
    return cfg


class ConfigError(ValueError):
    """A config file or override names a key the config does not have, or gives a value it cannot take."""


def config_keys(cfg, prefix: str = "") -> List[str]:
    """Every dotted key of ``cfg`` (leaves only)."""
    keys = []
    for key, value in cfg.items():
        if isinstance(value, CfgNode):
            keys += config_keys(value, prefix + key + ".")
        else:
            keys.append(prefix + key)
    return keys


def nearest_keys(cfg, key: str, n: int = 3) -> List[str]:
    """The keys of ``cfg`` whose spelling is nearest to ``key``'s (its last part weighs most: a typo is usually
    there), at most ``n``."""
    keys = config_keys(cfg)
    by_leaf = {}
    for k in keys:
        by_leaf.setdefault(k.rsplit(".", 1)[-1], []).append(k)
    leaf, parent = key.rsplit(".", 1)[-1], key.rsplit(".", 1)[0] if "." in key else ""
    found = []
    for close in difflib.get_close_matches(leaf, list(by_leaf), n=n * 2, cutoff=0.6):
        # the same section first (MODEL.MEMORY.SCORE_THRES -> MODEL.MEMORY.SCORE_THRESH)
        found += sorted(by_leaf[close], key=lambda k: (k.rsplit(".", 1)[0] != parent, k))
    found += difflib.get_close_matches(key, keys, n=n, cutoff=0.6)
    return list(dict.fromkeys(found))[:n]


class _named_key_errors:
    """yacs's errors for an unknown key (``KeyError`` from a file, ``AssertionError`` from a list) and a bad value as
    one :class:`ConfigError` naming where the key came from and the nearest keys that exist."""

    def __init__(self, cfg, where: str):
        self.cfg, self.where = cfg, where

    def __enter__(self):
        return self

    def __exit__(self, kind, error, _traceback):
        if error is None or not isinstance(error, (KeyError, AssertionError, ValueError, TypeError)):
            return False
        message = error.args[0] if error.args and isinstance(error.args[0], str) else str(error)
        mismatch = re.match(r"Type mismatch \((.+?) vs\. (.+?)\) with values \((.*) vs\. (.*)\) for config key: (\S+)",
                            message)
        if mismatch:
            wanted, _, default, given, key = mismatch.groups()
            wanted = re.sub(r"<class '(\w+)'>", r"\1", wanted)
            raise ConfigError(f"{self.where}: {key} {given}: expected a {wanted} (the config has {default})") from error
        unknown = re.match(r"Non-existent (?:config )?key: (\S+)", message)
        if unknown:
            key = unknown.group(1)
            near = nearest_keys(self.cfg, key)
            hint = f"; did you mean {' or '.join(near)}?" if near else " (docs/config.md lists every key)"
            raise ConfigError(f"{self.where}: no config key {key}{hint}") from error
        raise ConfigError(f"{self.where}: {message}") from error


def use_available_device(cfg) -> None:
    """``MODEL.DEVICE`` a CUDA device on a machine without CUDA: set to ``cpu``, with one warning, so that every
    config (Detectron2's default device is ``cuda``) runs anywhere. ``cfg`` is changed in place (frozen or not)."""
    if str(cfg.MODEL.DEVICE).startswith("cuda") and not torch.cuda.is_available():
        logging.getLogger(__name__).warning("MODEL.DEVICE=%s but CUDA is not available: running on cpu "
                                            "(set MODEL.DEVICE cpu to say so)", cfg.MODEL.DEVICE)
        frozen = cfg.is_frozen()
        cfg.defrost()
        cfg.MODEL.DEVICE = "cpu"
        if frozen:
            cfg.freeze()
