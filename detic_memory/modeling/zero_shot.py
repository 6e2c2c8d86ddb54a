"""DETIC-style zero-shot box predictor: classes are text embeddings, scores are cosine similarities.

Use it where Detic itself is not installed: the ROI heads in :mod:`detic_memory.modeling.roi_heads`
build it when ``MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH`` names a ``.npy`` file of class text
embeddings (C x D, one row per class, e.g. CLIP embeddings of "a <class name>").

Classification (Eq. 2-3 of the paper): the box feature is projected to the embedding space,
``z_o = W x`` (D = 512 for CLIP); the logit of class c is ``T * cos(z_o, z_l[c])`` with the
L2-normalised text embedding ``z_l`` and temperature ``T`` (50, as DETIC). A last, all-zero
"background" column keeps Detectron2's (K + 1) layout; its logit is always 0. Probabilities are
``sigmoid(logit)`` per class (trained with a sigmoid cross-entropy, as DETIC); with CenterNet2's
``MULT_PROPOSAL_SCORE`` the ROI heads then report ``sqrt(sigmoid(.) * objectness)`` (Eq. 3).

Changing the vocabulary at test time is pointing the config at another ``.npy`` file (and
``MODEL.ROI_HEADS.NUM_CLASSES`` at its row count): the text embeddings are a buffer, not a
learnt parameter, and are not part of checkpoints.
"""
import os
from typing import Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from detectron2.config import configurable
from detectron2.layers import ShapeSpec, cat
from detectron2.modeling.box_regression import Box2BoxTransform
from detectron2.modeling.roi_heads.fast_rcnn import FastRCNNOutputLayers, _log_classification_stats
from torch import nn

from ..paths import resolve_project_path

__all__ = ["load_text_embeddings", "ZeroShotClassifier", "ZeroShotFastRCNNOutputLayers"]


def load_text_embeddings(path: str, rows: Optional[Sequence[int]] = None) -> torch.Tensor:
    """Load a C x D ``.npy`` file of class text embeddings as float32 (not normalised).

    A relative ``path`` is found from the current directory, else from the project root
    (``datasets/metadata/mp3d_clip.npy`` works from any folder; see :mod:`detic_memory.paths`).

    ``rows`` picks and orders a subset of the file's rows (e.g. the paper's 15 classes out of
    the 20 Matterport3D rows); ``None`` or empty keeps all rows.
    """
    if not path:
        raise ValueError("MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH is empty: set it to a .npy file")
    path = resolve_project_path(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"text embedding file not found: {path} (MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH)")
    try:
        array = np.load(path, allow_pickle=False)
    except ValueError as e:
        raise ValueError(f"{path}: not a plain numeric .npy array ({e})") from e
    if array.ndim != 2 or array.shape[0] == 0 or array.shape[1] == 0:
        raise ValueError(f"{path}: expected a 2-D array (classes x dim), got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.number):
        raise ValueError(f"{path}: expected numeric embeddings, got dtype {array.dtype}")
    embeddings = torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))
    if not torch.isfinite(embeddings).all():
        raise ValueError(f"{path}: embeddings contain NaN or inf")
    if rows:
        rows = list(rows)
        bad = [r for r in rows if not 0 <= int(r) < embeddings.shape[0]]
        if bad:
            raise ValueError(
                f"{path}: MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_ROWS {bad} out of range for {embeddings.shape[0]} rows"
            )
        embeddings = embeddings[torch.as_tensor(rows, dtype=torch.long)]
    if (embeddings.norm(dim=1) == 0).any():
        raise ValueError(f"{path}: a class embedding is all zeros")
    return embeddings


