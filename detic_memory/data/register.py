"""Detectron2 registration of embodied datasets (``DatasetCatalog`` / ``MetadataCatalog``).

:func:`register_embodied_dataset` registers any dataset in the project's format;
:func:`register_all_embodied_synthetic` registers the synthetic splits under ``$DETIC_MEMORY_DATASETS``
(default ``datasets/``, like Detectron2's ``DETECTRON2_DATASETS``) as ``embodied_synthetic_<split>`` for
``datasets/synthetic/<split>/annotations.json`` (train, val, test, ood always; any other subfolder with an
``annotations.json`` too).  It runs when ``detic_memory.data`` is imported.
"""
import logging
import os
from typing import Any, Dict, List, Optional

from detectron2.data import DatasetCatalog, MetadataCatalog
from detectron2.structures import BoxMode

from ..evaluation.embodied_ap50 import EVALUATOR_TYPE
from .classes import PAPER_15_CLASSES, embedding_metadata
from .format import IMAGE_EXTRA_KEYS, load_json

__all__ = ["load_embodied_json", "register_embodied_dataset", "register_all_embodied_synthetic",
           "register_all_embodied_mp3d",
           "SYNTHETIC_SPLITS", "episode_sort_key"]

logger = logging.getLogger(__name__)
SYNTHETIC_SPLITS = ("train", "val", "test", "ood")


def episode_sort_key(episode_id):
    """Episodes sort numerically when their ids are integers (or integer strings), else by text."""
    if isinstance(episode_id, int):
        return (0, episode_id, "")
    s = str(episode_id)
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


def load_embodied_json(json_file: str, image_root: Optional[str] = None, dataset_name: Optional[str] = None,
                       thing_classes: Optional[List[str]] = None) -> List[Dict[str, Any]]:
    """Detectron2 dataset dicts of an embodied COCO JSON, ordered by scene, episode and frame.

    Each dict has Detectron2's ``file_name``, ``height``, ``width``, ``image_id``, ``annotations`` (boxes in
    ``XYWH_ABS``, ``category_id`` contiguous 0-based) plus ``depth_file_name``, ``depth_scale``, ``intrinsics``,
    ``pose``, ``scene_id``, ``episode_id``, ``frame_index``.  Paths become absolute (joined to ``image_root``,
    by default the JSON's folder).
    """
    data = load_json(json_file)
    image_root = image_root if image_root is not None else os.path.dirname(os.path.abspath(json_file))
    cats = sorted(data.get("categories", []), key=lambda c: c["id"])
    names = [c["name"] for c in cats]
    id_map = {c["id"]: i for i, c in enumerate(cats)}
    if thing_classes is not None and names and list(thing_classes) != names:
        raise ValueError(f"{json_file}: categories {names} differ from the registered thing_classes "
                         f"{list(thing_classes)}; pass metadata={{'thing_classes': [...]}} to register_embodied_dataset")
    if dataset_name is not None:
        meta = MetadataCatalog.get(dataset_name)
        if not hasattr(meta, "thing_dataset_id_to_contiguous_id"):
            meta.thing_dataset_id_to_contiguous_id = {c["id"]: i for i, c in enumerate(cats)}
    anns_by_image: Dict[int, List[Dict]] = {}
    for a in data.get("annotations", []):
        anns_by_image.setdefault(a["image_id"], []).append(a)

    def path(p):
        return p if os.path.isabs(p) else os.path.join(image_root, p)

    out = []
    for im in data["images"]:
        rec = {
            "file_name": path(im["file_name"]),
            "height": im["height"],
            "width": im["width"],
            "image_id": im["id"],
        }
        for k in IMAGE_EXTRA_KEYS:
            rec[k] = im.get(k)
        rec["depth_file_name"] = path(im["depth_file_name"])
        if rec["depth_scale"] is None:
            rec["depth_scale"] = 1000.0
        objs = []
        for a in anns_by_image.get(im["id"], []):
            obj = {"bbox": a["bbox"], "bbox_mode": BoxMode.XYWH_ABS, "category_id": id_map[a["category_id"]],
                   "iscrowd": a.get("iscrowd", 0)}
            if a.get("segmentation") is not None:
                obj["segmentation"] = a["segmentation"]
            if "instance_id" in a:
                obj["instance_id"] = a["instance_id"]
            objs.append(obj)
        rec["annotations"] = objs
        out.append(rec)
    out.sort(key=lambda r: (str(r["scene_id"]), episode_sort_key(r["episode_id"]), r["frame_index"]))
    return out


def register_embodied_dataset(name: str, json_file: str, image_root: Optional[str] = None,
                              metadata: Optional[Dict[str, Any]] = None) -> None:
    """Register an embodied dataset under ``name``.

    Metadata: ``thing_classes`` (default: the paper's 15 classes, category ids 1..15), ``embedding_file`` /
    ``embedding_rows`` (CLIP text embeddings of those classes: the rows of ``datasets/metadata/mp3d_clip.npy``, when
    every class is one of its rows), ``evaluator_type`` = ``"embodied_ap50"``, ``json_file``, ``image_root``.
    """
    metadata = dict(metadata or {})
    thing_classes = list(metadata.pop("thing_classes", PAPER_15_CLASSES))
    image_root = image_root if image_root is not None else os.path.dirname(json_file)
    DatasetCatalog.register(name, lambda: load_embodied_json(json_file, image_root, name, thing_classes))
    meta = {"thing_classes": thing_classes, "evaluator_type": EVALUATOR_TYPE, "json_file": json_file,
            "image_root": image_root}
    meta.update(embedding_metadata(thing_classes))
    meta.update(metadata)
    MetadataCatalog.get(name).set(**meta)


def _register_collection(collection: str, fixed_splits, root: Optional[str], metadata_of) -> List[str]:
    root = os.path.expanduser(root if root is not None else os.getenv("DETIC_MEMORY_DATASETS", "datasets"))
    base = os.path.join(root, collection)
    splits = list(fixed_splits)
    if os.path.isdir(base):
        splits += sorted(d for d in os.listdir(base)
                         if d not in splits and os.path.isfile(os.path.join(base, d, "annotations.json")))
    names = []
    for split in splits:
        name = f"embodied_{collection}_{split}"
        if name in DatasetCatalog.list():
            continue
        folder = os.path.join(base, split)
        register_embodied_dataset(name, os.path.join(folder, "annotations.json"), folder, metadata_of(split))
        names.append(name)
    return names


def register_all_embodied_synthetic(root: Optional[str] = None) -> List[str]:
    """Register ``embodied_synthetic_<split>`` for the synthetic splits under ``root``; returns the names."""
    return _register_collection("synthetic", SYNTHETIC_SPLITS, root,
                                lambda split: {"style": "B" if split == "ood" else "A"})


def register_all_embodied_mp3d(root: Optional[str] = None) -> List[str]:
    """Register ``embodied_mp3d_<split>`` (train, val, test and any other ``mp3d/<name>/annotations.json``
    under ``root``): the paper's Matterport3D data once converted by ``tools/convert_paper_hdf5.py``."""
    return _register_collection("mp3d", ("train", "val", "test"), root, lambda split: {})
