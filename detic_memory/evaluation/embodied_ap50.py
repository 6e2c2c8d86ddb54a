"""AP50 of embodied test walks: COCO's box AP at IoU 0.5, overall, per class and per stage of the memory's life.

:func:`evaluate_ap50` is the metric on plain lists (no catalogs); :class:`EmbodiedAP50Evaluator` is the Detectron2
``DatasetEvaluator`` that collects a test walk's predictions and calls it; :func:`format_ap50_table` renders a
result as text; :func:`write_results_json` merges a result into ``results.json``.

The numbers are pycocotools' ``COCOeval`` (``iouType="bbox"``) precision at IoU 0.5, area range "all", at most
100 detections per image and class, 101-point interpolation, crowd ground truth ignored, averaged over the
classes that have (non-crowd) ground truth in the evaluated images; in percent.
"""
import contextlib
import io
import itertools
import json
import logging
import math
import os
from collections import OrderedDict
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
from detectron2.data import DatasetCatalog, MetadataCatalog
from detectron2.evaluation import DatasetEvaluator
from detectron2.structures import BoxMode
from detectron2.utils import comm
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from tabulate import tabulate

from ..config import DEFAULT_STAGES
from ..io import atomic_write, file_lock

__all__ = ["DEFAULT_STAGES", "EVALUATOR_TYPE", "normalize_stages", "evaluate_ap50", "format_ap50_table", "write_results_json",
           "EmbodiedAP50Evaluator"]

logger = logging.getLogger(__name__)

# The datasets' metadata ``evaluator_type`` that this evaluator scores (detic_memory.data.register sets it).
EVALUATOR_TYPE = "embodied_ap50"

Stage = Tuple[int, int]


def normalize_stages(stages: Iterable[Sequence[int]]) -> Tuple[Stage, ...]:
    """``stages`` (pairs ``[first, last]`` of episode numbers, e.g. from a config's list of lists) as a tuple of
    int pairs; raises ``ValueError`` on a malformed, empty-range or repeated stage."""
    out = []
    for stage in stages:
        if len(stage) != 2 or any(int(x) != x for x in stage):
            raise ValueError(f"an AP50 stage must be a pair of integers [first, last], got {stage!r}")
        first, last = int(stage[0]), int(stage[1])
        if not 1 <= first <= last:
            raise ValueError(f"an AP50 stage needs 1 <= first <= last (episode numbers are 1-based), got {stage!r}")
        if (first, last) in out:
            raise ValueError(f"AP50 stage {stage!r} is given twice")
        out.append((first, last))
    return tuple(out)


def _stage_label(stage: Stage) -> str:
    return f"{stage[0]}-{stage[1]}"


def _check_inputs(images: List[Dict], detections: List[Dict], num_classes: int) -> None:
    ids = set()
    for im in images:
        if im["eval_id"] in ids:
            raise ValueError(f"eval_id {im['eval_id']!r} is used by two images")
        ids.add(im["eval_id"])
        for a in im["annotations"]:
            if not 0 <= a["category_id"] < num_classes:
                raise ValueError(f"image {im['eval_id']!r}: ground-truth category_id {a['category_id']!r} is not "
                                 f"in [0, {num_classes})")
    for d in detections:
        if d["eval_id"] not in ids:
            raise ValueError(f"a detection refers to eval_id {d['eval_id']!r}, which is not among the images")
        if not 0 <= d["category_id"] < num_classes:
            raise ValueError(f"detection category_id {d['category_id']!r} is not in [0, {num_classes})")


