"""``build_model(cfg)``: the config's own model, made embodied when memory is on."""
import logging
from typing import Optional

import torch
from detectron2.modeling import META_ARCH_REGISTRY
from detectron2.modeling import build_model as build_base_model

from ..config import memory_weight
from .embodied_detector import EmbodiedDetector, is_embodied_meta_architecture, memory_enabled

__all__ = ["build_model"]

logger = logging.getLogger(__name__)


def build_model(cfg, embodied: Optional[type] = None):
    """Build the model of ``cfg``.

    Memory off (:func:`~detic_memory.modeling.embodied_detector.memory_enabled`): exactly Detectron2's ``build_model(cfg)``.
    Memory on (``MODEL.META_ARCHITECTURE EmbodiedDetector``, or the tools' shorthand ``MODEL.MEMORY.ENABLED True``):
    the config's base meta-architecture made embodied
    (:class:`~detic_memory.modeling.embodied_detector.EmbodiedDetector`): its backbone is wrapped by a
    :class:`MemoryBackbone` and its forward reads and writes the memory of each stream. Both ways of asking for
    memory build the same model. ``embodied``: the embodied class to build (a registered subclass of
    EmbodiedDetector); default: the one ``MODEL.META_ARCHITECTURE`` names, else EmbodiedDetector.
    """
    if not memory_enabled(cfg):
        return build_base_model(cfg)
    if embodied is None:
        name = cfg.MODEL.META_ARCHITECTURE
        embodied = META_ARCH_REGISTRY.get(name) if is_embodied_meta_architecture(name) else EmbodiedDetector
    model = embodied(cfg)
    model.to(torch.device(cfg.MODEL.DEVICE))
    logger.info("Embodied model (memory %s, lambda=%s):\n%s", cfg.MODEL.MEMORY.TYPE, memory_weight(cfg), model)
    return model
