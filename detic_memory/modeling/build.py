"""``build_model(cfg)``: the config's own model, made embodied when memory is on."""
import logging

import torch
from detectron2.modeling import build_model as build_base_model

from ..config import memory_enabled, memory_weight
from .embodied_detector import EmbodiedDetector

__all__ = ["build_model"]

logger = logging.getLogger(__name__)


def build_model(cfg):
    """Build the model of ``cfg``.

    Memory off (:func:`~detic_memory.config.memory_enabled`): exactly Detectron2's ``build_model(cfg)``.
    Memory on (``MODEL.MEMORY.ENABLED True``, or ``MODEL.META_ARCHITECTURE EmbodiedDetector``): the config's base
    meta-architecture made embodied (:class:`~detic_memory.modeling.embodied_detector.EmbodiedDetector`): its
    backbone is wrapped by a :class:`MemoryBackbone` and its forward reads and writes the memory of each stream.
    Both ways of asking for memory build the same model.
    """
    if not memory_enabled(cfg):
        return build_base_model(cfg)
    model = EmbodiedDetector(cfg)
    model.to(torch.device(cfg.MODEL.DEVICE))
    logger.info("Embodied model (memory %s, lambda=%s):\n%s", cfg.MODEL.MEMORY.TYPE, memory_weight(cfg), model)
    return model
