"""Class vocabulary of the embodied benchmark and where its CLIP text embeddings live.

Category ids in every dataset JSON of this project are ``1..15`` in :data:`PAPER_15_CLASSES` order (the 15
Matterport3D classes of the paper's experiments).  The real CLIP text embeddings are read from the shared data
folder (``classes.json`` + ``mp3d_clip.npy``); they are never copied into the repository.  ``mp3d_clip.npy`` has
20 rows in ``classes.json -> rows_of_npy_files`` order, so metadata carries ``embedding_rows``: for each thing
class, the row of that file holding its embedding.
"""
import json
import os
from typing import Dict, List, Optional

__all__ = [
    "PAPER_15_CLASSES",
    "find_clip_dir",
    "load_class_info",
    "embedding_metadata",
]

# The paper's 15 evaluation classes, in category-id order (id = index + 1).
PAPER_15_CLASSES: List[str] = [
    "bed", "towel", "fireplace", "picture", "cabinet", "toilet", "curtain", "table", "sofa", "cushion",
    "bathtub", "chair", "chest_of_drawers", "sink", "tv_monitor",
]

_CLIP_ENV = "DETIC_MEMORY_CLIP_DIR"


def find_clip_dir() -> Optional[str]:
    """The folder holding ``classes.json`` and the CLIP ``.npy`` files, or None.

    Looks at ``$DETIC_MEMORY_CLIP_DIR``, then ``shared/data/clip`` inside and beside the repository root.
    """
    cands = []
    if os.environ.get(_CLIP_ENV):
        cands.append(os.environ[_CLIP_ENV])
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    cands += [os.path.join(repo, "shared", "data", "clip"), os.path.join(os.path.dirname(repo), "shared", "data", "clip")]
    for c in cands:
        if os.path.isfile(os.path.join(c, "classes.json")):
            return os.path.abspath(c)
    return None


def load_class_info(clip_dir: Optional[str] = None) -> Optional[Dict]:
    """Parsed ``classes.json`` (or None when the shared data folder is absent)."""
    clip_dir = clip_dir or find_clip_dir()
    if clip_dir is None:
        return None
    with open(os.path.join(clip_dir, "classes.json")) as f:
        return json.load(f)


def embedding_metadata(thing_classes: List[str], clip_dir: Optional[str] = None) -> Dict:
    """Metadata entries telling the model which text embeddings to use for ``thing_classes``.

    Returns ``embedding_file`` (absolute path of ``mp3d_clip.npy``), ``synonym_embedding_file``, and
    ``embedding_rows`` (row of the file for each class, in class order) when every class is one of the file's
    rows; otherwise an empty dict (the model must then make its own embeddings for the vocabulary).
    """
    clip_dir = clip_dir or find_clip_dir()
    info = load_class_info(clip_dir)
    if info is None:
        return {}
    rows = info.get("rows_of_npy_files", [])
    if not all(c in rows for c in thing_classes):
        return {}
    out = {
        "embedding_file": os.path.join(clip_dir, "mp3d_clip.npy"),
        "embedding_rows": [rows.index(c) for c in thing_classes],
    }
    syn = os.path.join(clip_dir, "mp3d_clip_synonyms.npy")
    if os.path.isfile(syn):
        out["synonym_embedding_file"] = syn
        syn_rows = info.get("synonym_rows")
        if syn_rows:
            out["synonym_classes"] = [syn_rows[rows.index(c)] for c in thing_classes]
    return out
