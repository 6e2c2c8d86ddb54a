"""Config keys of the plugin, Detectron2 style: ``add_*_config(cfg)`` functions that add defaults.

Typical use::

    from detectron2.config import get_cfg
    from detic_memory import add_detic_memory_config

    cfg = get_cfg()
    add_detic_memory_config(cfg)       # all of the plugin's keys (and CenterNet2's, if installed)
    cfg.merge_from_file("configs/...yaml")
    cfg.MODEL.MEMORY.ENABLED = True    # for detic_memory's tools and detic_memory.build_model

Memory is on in either of two equivalent ways (:func:`memory_enabled`):

- ``MODEL.META_ARCHITECTURE: EmbodiedDetector`` with ``MODEL.MEMORY.BASE_META_ARCHITECTURE`` the detector to make
  embodied: Detectron2's own ``build_model`` (so ``DefaultTrainer`` and any project's ``train_net.py``) builds it;
- ``MODEL.MEMORY.ENABLED: True``: ``detic_memory.build_model`` makes ``MODEL.META_ARCHITECTURE`` embodied.
"""
from detectron2.config import CfgNode as CN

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
ORACLE_WRITES = ("", "model_embedding", "text_embedding", "matched_text_embedding", "true_positive_text_embedding")
PERSIST_MODES = ("scene", "episode")
OBJECT_EMBEDDINGS = ("scored", "final_box")
WRITTEN_FEATURES = ("object_embedding", "class_embedding")
WRITE_REGIONS = ("auto", "box")
# Keys added after configs were first saved (by trainings, in checkpoints' folders), with the value a config saved
# before the key existed behaved as: a saved config without the key is read with that value, not today's default.
KEYS_ADDED_LATER = {
    "MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES": False,
    "MODEL.MEMORY.OBJECT_EMBEDDING": "final_box",
    "MODEL.MEMORY.WRITE_STRIDE": 1,
    "MODEL.MEMORY.STORAGE_DTYPE": "float32",
    "MODEL.MEMORY.WRITTEN_FEATURE": "object_embedding",
    "MODEL.MEMORY.DECAY": 1.0,
    "MODEL.MEMORY.MIN_OCCUPANCY": 0.0,
    "MODEL.MEMORY.WRITE_REGION": "auto",
}
STORAGE_DTYPES = ("float32", "float16")
NOISE_KEYS = ("DEPTH_STD", "POSITION_STD", "HEADING_STD")


def add_memory_config(cfg):
    """Add ``MODEL.MEMORY.*``, ``SOLVER.MEMORY_LR_FACTOR`` and ``SOLVER.MEMORY_ONLY_ITERS`` (no-op for keys that
    exist)."""
    if "MEMORY" in cfg.MODEL:
        return cfg
    cfg.MODEL.MEMORY = CN()
    m = cfg.MODEL.MEMORY
    # Off: detic_memory.build_model(cfg) returns exactly the base model. MODEL.META_ARCHITECTURE
    # "EmbodiedDetector" is memory on whatever this says.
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
    m.CELL_SIZE = 0.2
    # Up axis of the world frame: "z" (default), "y" or "x", optionally signed ("-y").
    m.UP_AXIS = "z"
    # Depth beyond this range (metres) is no return, like 0, negative, NaN and inf.
    m.MAX_DEPTH = 10.0
    # tau_s: only detections with score > SCORE_THRESH are written (Eq. 4).
    m.SCORE_THRESH = 0.3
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
    # What the implicit object memory writes for each detection: "object_embedding" = its z_o (Eq. 4, the paper);
    # "class_embedding" = the (L2-normalised) text embedding z_l of its predicted class, the vector its
    # zero-shot classifier compares z_o with (beyond the paper: the write the text-embedding oracle makes, from the
    # detector's own boxes and classes). Needs a box predictor with class text embeddings.
    m.WRITTEN_FEATURE = "object_embedding"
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
    # Occupancy gate of the implicit object memory (beyond the paper): a cell is read back only if an object was
    # written there in at least this fraction of its views (W / V), so that detections one viewpoint makes and the
    # others do not (false positives, mostly) are not read back. 0 = every cell (the paper). The explicit memory's
    # OCCUPANCY_THRESH is the same fraction.
    m.MIN_OCCUPANCY = 0.0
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
    m.BOX_DEPTH_TOLERANCE = 0.5
    # Hard limit on the number of ground-plane cells of one stream.
    m.MAX_CELLS = 4_000_000
    # Initialisation of W_m: "zeros" (the wrapped model starts as the base model) or "xavier".
    m.PROJ_INIT = "zeros"
    # In training, also write this batch's detections (an extra no-grad inference pass).
    # Off: training reads memory states loaded from tools/precompute_memory.py, as the paper.
    m.WRITE_IN_TRAINING = False
    # Upper bounds (not for deployment): write ground truth instead of the detections, at test and when the
    # memory is precomputed. "" = the detections (the method); "model_embedding" = the ground-truth boxes
    # (masks when the dataset has them) with the model's own z_o of those boxes; "text_embedding" = the same
    # pixels with the text embedding of their class; "matched_text_embedding" = as "text_embedding", but only the
    # ground-truth objects the detector found in that frame (a detection of their class scoring above SCORE_THRESH
    # with IoU >= 0.5): the detector's own finds with nothing wrong written; "true_positive_text_embedding" = the
    # detector's own detections (their boxes and scores) that overlap a ground-truth object of their class by
    # IoU >= 0.5, with their class's text embedding: its false positives left out. The data mappers then keep
    # annotations at test.
    m.ORACLE_WRITE = ""
    # What a training frame does not read of its scene's precomputed memory. "": nothing (the paper: the whole
    # scene, this frame's own detections included). "episode": what its own episode wrote -- each training frame
    # reads the memory its scene's other episodes wrote, as a test frame reads memory written by other views,
    # never by itself. The precomputation then also saves each episode's part (implicit object memory only).
    m.PRECOMPUTED_EXCLUDE = ""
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
    return cfg


