"""Object embeddings z_o of final detections, whatever the ROI heads.

z_o is the embedding that the box predictor's zero-shot classifier compares with the class text embeddings (Eq. 3;
d2 = 512 for CLIP). Two ways to get the box feature it is projected from (``MODEL.MEMORY.OBJECT_EMBEDDING``):

- ``"scored"`` (default; :class:`ScoredBoxFeatures`): the feature the *last* stage's classifier scored for the
  proposal the detection came from -- the last box predictor's input, kept from the forward pass. A final box is its
  proposal regressed by that stage, so it is matched to the proposal whose regressed (and clipped) box equals it; no
  second ROI pass. A detection that matches no proposal (ROI heads that change boxes after the last stage) is pooled
  again as below.
- ``"final_box"``: the final boxes are pooled again from the (memory-enhanced) features through the last stage's box
  head (an extra ROI pass; the experiments of ``docs/results`` were measured with it).

The box feature is projected into the text space:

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
from detectron2.structures import Boxes, Instances
from torch import nn

from ..memory.devices import device_type

__all__ = ["last_box_stage", "object_embedding_dim", "box_feature_dim", "text_embeddings",
           "compute_object_embeddings", "ScoredBoxFeatures", "pool_again", "pool_without_host_reads",
           "POOL_WITHOUT_HOST_READS_ON"]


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
    return box_feature_dim(roi_heads)  # no text space: z_o is the box feature itself


def box_feature_dim(roi_heads: nn.Module) -> int:
    """The size of the box feature x that z_o is projected from (the last box predictor's input, flattened): the
    box head's output width, or for ``Res5ROIHeads`` res5's output channels; for a box predictor without a text
    space, ``object_embedding_dim`` itself."""
    box_head, _ = last_box_stage(roi_heads)
    if box_head is None:  # Res5ROIHeads: res5's output channels, averaged over space
        return int(roi_heads.res5[-1].out_channels)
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


def _pool(roi_heads: nn.Module, features: Dict[str, torch.Tensor], boxes: List[Boxes]) -> torch.Tensor:
    """The box features x of ``boxes`` pooled again through the last stage's box head (its box predictor's input)."""
    box_head, _ = last_box_stage(roi_heads)
    if box_head is None:  # Res5ROIHeads: as its forward computes the box predictor's input
        box_features = roi_heads._shared_roi_transform([features[f] for f in roi_heads.in_features], boxes)
        return box_features.mean(dim=[2, 3])
    return box_head(pool_again(roi_heads.box_pooler, [features[f] for f in roi_heads.box_in_features], boxes))


#: device types whose box pooling goes without host reads (:func:`pool_again`); the others call the pooler, which
#: on CPU costs less (it samples each box's level only, and a host read costs nothing there)
POOL_WITHOUT_HOST_READS_ON = {"cuda"}


def pool_again(pooler: nn.Module, x: List[torch.Tensor], box_lists: List[Boxes]) -> torch.Tensor:
    """``pooler(x, box_lists)``, by :func:`pool_without_host_reads` on the devices of
    :data:`POOL_WITHOUT_HOST_READS_ON` (a GPU; a benchmark may pool as on another device type:
    :func:`~detic_memory.memory.devices.runs_as_on`): the same values either way."""
    if x and device_type(x[0].device) in POOL_WITHOUT_HOST_READS_ON:
        return pool_without_host_reads(pooler, x, box_lists)
    return pooler(x, box_lists)


def pool_without_host_reads(pooler: nn.Module, x: List[torch.Tensor], box_lists: List[Boxes]) -> torch.Tensor:
    """What Detectron2's ``ROIPooler`` ``pooler`` returns for ``box_lists`` (one ``Boxes`` per image of the
    feature maps ``x``), bit for bit, without its host reads. The pooler selects each level's boxes by a ``nonzero``
    and numbers the boxes' images by a ``repeat_interleave`` of their counts, each a device-to-host copy on a GPU.
    Here every box is pooled at every level, and each box keeps its own level's result: a box's pooled feature
    depends on no other box in the call. The image numbers come from the counts the host knows. The price is each
    level's ROIAlign over all the boxes: on a GPU small against the host reads, on CPU about twice the pooler's time
    (:func:`pool_again` calls the pooler there). A pooler with hooks (MAMBA's, which record what it pools) is called
    as it is."""
    if pooler._forward_pre_hooks or pooler._forward_hooks or not box_lists:
        return pooler(x, box_lists)
    if len(pooler.level_poolers) != len(x) or len(box_lists) != x[0].shape[0]:
        return pooler(x, box_lists)  # the pooler's own errors
    boxes = torch.cat([b.tensor for b in box_lists])
    numbers = [torch.full((len(b), 1), float(i), dtype=boxes.dtype, device=boxes.device)
               for i, b in enumerate(box_lists)]
    rois = torch.cat([torch.cat(numbers), boxes], dim=1)  # (N, 5): image, x0, y0, x1, y1
    if len(pooler.level_poolers) == 1:
        return pooler.level_poolers[0](x[0], rois)
    from detectron2.modeling.poolers import assign_boxes_to_levels

    level = assign_boxes_to_levels(box_lists, pooler.min_level, pooler.max_level, pooler.canonical_box_size,
                                   pooler.canonical_level)
    pooled = torch.stack([level_pooler(x_l, rois) for level_pooler, x_l in zip(pooler.level_poolers, x)])
    return pooled[level, torch.arange(rois.shape[0], device=rois.device)]


class ScoredBoxFeatures:
    """Keeps, from each inference pass of ``roi_heads``, what the last box stage scored: the boxes its pooler was
    given (the stage's proposals), its box predictor's input features and predictions. Hooks only; training passes
    are not recorded. :meth:`take` hands the record over once."""

    def __init__(self, roi_heads: nn.Module):
        _, box_predictor = last_box_stage(roi_heads)
        pooler = getattr(roi_heads, "box_pooler", None) or getattr(roi_heads, "pooler", None)
        if pooler is None:
            raise TypeError(f"{type(roi_heads).__name__} has no box_pooler or pooler")
        self._proposal_boxes = None
        self._record = None
        pooler.register_forward_pre_hook(self._on_pool)
        box_predictor.register_forward_hook(self._on_predict)

    def _on_pool(self, module, args):
        if not module.training:
            self._proposal_boxes = args[1]

    def _on_predict(self, module, args, output):
        if not module.training and self._proposal_boxes is not None:
            self._record = (list(self._proposal_boxes), args[0], output)

    def take(self):
        record, self._record, self._proposal_boxes = self._record, None, None
        return record


def _clip(boxes: torch.Tensor, image_size) -> torch.Tensor:
    """(M, 4) XYXY boxes clipped to an image of ``image_size`` (h, w), as ``fast_rcnn_inference`` clips the boxes
    it keeps (``Boxes.clip``'s arithmetic, without its check that every box is finite: a host read on a GPU; a box
    that is not finite matches no detection)."""
    h, w = image_size
    return torch.stack([boxes[:, 0].clamp(min=0, max=w), boxes[:, 1].clamp(min=0, max=h),
                        boxes[:, 2].clamp(min=0, max=w), boxes[:, 3].clamp(min=0, max=h)], dim=-1)


def _proposal_of_each_detection(box_predictor: nn.Module, record, instances: List) -> Optional[torch.Tensor]:
    """For every final detection (all images, in order), the row of the recorded features of the proposal whose
    regressed and clipped box is the detection's box (for a class-specific regression, its class's box), or -1."""
    proposal_boxes, _, predictions = record
    if len(proposal_boxes) != len(instances):
        return None
    kept = getattr(box_predictor, "last_predicted_boxes", None)  # the ROI heads' own decoding of these predictions
    if kept is not None and kept[0] is predictions:
        regressed = kept[1]
    else:
        proposals = [Instances(inst.image_size, proposal_boxes=b) for inst, b in zip(instances, proposal_boxes)]
        regressed = box_predictor.predict_boxes(predictions, proposals)
    rows, offset = [], 0
    for inst, boxes in zip(instances, regressed):
        n_props, n_classes = boxes.shape[0], boxes.shape[1] // 4
        clipped = _clip(boxes.reshape(-1, 4), inst.image_size).view(n_props, n_classes, 4)
        final = inst.pred_boxes.tensor
        if n_classes == 1:
            same = (final[:, None, :] == clipped[None, :, 0, :]).all(dim=2)  # (N, R)
        else:
            same = (final[None] == clipped[:, inst.pred_classes.clamp(max=n_classes - 1)]).all(dim=2).t()
        found = same.any(dim=1)
        if n_props == 0:  # an image without proposals has no detection to match (argmax over nothing is an error)
            rows.append(torch.full_like(found, -1, dtype=torch.int64))
            continue
        rows.append(torch.where(found, same.to(torch.uint8).argmax(dim=1) + offset, torch.full_like(found, -1,
                                                                                               dtype=torch.int64)))
        offset += n_props
    return torch.cat(rows) if rows else None


def _image_features(features: Dict[str, torch.Tensor], i: int, n_images: int) -> Dict[str, torch.Tensor]:
    return features if n_images == 1 else {name: f[i:i + 1] for name, f in features.items()}


def compute_object_embeddings(roi_heads: nn.Module, features: Dict[str, torch.Tensor], instances: List,
                              scored=None, with_box_features: bool = False):
    """One (N_i, d2) tensor per image for the ``pred_boxes`` of ``instances``.

    ``scored``: a :meth:`ScoredBoxFeatures.take` record of the pass that produced ``instances``: z_o are then the
    scored features of their proposals (detections without a proposal are pooled again); ``None``: every box is
    pooled again. ``with_box_features``: return ``(z_o, x)``, with x the box features z_o are projected from, one
    (N_i, :func:`box_feature_dim`) tensor per image (flattened).

    Each image's detections are pooled and projected on their own: a CPU matrix product with several threads (MKL)
    may sum a row in another order for another number of rows, and an image of a batch must get the z_o it gets
    alone (``EmbodiedPredictor.batch``)."""
    _, box_predictor = last_box_stage(roi_heads)
    counts = [len(inst) for inst in instances]
    n_images = len(instances)
    rows = _proposal_of_each_detection(box_predictor, scored, instances) if scored is not None else None
    if rows is None:
        xs = [_pool(roi_heads, _image_features(features, i, n_images), [inst.pred_boxes])
              for i, inst in enumerate(instances)]
        zs = [_embed(box_predictor, x) for x in xs]
    else:
        found = rows >= 0
        every_found = bool(found.all())  # the one host read: whether any detection must be pooled again
        xs = list(scored[1].index_select(0, rows.clamp(min=0)).split(counts, dim=0))
        zs = [_embed(box_predictor, x) for x in xs]
        if not every_found:
            for i, (inst, f) in enumerate(zip(instances, found.split(counts))):
                if bool(f.all()):
                    continue
                pooled = _pool(roi_heads, _image_features(features, i, n_images), [inst[~f].pred_boxes])
                zs[i] = zs[i].clone()
                zs[i][~f] = _embed(box_predictor, pooled).to(zs[i].dtype)
                if with_box_features:
                    xs[i] = xs[i].clone()
                    xs[i][~f] = pooled.to(xs[i].dtype)
    if not with_box_features:
        return zs
    return zs, [torch.flatten(x, start_dim=1) for x in xs]
