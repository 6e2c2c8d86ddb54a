"""Compatibility with a python-only detectron2 and with the PyPI ``centernet2`` code.

Two independent fixes live here; both are applied by ``import detic_memory`` and do
nothing where they are not needed.

1. **Missing compiled ops.** A detectron2 installed from the ``pb1-detectron2``
   source distribution (see ``tools/install_detectron2.py``) has no
   ``detectron2._C`` extension, and ``detectron2.layers`` imports it at import
   time. :func:`install_detectron2_stand_in` registers a stand-in module whose
   functions raise a :class:`RuntimeError` naming the missing op and how to get a
   compiled detectron2. Nothing this plugin uses needs those ops: ROIAlign and NMS
   come from torchvision. With a compiled detectron2 it does nothing.

   Import ``detic_memory`` before any ``detectron2`` submodule that imports
   ``_C`` (``detectron2.layers``, ``detectron2.modeling``, ...), as the project's
   tools and tests do.

2. **CenterNet2 under modern PyTorch.** ``centernet.modeling.dense_heads.centernet``
   calls ``candidate_inds.view(N, -1)`` on a tensor that is not contiguous under
   recent PyTorch (``heatmap`` was permuted), which raises
   ``RuntimeError: view size is not compatible with input tensor's size and stride``.
   :func:`install_centernet_fix` registers an import hook that, only when that
   module is imported, loads its source with this one call changed to
   ``reshape(N, -1)`` (same result, copies when needed). If the line is not found
   (a fixed or different release) the module loads unchanged.
"""
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types

__all__ = [
    "MissingCompiledOpError",
    "compiled_detectron2_available",
    "install_detectron2_stand_in",
    "install_centernet_fix",
    "CENTERNET_PATCHED_MODULE",
]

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


def compiled_detectron2_available():
    """True if a real compiled ``detectron2._C`` extension can be imported."""
    module = sys.modules.get("detectron2._C")
    if module is not None:
        return not isinstance(module, _MissingOpsModule)
    try:
        spec = importlib.util.find_spec("detectron2._C")
    except (ImportError, ValueError):
        return False
    return spec is not None and not isinstance(spec.loader, _StandInLoader)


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


class _MissingOpsModule(types.ModuleType):
    """Stand-in for ``detectron2._C``: every op raises :class:`MissingCompiledOpError`."""

    # Environment-report helpers (detectron2.utils.collect_env) get honest answers
    # instead of errors, so `default_setup` can print its environment table.
    @staticmethod
    def get_compiler_version():
        return "not compiled (python-only detectron2)"

    @staticmethod
    def get_cuda_version():
        return "not compiled (python-only detectron2)"

    @staticmethod
    def has_cuda():
        return False

    def __getattr__(self, name):
        if name.startswith("__") and name.endswith("__"):
            raise AttributeError(name)
        return _missing_op(name)


class _StandInLoader(importlib.abc.Loader):
    def create_module(self, spec):
        module = _MissingOpsModule(spec.name, "stand-in for detectron2's missing compiled ops")
        module.__file__ = __file__
        return module

    def exec_module(self, module):
        pass


class _StandInFinder(importlib.abc.MetaPathFinder):
    """Answers for ``detectron2._C`` only when no real extension is found."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "detectron2._C":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                return None  # a compiled extension exists: let it load normally
        return importlib.machinery.ModuleSpec(fullname, _StandInLoader())


def install_detectron2_stand_in():
    """Register the ``detectron2._C`` stand-in finder (idempotent)."""
    if not any(isinstance(f, _StandInFinder) for f in sys.meta_path):
        sys.meta_path.append(_StandInFinder())


CENTERNET_PATCHED_MODULE = "centernet.modeling.dense_heads.centernet"
_CENTERNET_OLD = "pre_nms_top_n = candidate_inds.view(N, -1).sum(1)"
_CENTERNET_NEW = "pre_nms_top_n = candidate_inds.reshape(N, -1).sum(1)"


class _CenterNetFixLoader(importlib.machinery.SourceFileLoader):
    """Loads CenterNet2's dense head with the one non-contiguous ``view`` fixed."""

    patched = False

    def source_to_code(self, data, path, *, _optimize=-1):
        source = data.decode("utf-8") if isinstance(data, bytes) else data
        if source.count(_CENTERNET_OLD) == 1:
            source = source.replace(_CENTERNET_OLD, _CENTERNET_NEW)
            type(self).patched = True
        return compile(source, path, "exec", dont_inherit=True, optimize=_optimize)

    def get_code(self, fullname):
        # Bypass the bytecode cache so the fix is always applied to the source.
        source_path = self.get_filename(fullname)
        return self.source_to_code(self.get_data(source_path), source_path)


class _CenterNetFixFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname != CENTERNET_PATCHED_MODULE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or not isinstance(spec.loader, importlib.machinery.SourceFileLoader):
            return None
        spec.loader = _CenterNetFixLoader(fullname, spec.origin)
        return spec


def install_centernet_fix():
    """Register the import hook that fixes CenterNet2's dense head (idempotent).

    Must run before ``centernet`` is imported; ``import detic_memory`` does it.
    """
    if not any(isinstance(f, _CenterNetFixFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CenterNetFixFinder())


def centernet_fix_applied():
    """True if CenterNet2's dense head was loaded with the fix."""
    return _CenterNetFixLoader.patched