def _coco_ap50(images: List[Dict], detections: List[Dict], num_classes: int) -> Tuple[float, List[float]]:
    """(AP50 over classes with ground truth, AP50 of each class or nan), in percent, by pycocotools."""
    categories = [{"id": k + 1, "name": str(k)} for k in range(num_classes)]  # COCO ids: contiguous + 1
    coco_images = [{"id": im["eval_id"], "height": im["height"], "width": im["width"]} for im in images]
    gt_anns = []
    for im in images:
        for a in im["annotations"]:
            x, y, w, h = (float(v) for v in a["bbox"])
            gt_anns.append({"id": len(gt_anns) + 1, "image_id": im["eval_id"], "category_id": a["category_id"] + 1,
                            "bbox": [x, y, w, h], "area": w * h, "iscrowd": int(a.get("iscrowd", 0))})
    # The detections' COCO object is built the way COCO.loadRes builds it (ids from 1, area = w * h, not crowd);
    # loadRes itself cannot take an empty list.
    dt_anns = []
    for d in detections:
        x, y, w, h = (float(v) for v in d["bbox"])
        dt_anns.append({"id": len(dt_anns) + 1, "image_id": d["eval_id"], "category_id": d["category_id"] + 1,
                        "bbox": [x, y, w, h], "area": w * h, "score": float(d["score"]), "iscrowd": 0})
    with contextlib.redirect_stdout(io.StringIO()):
        gt, dt = COCO(), COCO()
        gt.dataset = {"images": coco_images, "categories": categories, "annotations": gt_anns}
        dt.dataset = {"images": coco_images, "categories": categories, "annotations": dt_anns}
        gt.createIndex()
        dt.createIndex()
        ev = COCOeval(gt, dt, iouType="bbox")
        # Only the cell read below is computed: COCOeval evaluates each (IoU threshold, area range, maxDets)
        # independently, so this equals that cell of a run with the default parameters.
        p = ev.params
        p.iouThrs = np.array([0.5])
        p.areaRng = [p.areaRng[p.areaRngLbl.index("all")]]
        p.areaRngLbl = ["all"]
        p.maxDets = [100]
        ev.evaluate()
        ev.accumulate()
    t = int(np.flatnonzero(np.isclose(ev.params.iouThrs, 0.5))[0])
    m = list(ev.params.maxDets).index(100)
    precision = ev.eval["precision"][t, :, :, 0, m]  # recall thresholds x classes; -1 where a class has no GT
    valid = precision > -1
    overall = 100.0 * float(np.mean(precision[valid])) if valid.any() else math.nan
    per_class = [100.0 * float(np.mean(precision[valid[:, k], k])) if valid[:, k].any() else math.nan
                 for k in range(num_classes)]
    return overall, per_class


def evaluate_ap50(images: Sequence[Dict[str, Any]], detections: Sequence[Dict[str, Any]],
                  class_names: Sequence[str], stages: Iterable[Sequence[int]] = DEFAULT_STAGES) -> Dict[str, Any]:
    """AP50 (percent) of ``detections`` on ``images``: overall, per class and per stage.

    Args:
        images: one dict per evaluated image: ``eval_id`` (unique int), ``height``, ``width``, ``annotations``
            (dicts with ``bbox`` [x, y, w, h] absolute, ``category_id`` contiguous 0-based, ``iscrowd`` 0/1) and
            ``episode_number`` (1-based count of the episodes the memory has walked, this frame's included).
        detections: dicts with ``eval_id``, ``bbox`` [x, y, w, h] absolute, ``score``, ``category_id``.
        class_names: the names of category ids 0, 1, ...
        stages: inclusive ranges ``(first, last)`` of episode numbers; a stage's AP50 uses only its images.

    Returns:
        ``{"AP50": float, "per_class": {name: float}, "per_stage": {"first-last": float}, "num_images": int,
        "num_detections": int}``; nan where there is nothing to average (no ground truth of a class, a stage
        without images or ground truth).
    """
    images, detections, class_names = list(images), list(detections), list(class_names)
    stages = normalize_stages(stages)
    _check_inputs(images, detections, len(class_names))
    overall, per_class = _coco_ap50(images, detections, len(class_names))
    per_stage = {}
    for first, last in stages:
        ids = {im["eval_id"] for im in images if first <= im["episode_number"] <= last}
        per_stage[_stage_label((first, last))] = math.nan if not ids else _coco_ap50(
            [im for im in images if im["eval_id"] in ids], [d for d in detections if d["eval_id"] in ids],
            len(class_names))[0]
    return {"AP50": overall, "per_class": dict(zip(class_names, per_class)), "per_stage": per_stage,
            "num_images": len(images), "num_detections": len(detections)}


