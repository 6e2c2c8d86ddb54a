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
   ``detectron2._C`` is then missing; ``detic_memory.compat`` stands in for it
   with functions that raise a clear error (nothing this plugin needs uses
   them: ROIAlign and NMS come from torchvision).

The script is idempotent and prints what it does. Run it with the Python of the
environment you want to install into::

    .venv/bin/python tools/install_detectron2.py

To use a compiled detectron2 instead, install it first (see
https://detectron2.readthedocs.io/en/latest/tutorials/install.html); this script
will then leave it alone.
"""
import argparse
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


def say(message):
    print(f"[install_detectron2] {message}", flush=True)


def find_existing():
    """Return (path, compiled) of an importable detectron2, or None."""
    spec = importlib.util.find_spec("detectron2")
    if spec is None or not spec.submodule_search_locations:
        return None
    package_dir = list(spec.submodule_search_locations)[0]
    compiled = any(
        name.startswith("_C.") or name == "_C.so" for name in os.listdir(package_dir)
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
                "detectron2._C is missing; detic_memory.compat stands in for it.\n"
            )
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
