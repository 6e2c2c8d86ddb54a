"""Where the project's own data files live, and how relative paths in configs are found.

The text-embedding files the product needs ship with the project in ``datasets/metadata/`` (as Detic ships its
own): ``mp3d_clip.npy`` and ``mp3d_clip_synonyms.npy`` (the paper's Matterport3D classes and their synonyms),
``lvis_v1_clip_a+cname.npy``, ``coco_clip_a+cname.npy`` and ``classes.json``. ``$DETIC_MEMORY_METADATA`` points
at another copy of that folder.

Configs name such files relative to the project root (``datasets/metadata/mp3d_clip.npy``), as Detectron2 and
Detic configs do; :func:`resolve_project_path` finds them from the current directory first, then from the
project root, so the tools and the tests work from any folder.
"""
import os

__all__ = ["PROJECT_ROOT", "metadata_dir", "metadata_file", "resolve_project_path"]

# The checkout (or editable install) this package lives in: detic_memory/.. .
PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_METADATA_ENV = "DETIC_MEMORY_METADATA"


def metadata_dir() -> str:
    """The folder of the shipped text embeddings: ``$DETIC_MEMORY_METADATA`` or ``<project>/datasets/metadata``."""
    return os.path.abspath(os.path.expanduser(os.environ.get(_METADATA_ENV) or
                                              os.path.join(PROJECT_ROOT, "datasets", "metadata")))


def metadata_file(name: str) -> str:
    """The absolute path of ``name`` in :func:`metadata_dir`; a clear error when it is missing."""
    path = os.path.join(metadata_dir(), name)
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"{path} not found: detic_memory's text-embedding files live in datasets/metadata/ of the project "
            f"checkout; set ${_METADATA_ENV} to a copy of that folder"
        )
    return path


def resolve_project_path(path: str) -> str:
    """``path`` as given when it exists (absolute, or relative to the current directory); otherwise, for a relative
    path, the same path under the project root when that exists; otherwise ``path`` unchanged (the caller reports
    the missing file)."""
    path = os.path.expanduser(path)
    if os.path.isabs(path) or os.path.exists(path):
        return path
    candidate = os.path.join(PROJECT_ROOT, path)
    return candidate if os.path.exists(candidate) else path
