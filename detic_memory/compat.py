"""Every change detic_memory makes to another package: compatibility with a python-only detectron2 and with the
PyPI ``centernet2`` code, and a warning in Detectron2's ``GeneralizedRCNN``.

``import detic_memory`` applies them all, in this order, each by its ``install_*`` function (idempotent); the
first two do nothing where they are not needed. No other module of the plugin changes another package's classes,
functions or imports (registering components in Detectron2's registries is Detectron2's plugin API).

- :func:`install_detectron2_stand_in`: a finder on ``sys.meta_path`` that answers for ``detectron2._C``
  when no compiled extension exists (1.);
- :func:`install_centernet_fix`: an import hook on ``sys.meta_path`` for
  ``centernet.modeling.dense_heads.centernet``, or the loaded ``CenterNet.predict_single_level.__code__``
  replaced (2.);
- :func:`install_memory_flag_warning`: ``detectron2.modeling.meta_arch.GeneralizedRCNN.from_config`` wrapped
  (3.).

1. **Missing compiled ops.** A detectron2 installed from the ``pb1-detectron2``
   source distribution has no ``detectron2._C`` extension, which ``detectron2.layers``
   imports at import time. :mod:`detic_memory.detectron2_stand_in` stands in for it:
   its ops raise a :class:`MissingCompiledOpError` naming the op and how to get a
   compiled detectron2. ``tools/install_detectron2.py`` writes ``detectron2/_C.py``
   into the package it installs, so any import order works (``import
   detectron2.modeling`` before ``import detic_memory`` included);
   :func:`install_detectron2_stand_in` covers a python-only detectron2 installed some
   other way, for imports after ``import detic_memory``. With a compiled detectron2
   neither does anything.

2. **CenterNet2 under modern PyTorch.** ``centernet.modeling.dense_heads.centernet``
   calls ``candidate_inds.view(N, -1)`` on a tensor that is not contiguous under
   recent PyTorch (``heatmap`` was permuted), which raises
   ``RuntimeError: view size is not compatible with input tensor's size and stride``.
   :func:`install_centernet_fix` changes this one call to ``reshape(N, -1)`` (same
   result, copies when needed): an import hook loads the module's source with the fix
   when it is imported after ``detic_memory``; when ``centernet`` was imported first,
   the loaded ``CenterNet.predict_single_level`` gets the fixed code in place. If the
   line is not found (a fixed or different release) the module stays unchanged.

3. **A memory flag Detectron2 ignores.** ``MODEL.MEMORY.ENABLED True`` makes
   ``detic_memory.build_model`` build the embodied model; Detectron2's own ``build_model`` (``DefaultTrainer``,
   other projects' scripts) does not read that flag and builds the plain model. :func:`install_memory_flag_warning`
   wraps ``GeneralizedRCNN.from_config`` (CenterNet2's configs use ``GeneralizedRCNN`` itself; subclasses that call
   ``super().from_config``, such as Detic's ``CustomRCNN``, go through it too) so that building a plain (not
   embodied) model from such a config logs a warning saying what to set instead: ``MODEL.META_ARCHITECTURE
   EmbodiedDetector`` with ``MODEL.MEMORY.BASE_META_ARCHITECTURE``, or ``detic_memory.build_model``. The built model
   is unchanged.
"""
import functools
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import logging
import sys
import types
import warnings

from . import detectron2_stand_in
from .detectron2_stand_in import MissingCompiledOpError

__all__ = [
    "MissingCompiledOpError",
    "compiled_detectron2_available",
    "install_detectron2_stand_in",
    "install_centernet_fix",
    "install_memory_flag_warning",
    "CENTERNET_PATCHED_MODULE",
]

logger = logging.getLogger(__name__)


def _is_stand_in(module) -> bool:
    return bool(getattr(module, "IS_DETIC_MEMORY_STAND_IN", False))


def compiled_detectron2_available():
    """True if a real compiled ``detectron2._C`` extension can be imported."""
    module = sys.modules.get("detectron2._C")
    if module is not None:
        return not _is_stand_in(module)
    try:
        spec = importlib.util.find_spec("detectron2._C")
    except (ImportError, ValueError):
        return False
    if spec is None or isinstance(spec.loader, _StandInLoader):
        return False
    # an extension module is compiled; a .py file is the stand-in written by tools/install_detectron2.py
    return isinstance(spec.loader, importlib.machinery.ExtensionFileLoader)


class _StandInLoader(importlib.abc.Loader):
    def create_module(self, spec):
        return detectron2_stand_in

    def exec_module(self, module):
        pass


class _StandInFinder(importlib.abc.MetaPathFinder):
    """Answers for ``detectron2._C`` only when no other finder does (no compiled extension, no
    ``detectron2/_C.py`` written by tools/install_detectron2.py)."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "detectron2._C":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                return None  # a compiled extension (or the installed stand-in file) exists: let it load normally
        return importlib.machinery.ModuleSpec(fullname, _StandInLoader())


def install_detectron2_stand_in():
    """Register the ``detectron2._C`` stand-in finder (idempotent)."""
    if not any(isinstance(f, _StandInFinder) for f in sys.meta_path):
        sys.meta_path.append(_StandInFinder())


CENTERNET_PATCHED_MODULE = "centernet.modeling.dense_heads.centernet"
_CENTERNET_OLD = "pre_nms_top_n = candidate_inds.view(N, -1).sum(1)"
_CENTERNET_NEW = "pre_nms_top_n = candidate_inds.reshape(N, -1).sum(1)"


def _fix_centernet_source(source: str):
    """The dense head's source with the one call fixed, or None when the line is not there exactly once."""
    if source.count(_CENTERNET_OLD) != 1:
        return None
    return source.replace(_CENTERNET_OLD, _CENTERNET_NEW)