class ZeroShotClassifier(nn.Module):
    """Cosine-similarity classifier against fixed text embeddings, with a background column."""

    def __init__(self, input_size: int, text_embeddings: torch.Tensor, temperature: float = 50.0):
        super().__init__()
        num_classes, dim = text_embeddings.shape
        self.embedding_dim = dim
        self.num_classes = num_classes
        self.temperature = float(temperature)
        # W_t x: projection of the box feature into the text embedding space.
        self.linear = nn.Linear(input_size, dim)
        nn.init.normal_(self.linear.weight, std=0.01)
        nn.init.constant_(self.linear.bias, 0.0)
        weight = F.normalize(text_embeddings.float(), dim=1)
        # (D, C + 1): the background column is all zeros, so its cosine (and logit) is 0.
        weight = torch.cat([weight, weight.new_zeros(1, dim)], dim=0).t().contiguous()
        self.register_buffer("text_weight", weight, persistent=False)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Object embeddings z_o (N x D) in the text embedding space, not normalised."""
        return self.linear(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = F.normalize(self.embed(x), dim=1)
        return self.temperature * (z @ self.text_weight)

    def set_text_embeddings(self, text_embeddings: torch.Tensor):
        """Swap the vocabulary in place (same embedding size)."""
        if text_embeddings.shape[1] != self.embedding_dim:
            raise ValueError(
                f"new text embeddings have dim {text_embeddings.shape[1]}, classifier expects {self.embedding_dim}"
            )
        weight = F.normalize(text_embeddings.to(self.text_weight), dim=1)
        weight = torch.cat([weight, weight.new_zeros(1, self.embedding_dim)], dim=0).t().contiguous()
        self.text_weight = weight
        self.num_classes = text_embeddings.shape[0]

    @property
    def class_embeddings(self) -> torch.Tensor:
        """The L2-normalised class embeddings z_l (C x D), without the background column."""
        return self.text_weight[:, :-1].t()


class ZeroShotFastRCNNOutputLayers(FastRCNNOutputLayers):
    """:class:`FastRCNNOutputLayers` whose ``cls_score`` is a :class:`ZeroShotClassifier`."""

    @configurable
    def __init__(
        self,
        input_shape: ShapeSpec,
        *,
        text_embeddings: torch.Tensor,
        temperature: float = 50.0,
        use_sigmoid_ce: bool = True,
        **kwargs,
    ):
        super().__init__(input_shape, **kwargs)
        if text_embeddings.shape[0] != self.num_classes:
            raise ValueError(
                f"the text embeddings have {text_embeddings.shape[0]} rows but MODEL.ROI_HEADS.NUM_CLASSES="
                f"{self.num_classes}; they must match (ZEROSHOT_WEIGHT_ROWS picks rows)"
            )
        input_size = input_shape.channels * (input_shape.width or 1) * (input_shape.height or 1)
        self.cls_score = ZeroShotClassifier(input_size, text_embeddings, temperature)
        self.use_sigmoid_ce = use_sigmoid_ce
        self.last_predicted_boxes = None  # (predictions, boxes) of the last inference call of predict_boxes

    @classmethod
    def from_config(cls, cfg, input_shape, box2box_transform: Optional[Box2BoxTransform] = None):
        ret = super().from_config(cfg, input_shape)
        if box2box_transform is not None:
            ret["box2box_transform"] = box2box_transform
        h = cfg.MODEL.ROI_BOX_HEAD
        embeddings = load_text_embeddings(h.ZEROSHOT_WEIGHT_PATH, h.ZEROSHOT_WEIGHT_ROWS)
        if embeddings.shape[1] != h.ZEROSHOT_WEIGHT_DIM:
            raise ValueError(
                f"{h.ZEROSHOT_WEIGHT_PATH} has {embeddings.shape[1]}-d embeddings but "
                f"MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_DIM={h.ZEROSHOT_WEIGHT_DIM}"
            )
        ret["text_embeddings"] = embeddings
        ret["temperature"] = h.NORM_TEMP
        ret["use_sigmoid_ce"] = h.USE_SIGMOID_CE
        return ret

    @property
    def embedding_dim(self) -> int:
        return self.cls_score.embedding_dim

    def predict_boxes(self, predictions, proposals):
        """:class:`FastRCNNOutputLayers`' boxes; at inference the last call's are kept with its ``predictions``
        (:attr:`last_predicted_boxes`): the object embeddings match the final detections to their proposals
        with them instead of decoding the boxes again."""
        boxes = super().predict_boxes(predictions, proposals)
        if not self.training:
            self.last_predicted_boxes = (predictions, boxes)
        return boxes

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """Object embeddings z_o of box-head features, in the classifier's embedding space."""
        if x.dim() > 2:
            x = torch.flatten(x, start_dim=1)
        return self.cls_score.embed(x)

    def losses(self, predictions, proposals):
        if not self.use_sigmoid_ce:
            return super().losses(predictions, proposals)
        scores, proposal_deltas = predictions
        gt_classes = cat([p.gt_classes for p in proposals], dim=0) if len(proposals) else torch.empty(0)
        _log_classification_stats(scores, gt_classes)
        if len(proposals):
            proposal_boxes = cat([p.proposal_boxes.tensor for p in proposals], dim=0)
            gt_boxes = cat(
                [(p.gt_boxes if p.has("gt_boxes") else p.proposal_boxes).tensor for p in proposals], dim=0
            )
        else:
            proposal_boxes = gt_boxes = torch.empty((0, 4), device=proposal_deltas.device)
        losses = {
            "loss_cls": self.sigmoid_cross_entropy_loss(scores, gt_classes),
            "loss_box_reg": self.box_reg_loss(proposal_boxes, gt_boxes, proposal_deltas, gt_classes),
        }
        return {k: v * self.loss_weight.get(k, 1.0) for k, v in losses.items()}

    def sigmoid_cross_entropy_loss(self, logits: torch.Tensor, gt_classes: torch.Tensor) -> torch.Tensor:
        """Per-class binary cross-entropy; background proposals (class K) are negatives for all."""
        if logits.numel() == 0:
            return logits.sum() * 0.0
        num_classes = logits.shape[1] - 1
        target = torch.zeros_like(logits)
        target[torch.arange(len(gt_classes), device=logits.device), gt_classes] = 1.0
        loss = F.binary_cross_entropy_with_logits(logits[:, :-1], target[:, :num_classes], reduction="sum")
        return loss / logits.shape[0]

    def predict_probs(self, predictions, proposals):
        if not self.use_sigmoid_ce:
            return super().predict_probs(predictions, proposals)
        scores, _ = predictions
        probs = torch.sigmoid(scores)
        probs[:, -1] = 0.0  # background never competes with the classes in fast_rcnn_inference
        return probs.split([len(p) for p in proposals], dim=0)
