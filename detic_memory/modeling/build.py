"""``build_model(cfg)``: the config's own model, wrapped for embodied detection when memory is on."""
import logging
from typing import Optional

import torch
from detectron2.modeling import META_ARCH_REGISTRY
from detectron2.modeling import build_model as build_base_model

from ..config import check_memory_config, memory_weight
from ..memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory

__all__ = ["build_model", "build_memory"]

logger = logging.getLogger(__name__)


def build_memory(
    cfg,
    pixel_dim: int,
    feature_dim: Optional[int] = None,
    class_embeddings: Optional[torch.Tensor] = None,
):
    """The spatial memory of ``cfg.MODEL.MEMORY.TYPE``.

    ``pixel_dim`` is d1 (the enhanced levels' channels), ``feature_dim`` d2 (the object embeddings'
    size; ``MODEL.MEMORY.FEATURE_DIM`` when > 0), ``class_embeddings`` the classifier's text
    embeddings (needed by the explicit memory).
    """
    check_memory_config(cfg)
    m = cfg.MODEL.MEMORY
    geometry = dict(cell_size=m.CELL_SIZE, up_axis=m.UP_AXIS, max_depth=m.MAX_DEPTH, max_cells=m.MAX_CELLS)
    if m.FEATURE_DIM > 0:
        if feature_dim is not None and feature_dim != m.FEATURE_DIM:
            raise ValueError(
                f"MODEL.MEMORY.FEATURE_DIM={m.FEATURE_DIM} but the box predictor's object embeddings have "
                f"{feature_dim} channels; set FEATURE_DIM to 0 (automatic) or {feature_dim}"
            )
        feature_dim = m.FEATURE_DIM
    if m.TYPE == "implicit_pixel":
        return ImplicitPixelMemory(pixel_dim=pixel_dim, hidden_dim=m.PIXEL_HIDDEN_DIM, **geometry)
    objects = dict(score_thresh=m.SCORE_THRESH, depth_tolerance=m.BOX_DEPTH_TOLERANCE, **geometry)
    if m.TYPE == "explicit_object":
        if class_embeddings is None:
            raise ValueError(
                "MODEL.MEMORY.TYPE='explicit_object' needs class text embeddings: use a zero-shot box predictor "
                "(MODEL.ROI_HEADS.NAME ZeroShotROIHeads / ZeroShotCascadeROIHeads with "
                "MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH)"
            )
        return ExplicitObjectMemory(class_embeddings, occupancy_thresh=m.OCCUPANCY_THRESH, **objects)
    if feature_dim is None:
        raise ValueError("MODEL.MEMORY.FEATURE_DIM must be > 0 when the object embedding size is unknown")
    return ImplicitObjectMemory(feature_dim=feature_dim, **objects)


def build_model(cfg):
    """Build the model of ``cfg``.

    ``MODEL.MEMORY.ENABLED False``: exactly Detectron2's ``build_model(cfg)``.
    ``MODEL.MEMORY.ENABLED True``: the config's own meta-architecture, made embodied
    (:func:`~detic_memory.modeling.embodied_detector.make_embodied`): its backbone is wrapped
    by a :class:`MemoryBackbone` and its forward reads and writes the memory of each stream.
    """
    if "MEMORY" not in cfg.MODEL or not cfg.MODEL.MEMORY.ENABLED:
        return build_base_model(cfg)
    from .embodied_detector import embodied_class

    check_memory_config(cfg)
    meta_arch = META_ARCH_REGISTRY.get(cfg.MODEL.META_ARCHITECTURE)
    model = embodied_class(meta_arch)(cfg)
    model.setup_memory(cfg, weight=memory_weight(cfg))
    model.to(torch.device(cfg.MODEL.DEVICE))
    logger.info("Embodied model (memory %s, lambda=%s):\n%s", cfg.MODEL.MEMORY.TYPE, memory_weight(cfg), model)
    return model
