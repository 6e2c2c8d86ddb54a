"""Object embeddings z_o of final detections, whatever the ROI heads.

z_o is the embedding that the box predictor's zero-shot classifier compares with the class text embeddings (Eq. 3;
d2 = 512 for CLIP). The final boxes are pooled again from the (memory-enhanced) features through the *last* stage's
box head, and the box feature is projected into the text space:

- this project's :class:`~detic_memory.modeling.zero_shot.ZeroShotFastRCNNOutputLayers`: ``W x`` (its ``embed``;
  the classifier takes the cosine, so the length of z_o does not change a score);
- Detic's ``DeticFastRCNNOutputLayers`` with ``USE_ZEROSHOT_CLS`` (its ``cls_score`` is Detic's
  ``ZeroShotClassifier``: ``linear`` and the text embeddings ``zs_weight``, D x (C + 1)): ``W x`` L2-normalised, as
  Detic's classifier normalises it before the product with the (normalised) text embeddings (``NORM_WEIGHT``);
- a box predictor without a text space (a linear classifier, e.g. Faster R-CNN's): the box head's output feature
  (the classifier's input, 1024 for Faster R-CNN FPN; for C4 models' ``Res5ROIHeads``, res5's output averaged
  over the box, 2048). The explicit object memory needs a text space.

:func:`text_embeddings` gives the classifier's L2-normalised class embeddings z_l (C x D), for the explicit memory.
"""
from typing import Dict, List, Optional

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["last_box_stage", "object_embedding_dim", "text_embeddings", "compute_object_embeddings"]


def _is_res5_heads(roi_heads: nn.Module) -> bool:
    """Detectron2's ``Res5ROIHeads`` (C4 models) or a subclass: ROI pooling and res5 shared by boxes and masks."""
    return hasattr(roi_heads, "_shared_roi_transform") and hasattr(roi_heads, "res5")


def last_box_stage(roi_heads: nn.Module):
    """(box_head, box_predictor) of the last stage of standard or cascade ROI heads; box_head is None for
    ``Res5ROIHeads``, whose box feature is its shared ROI transform (pool + res5) averaged over space."""
    if _is_res5_heads(roi_heads):
        return None, roi_heads.box_predictor
    if not hasattr(roi_heads, "box_pooler") or not hasattr(roi_heads, "box_head"):
        raise TypeError(
            f"{type(roi_heads).__name__} has no box_pooler/box_head: embodied detection needs ROI box heads "
            "(StandardROIHeads, CascadeROIHeads, Res5ROIHeads or subclasses)"
        )
    box_head, box_predictor = roi_heads.box_head, roi_heads.box_predictor
    if isinstance(box_head, nn.ModuleList):  # cascade
        box_head, box_predictor = box_head[-1], box_predictor[-1]
    return box_head, box_predictor


def _detic_classifier(box_predictor: nn.Module) -> Optional[nn.Module]:
    """Detic's ``ZeroShotClassifier`` of a box predictor (duck-typed: ``linear`` and ``zs_weight``), or None."""
    classifier = getattr(box_predictor, "cls_score", None)
    if isinstance(getattr(classifier, "linear", None), nn.Linear) and torch.is_tensor(
        getattr(classifier, "zs_weight", None)
    ):
        return classifier
    return None


def object_embedding_dim(roi_heads: nn.Module) -> int:
    """d2: the size of the z_o of :func:`compute_object_embeddings`."""
    box_head, box_predictor = last_box_stage(roi_heads)
    if hasattr(box_predictor, "embed"):
        return int(box_predictor.embedding_dim)
    detic = _detic_classifier(box_predictor)
    if detic is not None:
        return int(detic.linear.out_features)
    if box_head is None:  # Res5ROIHeads: res5's output channels, the box predictor's input
        return int(box_predictor.cls_score.in_features)
    shape = box_head.output_shape
    return int(shape.channels * (shape.height or 1) * (shape.width or 1))


def text_embeddings(roi_heads: nn.Module) -> Optional[torch.Tensor]:
    """The last stage's L2-normalised class text embeddings z_l (C x D), or None for a classifier without them."""
    _, box_predictor = last_box_stage(roi_heads)
    classifier = getattr(box_predictor, "cls_score", None)
    if hasattr(classifier, "class_embeddings"):
        return classifier.class_embeddings
    detic = _detic_classifier(box_predictor)
    if detic is not None:
        return F.normalize(detic.zs_weight[:, :-1].t(), dim=1)  # without Detic's all-zero background column
    return None


def _embed(box_predictor: nn.Module, x: torch.Tensor) -> torch.Tensor:
    if hasattr(box_predictor, "embed"):
        return box_predictor.embed(x)
    x = torch.flatten(x, start_dim=1)
    detic = _detic_classifier(box_predictor)
    if detic is not None:
        z = detic.linear(x)
        return F.normalize(z, p=2, dim=1) if getattr(detic, "norm_weight", True) else z
    return x


def compute_object_embeddings(roi_heads: nn.Module, features: Dict[str, torch.Tensor], instances: List) -> List[torch.Tensor]:
    """One (N_i, d2) tensor per image for the ``pred_boxes`` of ``instances``."""
    box_head, box_predictor = last_box_stage(roi_heads)
    boxes = [inst.pred_boxes for inst in instances]
    if box_head is None:  # Res5ROIHeads: as its forward computes the box predictor's input
        box_features = roi_heads._shared_roi_transform([features[f] for f in roi_heads.in_features], boxes)
        box_features = box_features.mean(dim=[2, 3])
    else:
        box_features = box_head(roi_heads.box_pooler([features[f] for f in roi_heads.box_in_features], boxes))
    z = _embed(box_predictor, box_features)
    return list(z.split([len(inst) for inst in instances], dim=0))