def _value(ap: Optional[float]) -> Optional[float]:
    """``None`` for a missing AP50 (nan, or ``None`` as results.json stores nan)."""
    return None if ap is None or math.isnan(ap) else float(ap)


def format_ap50_table(result: Dict[str, Any]) -> str:
    """A readable text table of a result of :func:`evaluate_ap50` (or an entry of results.json); "-" marks
    a missing AP50."""
    overall = _value(result["AP50"])
    head = (f"AP50 = {'-' if overall is None else f'{overall:.2f}'} over {result['num_images']} images, "
            f"{result['num_detections']} detections")
    if result.get("protocol"):
        head += f" (memory protocol {result['protocol']})"
    parts = [head]
    for title, column in (("class", "per_class"), ("episodes", "per_stage")):
        if result[column]:
            parts.append(tabulate([(key, _value(ap)) for key, ap in result[column].items()], headers=[title, "AP50"],
                                  tablefmt="pipe", floatfmt=".2f", missingval="-"))
    return "\n\n".join(parts)


def _nan_to_none(value):
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def write_results_json(path: str, dataset_name: str, result: Dict[str, Any], protocol: Optional[str] = None) -> None:
    """Set ``dataset_name``'s entry of the JSON object in ``path`` to ``result`` plus ``protocol`` (nan as null).

    Entries of other datasets are kept; the file is replaced atomically, and the read-modify-write holds a lock
    (``results.json.lock``), so processes writing the same file at once lose no entry.  An existing file that is not
    a JSON object raises ``ValueError`` naming it and is left as it is (results are never silently dropped).
    """
    with file_lock(path):
        _merge_results_json(path, dataset_name, result, protocol)


def _merge_results_json(path: str, dataset_name: str, result: Dict[str, Any], protocol: Optional[str]) -> None:
    data: Dict[str, Any] = {}
    if os.path.exists(path):
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"{path} exists but is not valid JSON ({e}); move or delete it") from e
        if not isinstance(data, dict):
            raise ValueError(f"{path} exists but is not a JSON object of dataset entries; move or delete it")
    data[dataset_name] = _nan_to_none(dict(result, protocol=protocol))
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    atomic_write(path, lambda f: f.write(text.encode("utf-8")))