def add_zero_shot_config(cfg):
    """Add the DETIC-style zero-shot classifier keys under ``MODEL.ROI_BOX_HEAD`` (Detic's names)."""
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


def add_detic_memory_config(cfg):
    """Add every key the plugin uses (memory, zero-shot head, embodied data and evaluation), and
    CenterNet2's keys when ``centernet2`` is installed."""
    from .data.config import add_embodied_data_config

    try:
        from centernet.config import add_centernet_config
    except ImportError:  # CenterNet2 is optional
        add_centernet_config = None
    if add_centernet_config is not None and "CENTERNET" not in cfg.MODEL:
        add_centernet_config(cfg)
    add_zero_shot_config(cfg)
    add_memory_config(cfg)
    add_embodied_data_config(cfg)
    return cfg


EMBODIED_META_ARCHITECTURE = "EmbodiedDetector"


def memory_enabled(cfg) -> bool:
    """True when ``cfg`` builds a model with memory: ``MODEL.META_ARCHITECTURE EmbodiedDetector`` or
    ``MODEL.MEMORY.ENABLED True``."""
    if cfg.MODEL.META_ARCHITECTURE == EMBODIED_META_ARCHITECTURE:
        return True
    return "MEMORY" in cfg.MODEL and bool(cfg.MODEL.MEMORY.ENABLED)


