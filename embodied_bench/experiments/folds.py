"""Scene folds of a registered embodied dataset, for cross-fitting: fold k of n holds the scenes at positions
k, k + n, k + 2n, ... of the dataset's scene order (the order of their first frames), whole scenes with every
frame. Each fold, and the dataset without it, is registered as a dataset of its own with the source's metadata."""
from typing import List

from detectron2.data import DatasetCatalog, MetadataCatalog

__all__ = ["fold_dataset", "fold_scene_ids", "scene_order"]


def scene_order(dataset_dicts) -> List[str]:
    """The scene ids of ``dataset_dicts``, in the order of their first frames."""
    return list(dict.fromkeys(str(d["scene_id"]) for d in dataset_dicts))


def fold_scene_ids(dataset_dicts, fold: int, folds: int) -> List[str]:
    """The scene ids of fold ``fold`` of ``folds`` of ``dataset_dicts`` (in scene order)."""
    if not 0 <= fold < folds or folds < 2:
        raise ValueError(f"fold {fold} of {folds}: expected folds >= 2 and 0 <= fold < folds")
    order = scene_order(dataset_dicts)
    if len(order) < folds:
        raise ValueError(f"{len(order)} scenes cannot make {folds} folds with a scene each")
    return order[fold::folds]


def fold_dataset(name: str, fold: int, folds: int, without: bool = False) -> str:
    """Register and return the name of the dataset of fold ``fold`` of ``folds`` of the registered dataset
    ``name`` (``without``: every scene but that fold's)."""
    derived = f"{name}__{'without_' if without else ''}fold{fold}of{folds}"
    if derived in DatasetCatalog.list():  # registered again: ``name`` may name other data since
        DatasetCatalog.remove(derived)
        MetadataCatalog.remove(derived)
    source = DatasetCatalog.get(name)  # loads it: its metadata gets what the loader sets
    chosen = set(fold_scene_ids(source, fold, folds))

    def load(source_name=name, chosen=chosen, without=without):
        return [d for d in DatasetCatalog.get(source_name) if (str(d["scene_id"]) in chosen) != without]

    DatasetCatalog.register(derived, load)
    meta = {k: v for k, v in MetadataCatalog.get(name).as_dict().items() if k != "name"}
    MetadataCatalog.get(derived).set(**meta)
    return derived