class EmbodiedAP50Evaluator(DatasetEvaluator):
    """AP50 of a test walk over an embodied dataset, overall, per class and per stage (:func:`evaluate_ap50`).

    One evaluated image per processed (``image_id``, ``pass_index``): under the ``scene_x2`` protocol a frame
    seen in both passes counts twice, with the same ground truth.  Its episode number is ``stream_step + 1``.
    Only processed images are evaluated.

    Args:
        dataset_name: a dataset registered in ``DatasetCatalog`` (ground truth) and ``MetadataCatalog``
            (``thing_classes``).
        output_dir: if set, the result is merged into ``<output_dir>/results.json`` (:func:`write_results_json`).
        stages: inclusive ranges of episode numbers (:data:`~detic_memory.config.DEFAULT_STAGES`).
        protocol: the memory protocol of the walk, recorded in results.json.
        distributed: gather predictions from all workers; the main process evaluates, the others return ``{}``.
    """

    def __init__(self, dataset_name: str, output_dir: Optional[str] = None,
                 stages: Iterable[Sequence[int]] = DEFAULT_STAGES, protocol: Optional[str] = None,
                 distributed: bool = True):
        if dataset_name not in DatasetCatalog.list():
            raise KeyError(f"dataset {dataset_name!r} is not registered in DatasetCatalog")
        class_names = MetadataCatalog.get(dataset_name).get("thing_classes")
        if class_names is None:
            raise ValueError(f"dataset {dataset_name!r} has no thing_classes in MetadataCatalog")
        self._dataset_name = dataset_name
        self._class_names = list(class_names)
        self._output_dir = output_dir
        self._stages = normalize_stages(stages)
        self._protocol = protocol
        self._distributed = distributed
        self._gt: "OrderedDict[Any, Dict]" = OrderedDict()
        for d in DatasetCatalog.get(dataset_name):
            if d["image_id"] in self._gt:
                raise ValueError(f"dataset {dataset_name!r} has two images with image_id {d['image_id']!r}")
            anns = [{"bbox": BoxMode.convert(list(a["bbox"]), a["bbox_mode"], BoxMode.XYWH_ABS),
                     "category_id": a["category_id"], "iscrowd": a.get("iscrowd", 0)}
                    for a in d.get("annotations", [])]
            self._gt[d["image_id"]] = {"height": d["height"], "width": d["width"], "annotations": anns}
        self._records: List[Dict] = []

    def reset(self):
        self._records = []

    def process(self, inputs, outputs):
        for inp, out in zip(inputs, outputs):
            image_id = inp["image_id"]
            if image_id not in self._gt:
                raise KeyError(f"image_id {image_id!r} is not in dataset {self._dataset_name!r}")
            instances = out["instances"].to("cpu")
            boxes = BoxMode.convert(instances.pred_boxes.tensor.numpy(), BoxMode.XYXY_ABS, BoxMode.XYWH_ABS)
            self._records.append({
                "image_id": image_id,
                "pass_index": int(inp.get("pass_index", 0)),
                "episode_number": int(inp.get("stream_step", 0)) + 1,
                "boxes": boxes.tolist(),
                "scores": instances.scores.tolist(),
                "classes": instances.pred_classes.tolist(),
            })

    def evaluate(self):
        if self._distributed:
            comm.synchronize()
            records = list(itertools.chain(*comm.gather(self._records, dst=0)))
            if not comm.is_main_process():
                return {}
        else:
            records = list(self._records)
        if not records:
            logger.warning("EmbodiedAP50Evaluator on %s: no predictions were processed", self._dataset_name)
            return {}
        # A fixed image order (dataset order, then pass) makes COCOeval's tie-breaking of equal scores
        # independent of the workers' order.
        position = {image_id: i for i, image_id in enumerate(self._gt)}
        records.sort(key=lambda r: (position[r["image_id"]], r["pass_index"]))
        images, detections = [], []
        for eval_id, r in enumerate(records, start=1):
            if images and (images[-1]["image_id"], images[-1]["pass_index"]) == (r["image_id"], r["pass_index"]):
                raise ValueError(f"image_id {r['image_id']!r} (pass {r['pass_index']}) was processed twice")
            images.append(dict(self._gt[r["image_id"]], eval_id=eval_id, image_id=r["image_id"],
                               pass_index=r["pass_index"], episode_number=r["episode_number"]))
            detections.extend({"eval_id": eval_id, "bbox": b, "score": s, "category_id": c}
                              for b, s, c in zip(r["boxes"], r["scores"], r["classes"]))
        result = evaluate_ap50(images, detections, self._class_names, self._stages)
        logger.info("Embodied AP50 of %s:\n%s", self._dataset_name,
                    format_ap50_table(dict(result, protocol=self._protocol)))
        if self._output_dir:
            write_results_json(os.path.join(self._output_dir, "results.json"), self._dataset_name, result,
                               self._protocol)
        metrics = {"AP50": result["AP50"]}
        metrics.update((f"AP50-{name}", ap) for name, ap in result["per_class"].items())
        metrics.update((f"AP50-stage-{stage}", ap) for stage, ap in result["per_stage"].items())
        return OrderedDict(bbox=metrics)