def base_meta_architecture(cfg) -> str:
    """The name of the meta-architecture an embodied model of ``cfg`` wraps."""
    if cfg.MODEL.META_ARCHITECTURE != EMBODIED_META_ARCHITECTURE:
        return cfg.MODEL.META_ARCHITECTURE
    if "MEMORY" not in cfg.MODEL:
        raise KeyError(
            "MODEL.META_ARCHITECTURE='EmbodiedDetector' needs detic_memory's config keys: call "
            "detic_memory.add_detic_memory_config(cfg) (or add_memory_config) before merging the config file"
        )
    name = cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE
    if not name or name == EMBODIED_META_ARCHITECTURE:
        raise ValueError(
            f"MODEL.MEMORY.BASE_META_ARCHITECTURE={name!r}: name the meta-architecture that EmbodiedDetector makes "
            "embodied, e.g. 'GeneralizedRCNN' or Detic's 'CustomRCNN'"
        )
    return name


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
    if m.get("ORACLE_WRITE", "") not in ORACLE_WRITES:
        raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={m.ORACLE_WRITE!r}: expected one of {ORACLE_WRITES}")
    if m.TYPE in MAMBA_TYPES:
        if m.get("ORACLE_WRITE", ""):
            raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={m.ORACLE_WRITE!r} writes to a ground-plane object memory, "
                             f"not MODEL.MEMORY.TYPE={m.TYPE!r}'s feature banks")
        if m.get("PRECOMPUTED_PATH", ""):
            raise ValueError(f"MODEL.MEMORY.TYPE={m.TYPE!r} fills its banks online (training writes each batch's "
                             "ground-truth pixels and proposals); it reads no MODEL.MEMORY.PRECOMPUTED_PATH")
        b = m.MAMBA
        for key in ("HEADS", "CAPACITY", "READ_KEYS", "PIXELS_PER_BOX", "TOP_PROPOSALS"):
            if not (isinstance(b[key], int) and b[key] >= 1):
                raise ValueError(f"MODEL.MEMORY.MAMBA.{key}={b[key]!r} must be an integer >= 1")
        if not 0 <= b.WRITE_SCORE <= 1:
            raise ValueError(f"MODEL.MEMORY.MAMBA.WRITE_SCORE={b.WRITE_SCORE!r} must be in [0, 1]")
    if m.get("ORACLE_WRITE", "") and m.TYPE == "implicit_pixel":
        raise ValueError("MODEL.MEMORY.ORACLE_WRITE writes objects; the implicit pixel memory writes pixel features")
    if m.PROJ_INIT not in ("zeros", "xavier"):
        raise ValueError(f"MODEL.MEMORY.PROJ_INIT={m.PROJ_INIT!r}: expected 'zeros' or 'xavier'")
    if not (isinstance(m.get("WRITE_STRIDE", 1), int) and m.get("WRITE_STRIDE", 1) >= 1):
        raise ValueError(f"MODEL.MEMORY.WRITE_STRIDE={m.WRITE_STRIDE!r} must be an integer >= 1")
    if m.get("STORAGE_DTYPE", "float32") not in STORAGE_DTYPES:
        raise ValueError(f"MODEL.MEMORY.STORAGE_DTYPE={m.STORAGE_DTYPE!r}: expected one of {STORAGE_DTYPES}")
    if m.get("OBJECT_EMBEDDING", "scored") not in OBJECT_EMBEDDINGS:
        raise ValueError(f"MODEL.MEMORY.OBJECT_EMBEDDING={m.OBJECT_EMBEDDING!r}: expected one of {OBJECT_EMBEDDINGS}")
    decay = m.get("DECAY", 1.0)
    if not (isinstance(decay, (int, float)) and 0 < decay <= 1):
        raise ValueError(f"MODEL.MEMORY.DECAY={decay!r} must be in (0, 1] (1: no forgetting)")
    if decay != 1 and m.TYPE not in ("implicit_object", "explicit_object"):
        raise ValueError(f"MODEL.MEMORY.DECAY={decay!r} scales the object memories' M and V; MODEL.MEMORY.TYPE "
                         f"{m.TYPE!r} has neither")
    noise = m.get("NOISE", {})
    for key in NOISE_KEYS:
        value = noise.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 <= value < float("inf")):
            raise ValueError(f"MODEL.MEMORY.NOISE.{key}={value!r} must be a finite number >= 0 (0: no noise)")
    occupancy = m.get("MIN_OCCUPANCY", 0.0)
    if isinstance(occupancy, bool) or not isinstance(occupancy, (int, float)) or not 0 <= occupancy <= 1:
        raise ValueError(f"MODEL.MEMORY.MIN_OCCUPANCY={occupancy!r} must be in [0, 1] (0: no gate)")
    if occupancy and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.MIN_OCCUPANCY={occupancy!r} gates the implicit object memory's read; "
                         f"MODEL.MEMORY.TYPE={m.TYPE!r} " + ("has OCCUPANCY_THRESH" if m.TYPE == "explicit_object"
                                                            else "has no object cells"))
    written = m.get("WRITTEN_FEATURE", "object_embedding")
    if written not in WRITTEN_FEATURES:
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r}: expected one of {WRITTEN_FEATURES}")
    if written != "object_embedding" and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} is an implicit object memory's write, not "
                         f"MODEL.MEMORY.TYPE={m.TYPE!r}'s")
    if written != "object_embedding" and m.get("ORACLE_WRITE", "") == "model_embedding":
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} contradicts MODEL.MEMORY.ORACLE_WRITE="
                         "'model_embedding' (which writes z_o); use ORACLE_WRITE 'text_embedding' for ground-truth "
                         "boxes with their class embeddings")
    region = m.get("WRITE_REGION", "auto")
    if region not in WRITE_REGIONS:
        raise ValueError(f"MODEL.MEMORY.WRITE_REGION={region!r}: expected one of {WRITE_REGIONS}")
    if region != "auto" and m.TYPE not in ("implicit_object", "explicit_object"):
        raise ValueError(f"MODEL.MEMORY.WRITE_REGION={region!r} chooses the pixels the object memories write; "
                         f"MODEL.MEMORY.TYPE={m.TYPE!r} writes none per detection")
    exclude = m.get("PRECOMPUTED_EXCLUDE", "")
    if exclude not in ("", "episode"):
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r}: expected '' or 'episode'")
    if exclude and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r} subtracts an episode's (M, V) from its "
                         f"scene's: the implicit object memory's, not MODEL.MEMORY.TYPE={m.TYPE!r}")
    if exclude and m.WRITE_IN_TRAINING:
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r} reads a fresh copy of the scene's memory "
                         "for every training frame, where MODEL.MEMORY.WRITE_IN_TRAINING's writes would be lost; "
                         "use one or the other")
    if m.PERSIST == "episode" and m.PRECOMPUTED_PATH:
        raise ValueError(
            f"MODEL.MEMORY.PERSIST='episode' with MODEL.MEMORY.PRECOMPUTED_PATH={m.PRECOMPUTED_PATH!r}: a precomputed "
            "memory holds whole scenes, and 'episode' would discard it at every new episode. Use PERSIST 'scene' to "
            "train on it (evaluate with memory reset every episode with TEST.MEMORY_PROTOCOL 'episode')"
        )
