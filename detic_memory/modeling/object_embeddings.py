"""Object embeddings z_o of final detections, whatever the ROI heads.

The final boxes are pooled again from the (memory-enhanced) features through the *last* stage's box
head; the result is projected into the classifier's embedding space when the predictor has one (the
zero-shot predictor's ``embed``: the space of the text embeddings, d2 = 512 for CLIP) and is the box
head's output feature otherwise (the input of a linear classifier, e.g. 1024 for Faster R-CNN).
"""
from typing import Dict, List

import torch
from torch import nn

__all__ = ["last_box_stage", "object_embedding_dim", "compute_object_embeddings"]


def last_box_stage(roi_heads: nn.Module):
    """(box_head, box_predictor) of the last stage of standard or cascade ROI heads."""
    if not hasattr(roi_heads, "box_pooler") or not hasattr(roi_heads, "box_head"):
        raise TypeError(
            f"{type(roi_heads).__name__} has no box_pooler/box_head: embodied detection needs ROI box heads "
            "(StandardROIHeads, CascadeROIHeads or subclasses)"
        )
    box_head, box_predictor = roi_heads.box_head, roi_heads.box_predictor
    if isinstance(box_head, nn.ModuleList):  # cascade
        box_head, box_predictor = box_head[-1], box_predictor[-1]
    return box_head, box_predictor


def object_embedding_dim(roi_heads: nn.Module) -> int:
    box_head, box_predictor = last_box_stage(roi_heads)
    if hasattr(box_predictor, "embed"):
        return int(box_predictor.embedding_dim)
    shape = box_head.output_shape
    return int(shape.channels * (shape.height or 1) * (shape.width or 1))


def compute_object_embeddings(roi_heads: nn.Module, features: Dict[str, torch.Tensor], instances: List) -> List[torch.Tensor]:
    """One (N_i, d2) tensor per image for the ``pred_boxes`` of ``instances``."""
    box_head, box_predictor = last_box_stage(roi_heads)
    pooled = roi_heads.box_pooler(
        [features[f] for f in roi_heads.box_in_features], [inst.pred_boxes for inst in instances]
    )
    x = box_head(pooled)
    z = box_predictor.embed(x) if hasattr(box_predictor, "embed") else torch.flatten(x, start_dim=1)
    return list(z.split([len(inst) for inst in instances], dim=0))
