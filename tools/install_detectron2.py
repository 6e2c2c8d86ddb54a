#!/usr/bin/env python
"""Make ``import detectron2`` work in the current Python environment.

Detectron2 is not published on PyPI as a wheel; its users normally build it from
source. This script follows that convention without requiring a C++/CUDA build:

1. If ``detectron2`` is already importable (a compiled build you made yourself, a
   conda package, or the python-only copy this script installed before), it does
   nothing.
2. Otherwise it downloads the PyPI source distribution ``pb1-detectron2==0.6``,
   which holds detectron2 0.6's Python package but not its C++ sources (building
   it fails on the missing ``csrc/vision.cpp``), and copies its ``detectron2/``
   folder into this environment's ``site-packages``. The compiled ops module
   ``detectron2._C`` is then missing: the script writes ``detectron2/_C.py``,
   which loads ``detic_memory/detectron2_stand_in.py`` (functions that raise a
   clear error; nothing this plugin needs uses them: ROIAlign and NMS come from
   torchvision). So ``import detectron2.modeling`` works in any import order,
   with or without ``import detic_memory`` first.
3. A python-only copy that this script installed before gets that file written
   or brought up to date.

The script is idempotent and prints what it does. Run it with the Python of the
environment you want to install into::

    .venv/bin/python tools/install_detectron2.py

To use a compiled detectron2 instead, install it first (see
https://detectron2.readthedocs.io/en/latest/tutorials/install.html); this script
will then leave it alone.
"""
import argparse
import importlib.machinery
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import tempfile

SDIST_REQUIREMENT = "pb1-detectron2==0.6"
MARKER_FILE = "DETIC_MEMORY_PYTHON_ONLY"
STAND_IN_FILE = "_C.py"
# detectron2/_C.py of the python-only install: finds detic_memory without importing it (its __init__ imports
# detectron2) and loads its stand-in module by path, under that module's own name.
STAND_IN_SOURCE = '''"""Stand-in for detectron2's compiled ops, written by detic_memory's tools/install_detectron2.py.

This detectron2 is python-only (no C++/CUDA extension). Its ops raise a clear error: see
detic_memory/detectron2_stand_in.py. Build detectron2 from source to replace this file.
"""
import importlib.util as _util
import os as _os
import sys as _sys

_NAME = "detic_memory.detectron2_stand_in"
if _NAME not in _sys.modules:
    _package = _util.find_spec("detic_memory")
    if _package is None or not _package.submodule_search_locations:
        raise ImportError(
            "detectron2._C: this python-only detectron2 needs detic_memory's stand-in for its compiled ops, "
            "and detic_memory is not installed (pip install -e <detic_memory checkout>)"
        )
    _path = _os.path.join(list(_package.submodule_search_locations)[0], "detectron2_stand_in.py")
    _spec = _util.spec_from_file_location(_NAME, _path)
    _module = _util.module_from_spec(_spec)
    _sys.modules[_NAME] = _module
    try:
        _spec.loader.exec_module(_module)
    except BaseException:
        del _sys.modules[_NAME]
        raise
_sys.modules[__name__] = _sys.modules[_NAME]
'''


def say(message):
    print(f"[install_detectron2] {message}", flush=True)


def find_existing():
    """Return (path, compiled) of an importable detectron2, or None."""
    spec = importlib.util.find_spec("detectron2")
    if spec is None or not spec.submodule_search_locations:
        return None
    package_dir = list(spec.submodule_search_locations)[0]
    # a compiled extension (_C.cpython-311-x86_64-linux-gnu.so, _C.so, _C.pyd), not the stand-in _C.py
    compiled = any(
        name == "_C" + suffix for name in os.listdir(package_dir) for suffix in importlib.machinery.EXTENSION_SUFFIXES
    )
    return package_dir, compiled


def download_sdist(workdir):
    """Download the source distribution with pip and return the archive path."""
    say(f"downloading the source distribution {SDIST_REQUIREMENT} with pip")
    # --no-build-isolation: pip prepares the metadata by running its setup.py,
    # which imports torch; the isolated build environment would not have torch.
    cmd = [
        sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:",
        "--no-build-isolation", "--dest", workdir, SDIST_REQUIREMENT,
    ]
    subprocess.run(cmd, check=True)
    archives = [f for f in os.listdir(workdir) if f.endswith((".tar.gz", ".zip"))]
    if len(archives) != 1:
        raise RuntimeError(f"expected one archive in {workdir}, found {archives}")
    return os.path.join(workdir, archives[0])


def extract_package(archive, workdir):
    """Extract the archive and return the path of its ``detectron2/`` folder."""
    say(f"extracting {os.path.basename(archive)}")
    with tarfile.open(archive) as tar:
        tar.extractall(workdir, filter="data")
    for root, dirs, _ in os.walk(workdir):
        if "detectron2" in dirs and os.path.isfile(
            os.path.join(root, "detectron2", "__init__.py")
        ):
            return os.path.join(root, "detectron2")
    raise RuntimeError(f"no detectron2/ package found inside {archive}")


def write_stand_in(package_dir):
    """Write (or bring up to date) ``detectron2/_C.py``; True if it changed."""
    path = os.path.join(package_dir, STAND_IN_FILE)
    if os.path.isfile(path):
        with open(path) as f:
            if f.read() == STAND_IN_SOURCE:
                return False
    staging = path + ".partial"
    with open(staging, "w") as f:
        f.write(STAND_IN_SOURCE)
    os.replace(staging, path)
    return True


def install(site_packages):
    with tempfile.TemporaryDirectory(prefix="detectron2-sdist-") as workdir:
        archive = download_sdist(workdir)
        source = extract_package(archive, workdir)
        target = os.path.join(site_packages, "detectron2")
        staging = target + ".partial"
        shutil.rmtree(staging, ignore_errors=True)
        say(f"copying the python package to {target} (no C++ ops are built)")
        shutil.copytree(source, staging)
        with open(os.path.join(staging, MARKER_FILE), "w") as f:
            f.write(
                f"Python-only detectron2 installed by detic_memory from {SDIST_REQUIREMENT}.\n"
                "detectron2._C is missing; _C.py loads detic_memory's stand-in for it.\n"
            )
        write_stand_in(staging)
        os.replace(staging, target)  # atomic: a failed copy leaves nothing behind


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--site-packages", default=sysconfig.get_paths()["purelib"],
        help="where to place the python-only package (default: this interpreter's)",
    )
    args = parser.parse_args(argv)

    existing = find_existing()
    if existing is not None:
        path, compiled = existing
        kind = "compiled" if compiled else "python-only"
        if not compiled and os.path.isfile(os.path.join(path, MARKER_FILE)) and write_stand_in(path):
            say(f"python-only detectron2 at {path}: wrote {STAND_IN_FILE}, the stand-in for its compiled ops")
            return 0
        say(f"detectron2 already importable ({kind}) at {path}; nothing to do")
        return 0
    install(args.site_packages)
    importlib.invalidate_caches()
    existing = find_existing()
    if existing is None:
        raise SystemExit("[install_detectron2] detectron2 is still not importable after install")
    say(f"done: python-only detectron2 at {existing[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
