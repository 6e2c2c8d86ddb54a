"""Compatibility with a python-only detectron2 and with the PyPI ``centernet2`` code.

Two independent fixes live here; both are applied by ``import detic_memory`` and do
nothing where they are not needed.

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
"""
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import sys
import types

from . import detectron2_stand_in
from .detectron2_stand_in import MissingCompiledOpError

__all__ = [
    "MissingCompiledOpError",
    "compiled_detectron2_available",
    "install_detectron2_stand_in",
    "install_centernet_fix",
    "CENTERNET_PATCHED_MODULE",
]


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
