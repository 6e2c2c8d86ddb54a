"""Stand-in for ``detectron2._C``, the compiled ops a python-only detectron2 lacks.

A detectron2 installed from the ``pb1-detectron2`` source distribution (``tools/install_detectron2.py``) has no
compiled extension, and ``detectron2.layers`` imports ``detectron2._C`` at import time. This module takes its place:
every op raises :class:`MissingCompiledOpError` (a ``RuntimeError``) naming the op, what it is for and how to get a
compiled detectron2; the environment-report helpers of ``detectron2.utils.collect_env`` get honest answers. Nothing
this plugin uses needs the ops (ROIAlign and NMS come from torchvision).

It is found in two ways, so that the import order never matters:

- ``tools/install_detectron2.py`` writes ``detectron2/_C.py`` into the python-only package; that file loads this
  module by its file path, under this module's own name, whenever anything imports ``detectron2._C``, with or
  without ``import detic_memory`` (so the error class is one class, whichever route loaded it);
- ``import detic_memory`` registers a finder (:func:`detic_memory.compat.install_detectron2_stand_in`) for a
  python-only detectron2 installed some other way.

Standard library only, and loadable by file path without importing the ``detic_memory`` package (whose
``__init__`` imports detectron2 itself).
"""
__all__ = ["MissingCompiledOpError", "IS_DETIC_MEMORY_STAND_IN"]

# Marks the module that stands in for detectron2._C (compat.compiled_detectron2_available looks for it).
IS_DETIC_MEMORY_STAND_IN = True

# What each compiled op of detectron2._C is for, to make the error message useful.
_OP_PURPOSE = {
    "deform_conv_forward": "deformable convolution (DeformConv)",
    "deform_conv_backward_input": "deformable convolution (DeformConv)",
    "deform_conv_backward_filter": "deformable convolution (DeformConv)",
    "modulated_deform_conv_forward": "modulated deformable convolution (ModulatedDeformConv)",
    "modulated_deform_conv_backward": "modulated deformable convolution (ModulatedDeformConv)",
    "box_iou_rotated": "IoU of rotated boxes",
    "roi_align_rotated_forward": "ROIAlignRotated",
    "roi_align_rotated_backward": "ROIAlignRotated",
    "InstanceAnnotation": "the fast C++ COCO evaluation (COCOeval_opt)",
    "COCOevalEvaluateImages": "the fast C++ COCO evaluation (COCOeval_opt)",
    "COCOevalAccumulate": "the fast C++ COCO evaluation (COCOeval_opt)",
}

_HOW_TO_FIX = (
    "This detectron2 is the python-only build installed by detic_memory "
    "(tools/install_detectron2.py), which has no compiled ops. Build detectron2 from "
    "source to use it (https://detectron2.readthedocs.io/en/latest/tutorials/install.html), "
    "or avoid the op: e.g. use_fast_impl=False for COCOEvaluator, no deformable "
    "convolutions, no rotated boxes."
)


class MissingCompiledOpError(RuntimeError):
    """Raised when code calls a compiled detectron2 op that this install lacks."""


def _missing_op(name):
    purpose = _OP_PURPOSE.get(name, "a compiled detectron2 op")

    def raise_missing(*args, **kwargs):
        raise MissingCompiledOpError(
            f"detectron2._C.{name} is not available: {purpose} needs detectron2's "
            f"compiled C++/CUDA extension. {_HOW_TO_FIX}"
        )

    raise_missing.__name__ = name
    raise_missing.__qualname__ = name
    return raise_missing


def __getattr__(name):  # PEP 562: every other attribute is a missing op
    if name.startswith("__") and name.endswith("__"):
        raise AttributeError(name)
    return _missing_op(name)


# detectron2.utils.collect_env asks these, so that `default_setup` can print its environment table.
def get_compiler_version():
    return "not compiled (python-only detectron2)"


def get_cuda_version():
    return "not compiled (python-only detectron2)"


def has_cuda():
    return False