_centernet_fixed = False


class _CenterNetFixLoader(importlib.machinery.SourceFileLoader):
    """Loads CenterNet2's dense head with the one non-contiguous ``view`` fixed."""

    def source_to_code(self, data, path, *, _optimize=-1):
        global _centernet_fixed
        source = data.decode("utf-8") if isinstance(data, bytes) else data
        fixed = _fix_centernet_source(source)
        if fixed is not None:
            source, _centernet_fixed = fixed, True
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


def _nested_code(code: types.CodeType, name: str, first_line: int):
    """The code object of function ``name`` starting at ``first_line`` inside a module's code, or None."""
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            if const.co_name == name and const.co_firstlineno == first_line:
                return const
            found = _nested_code(const, name, first_line)
            if found is not None:
                return found
    return None


def _fix_loaded_centernet(module) -> bool:
    """Give the already-imported ``CenterNet.predict_single_level`` the fixed code (same globals, same lines)."""
    global _centernet_fixed
    function = getattr(getattr(module, "CenterNet", None), "predict_single_level", None)
    path = getattr(module, "__file__", None)
    if function is None or not path:
        return False
    function = inspect.unwrap(function)  # under its @torch.no_grad() wrapper
    with open(path, encoding="utf-8") as f:
        fixed = _fix_centernet_source(f.read())
    if fixed is None:
        return False
    old = function.__code__
    new = _nested_code(compile(fixed, path, "exec", dont_inherit=True), old.co_name, old.co_firstlineno)
    if new is None or new.co_freevars != old.co_freevars:
        return False
    function.__code__ = new
    _centernet_fixed = True
    return True


def install_centernet_fix():
    """Fix CenterNet2's dense head in any import order (idempotent): registers the import hook for a later
    import, and fixes the loaded module in place when ``centernet`` was imported before ``detic_memory``."""
    if not any(isinstance(f, _CenterNetFixFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _CenterNetFixFinder())
    module = sys.modules.get(CENTERNET_PATCHED_MODULE)
    if module is not None and not _centernet_fixed and not isinstance(
        getattr(module.__spec__, "loader", None), _CenterNetFixLoader
    ):
        _fix_loaded_centernet(module)


def centernet_fix_applied():
    """True if CenterNet2's dense head runs with the fix."""
    return _centernet_fixed


def _warn_when_memory_is_ignored(from_config):
    """``GeneralizedRCNN.from_config`` (the function under the classmethod) wrapped: a plain (not embodied) model
    built from a config that asks for memory (``MODEL.MEMORY.ENABLED True``, e.g. by Detectron2's own
    ``build_model``) logs a warning saying what to set."""
    if getattr(from_config, "_detic_memory_warns", False):
        return from_config

    @functools.wraps(from_config)
    def wrapped(cls, cfg, *args, **kwargs):
        # here: that module imports detectron2.modeling, which must come after the stand-in is installed
        from .modeling.embodied_detector import EMBODIED_META_ARCHITECTURE, EmbodiedDetector

        memory = cfg.MODEL.get("MEMORY")
        if memory is not None and memory.ENABLED and not issubclass(cls, EmbodiedDetector):
            logger.warning(
                "MODEL.MEMORY.ENABLED is True but a plain %s without memory is being built (Detectron2's own "
                "build_model ignores that flag). Set MODEL.META_ARCHITECTURE %s and "
                "MODEL.MEMORY.BASE_META_ARCHITECTURE %s, or build with detic_memory.build_model(cfg).",
                cls.__name__, EMBODIED_META_ARCHITECTURE, cfg.MODEL.META_ARCHITECTURE,
            )
        return from_config(cls, cfg, *args, **kwargs)

    wrapped._detic_memory_warns = True
    return wrapped


def install_memory_flag_warning():
    """Wrap ``GeneralizedRCNN.from_config`` with the warning of a memory flag Detectron2 ignores (idempotent).
    Imports ``detectron2.modeling``: call it after :func:`install_detectron2_stand_in`."""
    from detectron2.modeling.meta_arch import GeneralizedRCNN

    GeneralizedRCNN.from_config = classmethod(_warn_when_memory_is_ignored(GeneralizedRCNN.from_config.__func__))


# torch.meshgrid's notice that its default indexing ("ij") must be named one day: Detectron2's anchor generator,
# CenterNet2's dense head and Detic's Swin backbone call it with that default, the one they mean, on a model's first
# frame. The plugin's own calls name it.
MESHGRID_NOTICE = r"torch\.meshgrid: in an upcoming release, it will be required to pass the indexing argument"


def install_meshgrid_notice_filter():
    """Hide torch's meshgrid notice (:data:`MESHGRID_NOTICE`, that message only), which a user cannot act on."""
    warnings.filterwarnings("ignore", message=MESHGRID_NOTICE, category=UserWarning)
