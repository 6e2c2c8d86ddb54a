"""The benchmark's research switches: config keys that only an experiment or a diagnostic varies.

:func:`add_benchmark_config` adds them (after the plugin's keys) under ``MODEL.MEMORY``, beside the plugin's own, so
that the experiment specs and the cached configs name them as they always have. A model built by
:func:`~embodied_bench.diagnostics.build_benchmark_model` (the benchmark's trainer does) honours them; the plugin's
own ``EmbodiedDetector`` does not know them.

``MODEL.MEMORY.ORACLE_WRITE``        upper bounds that write ground truth instead of the detections, at test and when
                                     the memory is precomputed: "" (the method), "model_embedding" (ground-truth
                                     boxes, and masks when the dataset has them, with the model's own z_o of those
                                     boxes), "text_embedding" (the same pixels with their class's text embedding),
                                     "matched_text_embedding" (as "text_embedding", only the objects a detection of
                                     their class scoring above tau_s overlaps with IoU >= 0.5),
                                     "true_positive_text_embedding" (the frame's own detections that overlap an object
                                     of their class by IoU >= 0.5, with their class's text embedding)
``MODEL.MEMORY.WRITTEN_FEATURE``     what the implicit object memory writes for a detection: "object_embedding" (its
                                     z_o, Eq. 4), "class_embedding" (the text embedding z_l of its predicted class),
                                     "box_feature" (the last box stage's feature x that z_o = W x is projected from,
                                     the box head's width; L2-normalised with NORMALIZE_OBJECT_FEATURES) or
                                     "box_feature_and_embedding" (x and z_o, each L2-normalised, side by side)
``MODEL.MEMORY.WRITE_IN_TRAINING``   in training, also write each batch's detections (an extra no-grad inference
                                     pass) instead of reading only the precomputed memory
``MODEL.MEMORY.PRECOMPUTED_EXCLUDE`` "episode": each training frame reads its scene's precomputed memory without what
                                     its own episode wrote (the precomputation then saves each episode's part)
``MODEL.MEMORY.MIN_OCCUPANCY``       occupancy gate of the implicit object memory's read: a cell is read back only if
                                     an object was written there in at least this fraction of its views (0: off)
"""
from detic_memory.config import MAMBA_TYPES
from detic_memory.config import load_config as load_plugin_config
from detic_memory.engine.resume import register_resume_check

__all__ = ["add_benchmark_config", "check_benchmark_config", "load_config", "ORACLE_WRITES", "WRITTEN_FEATURES",
           "BOX_FEATURE_WRITES"]

ORACLE_WRITES = ("", "model_embedding", "text_embedding", "matched_text_embedding", "true_positive_text_embedding")
WRITTEN_FEATURES = ("object_embedding", "class_embedding", "box_feature", "box_feature_and_embedding")
BOX_FEATURE_WRITES = ("box_feature", "box_feature_and_embedding")


def add_benchmark_config(cfg):
    """Add the research switches (at the values that make the model the plugin's own: the paper's method); the
    plugin's keys must be there already (``detic_memory.add_detic_memory_config``). Calling it again leaves the
    config as it is."""
    m = cfg.MODEL.MEMORY
    if "ORACLE_WRITE" in m:
        return cfg
    m.ORACLE_WRITE = ""
    m.WRITTEN_FEATURE = "object_embedding"
    m.WRITE_IN_TRAINING = False
    m.PRECOMPUTED_EXCLUDE = ""
    m.MIN_OCCUPANCY = 0.0
    return cfg


@register_resume_check
def _written_in_training(cfg):
    """Why a training with ``WRITE_IN_TRAINING`` cannot be resumed exactly (for the plugin's ``resumable``)."""
    memory = cfg.MODEL.get("MEMORY")
    if memory is not None and memory.get("WRITE_IN_TRAINING", False):
        return "MODEL.MEMORY.WRITE_IN_TRAINING writes a memory that no checkpoint holds"
    return None


def load_config(config_file: str = "", opts=(), freeze: bool = True):
    """The plugin's :func:`detic_memory.config.load_config` with the research switches added."""
    return load_plugin_config(config_file, opts, freeze=freeze, add_keys=(add_benchmark_config,))


def check_benchmark_config(cfg):
    """Raise a clear error for invalid or contradictory research switches."""
    m = cfg.MODEL.MEMORY
    if m.ORACLE_WRITE not in ORACLE_WRITES:
        raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={m.ORACLE_WRITE!r}: expected one of {ORACLE_WRITES}")
    if m.ORACLE_WRITE and m.TYPE in MAMBA_TYPES:
        raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={m.ORACLE_WRITE!r} writes to a ground-plane object memory, "
                         f"not MODEL.MEMORY.TYPE={m.TYPE!r}'s feature banks")
    if m.ORACLE_WRITE and m.TYPE == "implicit_pixel":
        raise ValueError("MODEL.MEMORY.ORACLE_WRITE writes objects; the implicit pixel memory writes pixel features")
    occupancy = m.MIN_OCCUPANCY
    if isinstance(occupancy, bool) or not isinstance(occupancy, (int, float)) or not 0 <= occupancy <= 1:
        raise ValueError(f"MODEL.MEMORY.MIN_OCCUPANCY={occupancy!r} must be in [0, 1] (0: no gate)")
    if occupancy and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.MIN_OCCUPANCY={occupancy!r} gates the implicit object memory's read; "
                         f"MODEL.MEMORY.TYPE={m.TYPE!r} " + ("has OCCUPANCY_THRESH" if m.TYPE == "explicit_object"
                                                            else "has no object cells"))
    written = m.WRITTEN_FEATURE
    if written not in WRITTEN_FEATURES:
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r}: expected one of {WRITTEN_FEATURES}")
    if written != "object_embedding" and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} is an implicit object memory's write, not "
                         f"MODEL.MEMORY.TYPE={m.TYPE!r}'s")
    if written != "object_embedding" and m.ORACLE_WRITE == "model_embedding":
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} contradicts MODEL.MEMORY.ORACLE_WRITE="
                         "'model_embedding' (which writes z_o); use ORACLE_WRITE 'text_embedding' for ground-truth "
                         "boxes with their class embeddings")
    if written in BOX_FEATURE_WRITES and m.ORACLE_WRITE:
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} writes the detections' box features; "
                         f"MODEL.MEMORY.ORACLE_WRITE={m.ORACLE_WRITE!r} writes ground truth: use one or the other")
    if written in BOX_FEATURE_WRITES and m.FEATURE_DIM:
        raise ValueError(f"MODEL.MEMORY.WRITTEN_FEATURE={written!r} sizes the memory from the box head; set "
                         f"MODEL.MEMORY.FEATURE_DIM to 0, not {m.FEATURE_DIM}")
    exclude = m.PRECOMPUTED_EXCLUDE
    if exclude not in ("", "episode"):
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r}: expected '' or 'episode'")
    if exclude and m.TYPE != "implicit_object":
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r} subtracts an episode's (M, V) from its "
                         f"scene's: the implicit object memory's, not MODEL.MEMORY.TYPE={m.TYPE!r}")
    if exclude and m.WRITE_IN_TRAINING:
        raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_EXCLUDE={exclude!r} reads a fresh copy of the scene's memory "
                         "for every training frame, where MODEL.MEMORY.WRITE_IN_TRAINING's writes would be lost; "
                         "use one or the other")
