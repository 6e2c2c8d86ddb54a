"""What each memory type writes after a forward pass: one writer per type, chosen once when the model is built
(:func:`build_memory_writer`).

- :class:`ObjectMemoryWriter` (implicit and explicit object memories): at inference, the frame's detections
  (Eq. 4-7), at every ``MODEL.MEMORY.WRITE_STRIDE``-th pixel of their masks or boxes (``MODEL.MEMORY.WRITE_REGION``);
  nothing in training, where the frames read the precomputed memory (Section V.A).
- :class:`PixelMemoryWriter` (implicit pixel memory): the frame's pixel features through the GRU (Eq. 13); in
  training deferred to the next step (truncated back-propagation).
- :class:`FeatureBankWriter` (MAMBA): pixels inside the boxes and the box-head features of the top proposals.

A writer is a plain object (not a submodule): it holds no parameters, and is given the model on every call. Under
autocast every write runs in full precision (:mod:`~detic_memory.modeling.precision`).
"""
from typing import List, Optional

import torch
from detectron2.layers.mask_ops import paste_masks_in_image
from detectron2.structures import Boxes, Instances

from ..geometry import subsample_pixels
from ..memory import ObjectObservations
from ..memory.grid import coordinate_dtype
from .mamba_hooks import MambaInstanceHooks
from .memory_backbone import MemoryContext, pad_depth
from .precision import full_precision

__all__ = ["MemoryWriter", "ObjectMemoryWriter", "PixelMemoryWriter", "FeatureBankWriter", "build_memory_writer"]


def output_masks(inst: Instances, output, size) -> Optional[torch.Tensor]:
    """The masks the write would paste for ``inst`` (its mask head's, in its boxes, at threshold 0.5, on a canvas of
    ``size``), taken from the model's output where Detectron2's postprocessing pasted exactly those: the output at
    the input's resolution (scale 1) with the same boxes, less the empty ones it drops. ``None`` otherwise."""
    out = output.get("instances") if isinstance(output, dict) else None
    if out is None or not out.has("pred_masks") or tuple(out.image_size) != tuple(inst.image_size):
        return None
    masks = out.pred_masks
    keep = inst.pred_boxes.nonempty()
    if masks.dim() != 3 or masks.dtype != torch.bool or len(out) != int(keep.sum()):
        return None
    if not torch.equal(out.pred_boxes.tensor, inst.pred_boxes.tensor[keep]):
        return None
    pasted = torch.zeros(len(inst), *size, dtype=torch.bool, device=masks.device)
    pasted[keep, : masks.shape[1], : masks.shape[2]] = masks  # an empty box pastes nothing
    return pasted


class MemoryWriter:
    """The writes of one memory type: :meth:`before_forward` at the start of a forward pass, :meth:`after_forward`
    after the base model's forward, with the pass's :class:`MemoryContext`."""

    def before_forward(self, model) -> None:
        pass

    def after_forward(self, model, context: MemoryContext, batched_inputs, outputs) -> None:
        raise NotImplementedError

    def write_camera(self, memory, depth: torch.Tensor, intrinsics: torch.Tensor, pose: torch.Tensor):
        """The grid's constants of the write of a frame batch with this ``depth`` (B, H, W), ``intrinsics`` and
        ``pose`` on the host (:meth:`~detic_memory.memory.grid.GroundGrid.camera_constants`), made before the
        frame goes to the device; None where the write makes its own."""
        return None


class ObjectMemoryWriter(MemoryWriter):
    """The object memories' write: at inference, what :meth:`EmbodiedDetector.detections_to_write` gives (the frame's
    final detections with their z_o)."""

    def __init__(self, write_stride: int = 1, write_masks: bool = True):
        self.write_stride = int(write_stride)
        self.write_masks = bool(write_masks)

    def after_forward(self, model, context, batched_inputs, outputs) -> None:
        if model.training:
            return
        detections, mask_outputs = model.detections_to_write(context, batched_inputs, outputs)
        self.write(model.memory, context, detections, mask_outputs)

    def write(self, memory, context: MemoryContext, detections: Optional[List[Instances]], outputs=None) -> None:
        """Write ``detections`` (each with its ``pred_embeddings``, the features written) with the frame's depth
        (Eq. 4-7). ``outputs``: the model's outputs for these detections, whose masks the write takes where they are
        what it would paste (:func:`output_masks`)."""
        if detections is None:
            raise RuntimeError("the ROI heads produced no detections to write (was the forward hook bypassed?)")
        stride = self.write_stride
        height, width = context.depth.shape[-2:]
        # what the write derives from the intrinsics and pose is computed where they arrived (or was, with the
        # frame's upload: context.cameras["write"])
        intrinsics, pose = context.camera_numbers()
        depth, intrinsics = subsample_pixels(context.depth, intrinsics, stride)
        observations = []
        for b, inst in enumerate(detections):
            masks = inst.pred_masks if self.write_masks and inst.has("pred_masks") and len(inst) > 0 else None
            soft = masks is not None and masks.dim() == 4  # N x 1 x M x M masks of the mask head
            if masks is not None and not soft:  # image masks: padded as the depth is, sampled with it below
                masks = torch.nn.functional.pad(masks.bool(), (0, width - masks.shape[-1], 0, height - masks.shape[-2]))
            obs = ObjectObservations(features=inst.pred_embeddings.detach(), scores=inst.scores.detach(),
                                     masks=None if soft else masks, boxes=inst.pred_boxes.tensor.detach())
            obs = obs.subsample(stride)
            if soft:  # pasted directly at the kept pixels (or the output's, pasted the same way already)
                pasted = output_masks(inst, outputs[b], depth.shape[-2:]) if outputs and stride == 1 else None
                if pasted is None:
                    pasted = paste_masks_in_image(masks[:, 0], Boxes(obs.boxes), depth.shape[-2:], threshold=0.5)
                obs = ObjectObservations(obs.features, obs.scores, masks=pasted, boxes=obs.boxes)
            observations.append(obs)
        with full_precision(depth.device):
            memory.write(context.states, depth, intrinsics, pose, observations, camera=context.cameras.get("write"))

    def write_camera(self, memory, depth, intrinsics, pose):
        depth, intrinsics = subsample_pixels(depth, intrinsics, self.write_stride)
        size = tuple(depth.shape[-2:])
        return memory.grid.camera_constants(intrinsics, pose, size, memory.max_depth, coordinate_dtype(depth),
                                            size=size)


