"""``build_memory(cfg, ...)``: the spatial memory of ``MODEL.MEMORY.TYPE`` (a leaf module: the embodied detector
and the tools import it; it imports only the config checks and :mod:`detic_memory.memory`)."""
from typing import Optional, Sequence

import torch

from ..config import MAMBA_TYPES, check_memory_config
from ..memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory
from ..memory.mamba import MambaMemory

__all__ = ["build_memory"]


def build_memory(
    cfg,
    pixel_dim: int,
    feature_dim: Optional[int] = None,
    class_embeddings: Optional[torch.Tensor] = None,
    levels: Optional[Sequence[str]] = None,
    instance_dim: int = 0,
    instance_stages: int = 1,
):
    """The spatial memory of ``cfg.MODEL.MEMORY.TYPE``.

    ``pixel_dim`` is d1 (the enhanced levels' channels), ``feature_dim`` d2 (the object embeddings'
    size; ``MODEL.MEMORY.FEATURE_DIM`` when > 0), ``class_embeddings`` the classifier's text
    embeddings (needed by the explicit memory). MAMBA (``mamba``, ``mamba_pixel``) also takes the enhanced
    ``levels`` (each of ``pixel_dim`` channels) and, for ``mamba``, the box head's output size ``instance_dim`` and
    its number of box stages ``instance_stages``.
    """
    check_memory_config(cfg)
    m = cfg.MODEL.MEMORY
    geometry = dict(cell_size=m.CELL_SIZE, up_axis=m.UP_AXIS, max_depth=m.MAX_DEPTH, max_cells=m.MAX_CELLS,
                    on_full=m.ON_FULL, evict_fraction=m.EVICT_FRACTION)
    if m.FEATURE_DIM > 0:
        if feature_dim is not None and feature_dim != m.FEATURE_DIM:
            raise ValueError(
                f"MODEL.MEMORY.FEATURE_DIM={m.FEATURE_DIM} but the box predictor's object embeddings have "
                f"{feature_dim} channels; set FEATURE_DIM to 0 (automatic) or {feature_dim}"
            )
        feature_dim = m.FEATURE_DIM
    if m.TYPE in MAMBA_TYPES:
        if not levels:
            raise ValueError(f"MODEL.MEMORY.TYPE={m.TYPE!r} needs the enhanced levels")
        b = m.MAMBA
        return MambaMemory({name: pixel_dim for name in levels},
                           instance_dim=int(instance_dim) if m.TYPE == "mamba" else 0,
                           instance_stages=int(instance_stages), heads=b.HEADS, capacity=b.CAPACITY,
                           read_keys=b.READ_KEYS, pixels_per_box=b.PIXELS_PER_BOX, write_score=b.WRITE_SCORE,
                           top_proposals=b.TOP_PROPOSALS, seed=b.SEED)
    if m.TYPE == "implicit_pixel":
        return ImplicitPixelMemory(pixel_dim=pixel_dim, hidden_dim=m.PIXEL_HIDDEN_DIM, **geometry)
    objects = dict(score_thresh=m.SCORE_THRESH, depth_tolerance=m.BOX_DEPTH_TOLERANCE, box_write=m.BOX_WRITE,
                   box_write_max_mib=m.BOX_WRITE_MAX_MIB, **geometry)
    if m.TYPE == "explicit_object":
        if class_embeddings is None:
            raise ValueError(
                "MODEL.MEMORY.TYPE='explicit_object' needs class text embeddings: use a zero-shot box predictor "
                "(MODEL.ROI_HEADS.NAME ZeroShotROIHeads / ZeroShotCascadeROIHeads with "
                "MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH, or Detic's heads with MODEL.ROI_BOX_HEAD.USE_ZEROSHOT_CLS True)"
            )
        return ExplicitObjectMemory(class_embeddings, occupancy_thresh=m.OCCUPANCY_THRESH, **objects)
    if feature_dim is None:
        raise ValueError("MODEL.MEMORY.FEATURE_DIM must be > 0 when the object embedding size is unknown")
    return ImplicitObjectMemory(feature_dim=feature_dim, normalize_features=m.NORMALIZE_OBJECT_FEATURES, **objects)
