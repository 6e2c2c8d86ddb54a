"""detic_memory: embodied object detection with an implicit object memory, as a Detectron2 plugin.

Importing this package makes a python-only detectron2 usable (see :mod:`detic_memory.compat`)
and registers the plugin's components in Detectron2's registries.
"""
from . import compat

compat.install_detectron2_stand_in()
compat.install_centernet_fix()

__version__ = "0.1.0"
