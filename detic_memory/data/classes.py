"""Class vocabulary of the embodied benchmark and its CLIP text embeddings.

Category ids in every dataset JSON of this project are ``1..15`` in :data:`PAPER_15_CLASSES` order (the 15
Matterport3D classes of the paper's experiments).  The real CLIP text embeddings ship with the project in
``datasets/metadata/`` (``classes.json`` + ``mp3d_clip.npy``, see :mod:`detic_memory.paths`).  ``mp3d_clip.npy``
has 20 rows in ``classes.json -> rows_of_npy_files`` order, so metadata carries ``embedding_rows``: for each thing
class, the row of that file holding its embedding.
"""
import json
from typing import Dict, List

from ..paths import metadata_file

__all__ = [
    "PAPER_15_CLASSES",
    "load_class_info",
    "embedding_metadata",
]

# The paper's 15 evaluation classes, in category-id order (id = index + 1).
PAPER_15_CLASSES: List[str] = [
    "bed", "towel", "fireplace", "picture", "cabinet", "toilet", "curtain", "table", "sofa", "cushion",
    "bathtub", "chair", "chest_of_drawers", "sink", "tv_monitor",
]


def load_class_info() -> Dict:
    """Parsed ``datasets/metadata/classes.json``: the rows of the Matterport3D embedding files, the paper's 15
    classes, their synonyms and the Replica mapping."""
    path = metadata_file("classes.json")
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e


def embedding_metadata(thing_classes: List[str]) -> Dict:
    """Metadata entries telling the model which text embeddings to use for ``thing_classes``.

    Returns ``embedding_file`` (absolute path of ``mp3d_clip.npy``), ``embedding_rows`` (row of the file for each
    class, in class order), ``synonym_embedding_file`` and ``synonym_classes`` when every class is one of the
    file's rows; otherwise an empty dict (the model must then make its own embeddings for the vocabulary).
    """
    info = load_class_info()
    rows = info["rows_of_npy_files"]
    if not all(c in rows for c in thing_classes):
        return {}
    return {
        "embedding_file": metadata_file("mp3d_clip.npy"),
        "embedding_rows": [rows.index(c) for c in thing_classes],
        "synonym_embedding_file": metadata_file("mp3d_clip_synonyms.npy"),
        "synonym_classes": [info["synonym_rows"][rows.index(c)] for c in thing_classes],
    }
