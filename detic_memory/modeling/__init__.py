"""Detectron2 components of detic_memory (registered on import): ``EmbodiedDetector`` (``META_ARCH_REGISTRY``),
``MemoryBackbone`` (``BACKBONE_REGISTRY``), the zero-shot ROI heads (``ROI_HEADS_REGISTRY``)."""
from .build import build_model
from .embodied_detector import (
                                EMBODIED_META_ARCHITECTURE,
                                EmbodiedDetector,
                                base_meta_architecture,
                                check_geometry,
                                embodied_class,
                                is_embodied_meta_architecture,
                                memory_enabled,
)
from .memory_backbone import MemoryBackbone, MemoryContext
from .memory_factory import build_memory
from .memory_store import MemoryStore
from .object_embeddings import compute_object_embeddings
from .roi_heads import *  # noqa: F401,F403  (registers the zero-shot ROI heads)
from .zero_shot import ZeroShotClassifier, ZeroShotFastRCNNOutputLayers, load_text_embeddings
