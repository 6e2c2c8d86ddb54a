"""detic_memory: embodied object detection with an implicit object memory, as a Detectron2 plugin.

Importing this package applies the changes it makes to other packages (all in :mod:`detic_memory.compat`: a
python-only detectron2 made usable, CenterNet2 fixed for current PyTorch, a warning when Detectron2's
``build_model`` ignores ``MODEL.MEMORY.ENABLED``, torch's meshgrid notice to those packages hidden) and registers the plugin's components in Detectron2's registries:

- ``META_ARCH_REGISTRY``: ``EmbodiedDetector`` (``MODEL.MEMORY.BASE_META_ARCHITECTURE`` made embodied);
- ``BACKBONE_REGISTRY``: ``MemoryBackbone``;
- ``ROI_HEADS_REGISTRY``: ``ZeroShotROIHeads`` and, with CenterNet2 installed, ``ZeroShotCascadeROIHeads``.
"""
import warnings

# Detectron2 0.6 decorates functions with torch.jit.script as it is imported, which current PyTorch answers with a
# FutureWarning a user cannot act on: not shown while the plugin imports it (warnings at run time still are)
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.* is deprecated", category=FutureWarning)
    from . import compat

    compat.install_detectron2_stand_in()
    compat.install_centernet_fix()
    compat.install_memory_flag_warning()

    from . import data  # noqa: E402  (registers the mapper and the builtin synthetic splits)
    from .config import add_detic_memory_config  # noqa: E402
    from .modeling import EmbodiedDetector, MemoryBackbone, MemoryStore, build_model  # noqa: E402
    from .runtime.predictor import EmbodiedPredictor  # noqa: E402

compat.install_meshgrid_notice_filter()  # outside the block above, which restores the filters it found

__version__ = "0.1.0"

__all__ = [
    "add_detic_memory_config",
    "build_model",
    "EmbodiedDetector",
    "MemoryBackbone",
    "MemoryStore",
    "EmbodiedPredictor",
]
