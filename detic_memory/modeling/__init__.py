"""Detectron2 components of detic_memory (registered on import)."""
from .build import build_memory, build_model
from .embodied_detector import EmbodiedDetectorMixin, check_geometry, embodied_class
from .memory_backbone import MemoryBackbone, MemoryContext
from .memory_store import MemoryStore
from .object_embeddings import compute_object_embeddings
from .roi_heads import *  # noqa: F401,F403  (registers the zero-shot ROI heads)
from .zero_shot import ZeroShotClassifier, ZeroShotFastRCNNOutputLayers, load_text_embeddings
