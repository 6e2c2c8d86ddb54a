"""Evaluation of embodied test walks: AP50, overall, per class and per stage of the memory's life.

AP50 here is COCO's box AP at IoU 0.5 exactly as pycocotools' ``COCOeval`` computes it (``iouType="bbox"``,
area range "all", at most 100 detections per image and class, 101-point interpolated precision, detections
matched only to crowd ground truth ignored), averaged over the classes that have ground truth in the evaluated
images, in percent.  A class without such ground truth has no AP50 (nan; null in results.json).

Evaluated images are the processed (frame, pass) pairs: under the ``scene_x2`` protocol a frame seen in both
passes is two evaluated images with the same ground truth.

Stage rule: a frame's episode number is ``stream_step + 1``, the 1-based count of the episodes its memory has
walked including the frame's own (51-100 in the second pass of a 50-episode scene under ``scene_x2``; always 1
under the ``episode`` protocol).  A stage ``(first, last)`` (default :data:`DEFAULT_STAGES`: 1-10, 11-25, 26-50,
51-100) is scored on exactly the images whose episode number is in ``[first, last]``; a stage without images
has no AP50, and episodes after the last stage count only towards the overall AP50.
"""
from detectron2.data import MetadataCatalog

from .embodied_ap50 import (
    DEFAULT_STAGES,
    EVALUATOR_TYPE,
    EmbodiedAP50Evaluator,
    evaluate_ap50,
    format_ap50_table,
    normalize_stages,
    write_results_json,
)

__all__ = [
    "DEFAULT_STAGES",
    "EVALUATOR_TYPE",
    "EmbodiedAP50Evaluator",
    "build_embodied_evaluator",
    "evaluate_ap50",
    "format_ap50_table",
    "normalize_stages",
    "write_results_json",
]


def build_embodied_evaluator(cfg, dataset_name: str, output_folder=None) -> EmbodiedAP50Evaluator:
    """The evaluator of ``dataset_name`` per its metadata's ``evaluator_type`` (only "embodied_ap50").

    Stages come from ``cfg.TEST.AP50_STAGES`` (a list of ``[first, last]``), the protocol from
    ``cfg.TEST.MEMORY_PROTOCOL``; results.json goes to ``output_folder``, by default ``cfg.OUTPUT_DIR``.
    """
    evaluator_type = MetadataCatalog.get(dataset_name).get("evaluator_type")
    if evaluator_type != EVALUATOR_TYPE:
        raise NotImplementedError(f"no evaluator for evaluator_type {evaluator_type!r} of dataset {dataset_name!r}; "
                                  f"detic_memory evaluates only {EVALUATOR_TYPE!r} datasets")
    return EmbodiedAP50Evaluator(
        dataset_name,
        output_dir=output_folder if output_folder is not None else cfg.OUTPUT_DIR,
        stages=cfg.TEST.AP50_STAGES,
        protocol=cfg.TEST.MEMORY_PROTOCOL,
    )
