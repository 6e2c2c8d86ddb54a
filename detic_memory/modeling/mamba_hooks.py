"""MAMBA's instance enhancement inside Detectron2's ROI heads (standard or cascade), by hooks: after each box stage's
box head, every image's ROI features attend over its stream's instance bank (``MambaMemory.enhance_instances``).
The first stage's features before enhancement are kept, with their proposals' objectness, for the write after the
frame (``take``): the first stage sees the proposals themselves (later cascade stages see their regressed boxes,
empty ones removed, relabelled in training)."""
from typing import List, Optional, Tuple

import torch
from torch import nn

__all__ = ["box_head_output", "MambaInstanceHooks"]


def _box_heads(roi_heads: nn.Module) -> List[nn.Module]:
    head = getattr(roi_heads, "box_head", None)
    if head is None or not hasattr(roi_heads, "box_pooler"):
        raise ValueError(
            f"MODEL.MEMORY.TYPE 'mamba' enhances the box head's ROI features, and {type(roi_heads).__name__} has no "
            "box_head / box_pooler (C4 models' Res5ROIHeads): use MODEL.MEMORY.TYPE 'mamba_pixel'")
    return list(head) if isinstance(head, nn.ModuleList) else [head]


def box_head_output(roi_heads: nn.Module) -> Tuple[int, int]:
    """(channels of the box head's output, number of box stages) of standard or cascade ROI heads."""
    heads = _box_heads(roi_heads)
    shape = heads[-1].output_shape
    return int(shape.channels * (shape.height or 1) * (shape.width or 1)), len(heads)


class MambaInstanceHooks:
    def __init__(self, roi_heads: nn.Module, model: nn.Module):
        self._model = [model]  # not a submodule
        heads = _box_heads(roi_heads)
        self._counts: Optional[List[int]] = None
        self._proposals = None
        self._raw: Optional[torch.Tensor] = None
        self._raw_counts: Optional[List[int]] = None
        roi_heads.box_pooler.register_forward_pre_hook(self._on_pool)
        roi_heads.register_forward_pre_hook(self._on_roi_heads)
        for stage, head in enumerate(heads):
            head.register_forward_hook(self._box_head_hook(stage))
        sample = roi_heads.label_and_sample_proposals  # training: the proposals the box heads then see

        def label_and_sample_proposals(*args, **kwargs):
            self._proposals = sample(*args, **kwargs)
            return self._proposals

        roi_heads.label_and_sample_proposals = label_and_sample_proposals
        self._num_classes = int(getattr(roi_heads, "num_classes", 0))

    def _context(self):
        return self._model[0].frame_context

    def _on_roi_heads(self, module, args):
        self._raw, self._raw_counts, self._counts = None, None, None
        self._proposals = args[2] if len(args) > 2 else None

    def _on_pool(self, module, args):
        self._counts = [len(b) for b in args[1]]

    def _box_head_hook(self, stage: int):
        def hook(module, args, output):
            context = self._context()
            if context is None or self._counts is None or output.dim() != 2:
                return None
            if stage == 0:
                self._raw, self._raw_counts = output.detach(), list(self._counts)
            memory = self._model[0].memory
            parts = output.split(self._counts)
            return torch.cat([memory.enhance_instances(st, stage, x).to(output.dtype)
                              for st, x in zip(context.states, parts)])

        return hook

    def take(self) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """Per image of the last pass: (the first stage's box-head features before enhancement, their proposals'
        objectness); in training only the sampled foreground proposals'. Handed over once."""
        raw, counts, proposals = self._raw, self._raw_counts, self._proposals
        self._raw = self._raw_counts = self._counts = self._proposals = None
        if raw is None or counts is None or proposals is None:
            return []
        if [len(p) for p in proposals] != counts:
            raise RuntimeError(f"MAMBA: the first box stage pooled {counts} boxes per image but the ROI heads had "
                               f"{[len(p) for p in proposals]} proposals")
        out = []
        for features, props in zip(raw.split(counts), proposals):
            if props.has("objectness_logits"):
                scores = props.objectness_logits.detach()
            else:
                scores = props.scores.detach() if props.has("scores") else torch.zeros(len(props), device=raw.device)
            if props.has("gt_classes"):  # training: the foreground proposals only
                fg = props.gt_classes < self._num_classes
                features, scores = features[fg], scores[fg]
            out.append((features, scores))
        return out