class PixelMemoryWriter(MemoryWriter):
    """P^t = GRU(G^t, P^{t-1}) (Eq. 13), from the features of the first enhanced level.

    At inference the frame's pixel features are written at once. In training the write is deferred to the start of
    the next training step and made there with that step's weights, from the detached previous state and this
    frame's detached features: the next step's loss trains the GRU through exactly one update (truncated
    back-propagation), and no graph outlives an optimizer step (the optimizer changes the GRU's weights in place
    between steps).
    """

    def __init__(self, level: str):
        self.level = level
        self._pending = None

    def before_forward(self, model) -> None:
        if not model.training:
            return
        for stream_id in model.memory_store.stream_ids:  # cut every stream's history at this step
            model.memory_store.get(stream_id).detach_()
        pending, self._pending = self._pending, None
        if pending is not None:
            with full_precision(model.device):
                model.memory.write(*pending)

    def after_forward(self, model, context, batched_inputs, outputs) -> None:
        features = context.base_features[self.level]
        # the depth padded to whole feature pixels, so that feature pixel u' (stride s) lands where its centre
        # s (u' + 0.5) - 0.5 is (as MemoryBackbone's reads)
        stride = int(model.backbone.base.output_shape()[self.level].stride)
        h, w = features.shape[-2:]
        dh, dw = context.depth.shape[-2:]
        depth = pad_depth(context.depth, max(h * stride, dh), max(w * stride, dw))
        if model.training:
            self._pending = (context.states, depth, context.intrinsics, context.pose, features.detach())
            return
        with full_precision(depth.device):
            model.memory.write(context.states, depth, context.intrinsics, context.pose, features)


class FeatureBankWriter(MemoryWriter):
    """MAMBA's writes after each frame: every enhanced level's pixels inside the boxes of the detections scoring at
    least ``MODEL.MEMORY.MAMBA.WRITE_SCORE`` (in training: the ground-truth boxes, without an inference pass) and the
    box-head features of the top proposals (in training: of the sampled foreground proposals)."""

    def __init__(self, model, with_instances: bool):
        self.instance_hooks = MambaInstanceHooks(model.roi_heads, model) if with_instances else None

    @torch.no_grad()
    def after_forward(self, model, context, batched_inputs, outputs) -> None:
        with full_precision(model.device):
            self._write(model, context, batched_inputs)

    def _write(self, model, context, batched_inputs) -> None:
        shapes = model.backbone.base.output_shape()
        for b, state in enumerate(context.states):
            if model.training:
                if "instances" not in batched_inputs[b]:
                    continue
                gt = batched_inputs[b]["instances"]
                boxes, scores = gt.gt_boxes.tensor.to(model.device), torch.ones(len(gt), device=model.device)
            else:
                det = context.detections[b]
                boxes, scores = det.pred_boxes.tensor, det.scores
            for name in model.backbone.in_features:
                model.memory.write_pixels(state, name, context.base_features[name][b].detach(),
                                          int(shapes[name].stride), boxes, scores)
        if self.instance_hooks is not None:
            for state, (features, scores) in zip(context.states, self.instance_hooks.take()):
                model.memory.write_instances(state, features, scores)


def build_memory_writer(model, cfg) -> MemoryWriter:
    """The writer of ``model``'s memory type (``model.memory.kind``)."""
    kind = model.memory.kind
    if kind in ("mamba", "mamba_pixel"):
        return FeatureBankWriter(model, with_instances=model.memory.instance_dim > 0)
    if kind == "implicit_pixel":
        return PixelMemoryWriter(model.backbone.in_features[0])
    m = cfg.MODEL.MEMORY
    return ObjectMemoryWriter(write_stride=m.WRITE_STRIDE, write_masks=m.WRITE_REGION == "auto")
