"""Embodied detection for any Detectron2 meta-architecture with ROI box heads: ``EmbodiedDetector``.

``EmbodiedDetector`` is registered in ``META_ARCH_REGISTRY``. A config with ``MODEL.META_ARCHITECTURE
EmbodiedDetector`` and ``MODEL.MEMORY.BASE_META_ARCHITECTURE X`` is built by Detectron2's own ``build_model``
(``DefaultTrainer``, any project's ``train_net.py``) as ``X`` made embodied; ``detic_memory.build_model`` builds
the same model from ``MODEL.META_ARCHITECTURE X`` with ``MODEL.MEMORY.ENABLED True``.

Made embodied: :func:`embodied_class` derives, from a meta-architecture class (``GeneralizedRCNN``,
CenterNet2's ``GeneralizedRCNN`` with CenterNet proposals, Detic's ``CustomRCNN``, ...), the subclass
``Embodied<X>`` of both ``X`` and :class:`EmbodiedDetector` (``isinstance(model, EmbodiedDetector)`` holds),
whose forward pass

1. checks each input's geometry and takes the memory state of its ``stream_id`` from the model's
   :class:`~detic_memory.modeling.memory_store.MemoryStore`;
2. runs the base forward inside the :class:`MemoryBackbone` context: the backbone reads the memory and
   enhances its features (Eq. 8-9) before the heads see them;
3. at inference, attaches ``pred_embeddings`` (z_o of every final detection) to the outputs and writes
   the frame's detections to memory (Eq. 4-7); the pixel memory writes the frame's pixel features.

The subclass keeps the base class's parameters and names (the backbone's keys move under
``backbone.base``, mapped on load), so the base's checkpoints load into it.

Input contract: each dict of ``batched_inputs`` holds Detectron2's ``image`` (C x H x W), ``height``,
``width`` (and ``instances`` in training) plus

- ``depth``: H x W float32 metres aligned with ``image`` (0, negative, NaN, inf or beyond
  ``MODEL.MEMORY.MAX_DEPTH`` = no return);
- ``intrinsics``: 3 x 3 pinhole matrix for the H x W image (pixel centres at integer coordinates);
- ``pose``: 4 x 4 camera-to-world (OpenCV camera: x right, y down, z forward), rigid;
- ``stream_id``: the scene being explored (memory is kept per stream);
- ``episode_id`` (needed with ``MODEL.MEMORY.PERSIST episode``) and ``frame_index`` (informational);
- ``memory_reset`` (optional): when true, the stream's memory is emptied before this frame is read. The
  test loader sets it on the first frame of every walk under ``TEST.MEMORY_PROTOCOL`` (each scene; each
  episode under ``"episode"``), so the protocol, not the model, decides when memory starts afresh.

Within one batch all reads happen before the writes: feed one frame per batch for strict frame order.
"""
import contextlib
import logging
from typing import Dict, List, Optional

import torch
from detectron2.layers.mask_ops import paste_masks_in_image
from detectron2.modeling import META_ARCH_REGISTRY
from detectron2.modeling.meta_arch import GeneralizedRCNN
from detectron2.structures import BitMasks, Boxes, Instances, PolygonMasks

from ..config import (MAMBA_TYPES, NOISE_KEYS, base_meta_architecture,
                      check_memory_config, memory_weight)
from ..geometry import perturb_depth_and_pose, subsample_pixels
from ..memory import ObjectObservations
from .memory_backbone import MemoryBackbone, MemoryContext, pad_depth, resolve_memory_levels
from .memory_factory import build_memory
from .memory_store import MemoryStore
from .mamba_hooks import MambaInstanceHooks, box_head_output
from .object_embeddings import ScoredBoxFeatures, compute_object_embeddings, object_embedding_dim, text_embeddings

__all__ = ["EmbodiedDetector", "embodied_class", "GEOMETRY_KEYS", "check_geometry"]

logger = logging.getLogger(__name__)

GEOMETRY_KEYS = ("depth", "intrinsics", "pose", "stream_id")
_CLASSES: Dict[type, type] = {}


def _where(index: int, item: dict) -> str:
    name = item.get("file_name", item.get("image_id"))
    return f"batched_inputs[{index}]" + (f" ({name})" if name is not None else "")


def check_geometry(index: int, item: dict, persist: str = "scene"):
    """Validated (depth, intrinsics, pose) float32 tensors of one input dict, or a clear error."""
    where = _where(index, item)
    for key in GEOMETRY_KEYS:
        if key not in item:
            raise KeyError(
                f"{where} has no '{key}': a model with memory needs 'depth', 'intrinsics', 'pose' and 'stream_id' "
                "in every input (see detic_memory.modeling.embodied_detector), which Detectron2's own DatasetMapper "
                "(DefaultTrainer's loaders) does not give. Train with detic_memory.engine.EmbodiedTrainer, or in "
                "your own DefaultTrainer subclass return detic_memory.data.build_embodied_train_loader(cfg) from "
                "build_train_loader and detic_memory.data.build_embodied_test_loader(cfg, dataset_name) from "
                "build_test_loader"
            )
    if persist == "episode" and "episode_id" not in item:
        raise KeyError(f"{where} has no 'episode_id', which MODEL.MEMORY.PERSIST='episode' needs")
    height, width = item["image"].shape[-2:]
    depth = torch.as_tensor(item["depth"], dtype=torch.float32)
    if depth.dim() == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if tuple(depth.shape) != (height, width):
        raise ValueError(
            f"{where}: 'depth' has shape {tuple(depth.shape)} but 'image' is {height}x{width}; "
            "depth must be aligned with the (resized) image"
        )
    intrinsics = torch.as_tensor(item["intrinsics"], dtype=torch.float32)
    if intrinsics.shape != (3, 3) or not torch.isfinite(intrinsics).all():
        raise ValueError(f"{where}: 'intrinsics' must be a finite 3x3 matrix, got {tuple(intrinsics.shape)}")
    if not (intrinsics[0, 0] > 0 and intrinsics[1, 1] > 0) or not torch.allclose(
        intrinsics[2], torch.tensor([0.0, 0.0, 1.0])
    ):
        raise ValueError(f"{where}: 'intrinsics' is not a pinhole matrix (fx, fy > 0, last row 0 0 1): {intrinsics.tolist()}")
    pose = torch.as_tensor(item["pose"], dtype=torch.float32)
    if pose.shape != (4, 4) or not torch.isfinite(pose).all():
        raise ValueError(f"{where}: 'pose' must be a finite 4x4 camera-to-world matrix, got {tuple(pose.shape)}")
    rotation = pose[:3, :3].double()
    rigid = torch.allclose(rotation @ rotation.T, torch.eye(3, dtype=torch.float64), atol=1e-3)
    if not rigid or torch.det(rotation) <= 0 or not torch.allclose(pose[3], torch.tensor([0.0, 0.0, 0.0, 1.0])):
        raise ValueError(f"{where}: 'pose' is not rigid (rotation orthonormal, det +1, last row 0 0 0 1): {pose.tolist()}")
    return depth, intrinsics, pose


def _with_own_boxes(inst: Instances) -> Instances:
    """The same detections with a copy of their boxes (the other fields shared)."""
    out = Instances(inst.image_size, **inst.get_fields())
    if out.has("pred_boxes"):
        out.pred_boxes = out.pred_boxes.clone()
    return out


def _output_masks(inst: Instances, output, size) -> Optional[torch.Tensor]:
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


@META_ARCH_REGISTRY.register()
class EmbodiedDetector:
    """``MODEL.MEMORY.BASE_META_ARCHITECTURE`` with spatial memory (see the module docstring).

    ``EmbodiedDetector(cfg)`` returns an ``Embodied<X>`` (:func:`embodied_class`) of the config's base
    meta-architecture ``X``: ``MODEL.MEMORY.BASE_META_ARCHITECTURE`` when ``MODEL.META_ARCHITECTURE`` is
    ``EmbodiedDetector``, else ``MODEL.META_ARCHITECTURE`` itself. Every embodied model is built from a config.
    """

    def __new__(cls, *args, **kwargs):
        if cls is EmbodiedDetector:  # the registry's entry point: pick the embodied class of the config's base
            cfg = args[0] if args else kwargs["cfg"]
            cls = embodied_class(META_ARCH_REGISTRY.get(base_meta_architecture(cfg)))
        return super(EmbodiedDetector, cls).__new__(cls)

    def __init__(self, cfg):
        check_memory_config(cfg)
        if cfg.MODEL.BACKBONE.NAME == MemoryBackbone.__name__:
            # MemoryBackbone named in the config: the embodied model wraps MODEL.MEMORY.BASE_BACKBONE itself
            base_backbone = cfg.MODEL.MEMORY.BASE_BACKBONE
            if not base_backbone or base_backbone == MemoryBackbone.__name__:
                raise ValueError(
                    "MODEL.BACKBONE.NAME='MemoryBackbone' needs MODEL.MEMORY.BASE_BACKBONE, the backbone to wrap "
                    "(e.g. 'build_resnet_fpn_backbone'); or name that backbone in MODEL.BACKBONE.NAME directly"
                )
            cfg = cfg.clone()
            cfg.defrost()
            cfg.MODEL.BACKBONE.NAME = base_backbone
        super().__init__(cfg)
        self.setup_memory(cfg, weight=memory_weight(cfg))

    def setup_memory(self, cfg, weight: float):
        if isinstance(self.backbone, MemoryBackbone):
            raise ValueError("the backbone is already a MemoryBackbone: use MODEL.BACKBONE.NAME of the base backbone")
        roi_heads = getattr(self, "roi_heads", None)
        if roi_heads is None:
            raise TypeError(f"{type(self).__name__} has no roi_heads: embodied detection needs ROI box heads")
        m = cfg.MODEL.MEMORY
        levels, pixel_dim = resolve_memory_levels(self.backbone, m.IN_FEATURES)
        self.mamba = m.TYPE in MAMBA_TYPES
        if self.mamba:
            instance_dim, stages = box_head_output(roi_heads) if m.TYPE == "mamba" else (0, 1)
            memory = build_memory(cfg, pixel_dim=pixel_dim, levels=levels, instance_dim=instance_dim,
                                  instance_stages=stages)
        else:
            memory = build_memory(
                cfg,
                pixel_dim=pixel_dim,
                feature_dim=object_embedding_dim(roi_heads),
                class_embeddings=text_embeddings(roi_heads),
            )
        self.backbone = MemoryBackbone(
            base=self.backbone, memory=memory, in_features=levels, weight=weight, proj_init=m.PROJ_INIT
        )
        self.memory_store = MemoryStore(memory, persist=m.PERSIST,
                                        dtype=getattr(torch, m.get("STORAGE_DTYPE", "float32")))
        self.memory_persist = m.PERSIST
        self.memory_write_in_training = bool(m.WRITE_IN_TRAINING)
        self.memory_write_stride = int(m.get("WRITE_STRIDE", 1))
        self.memory_write_masks = m.get("WRITE_REGION", "auto") == "auto"
        self.memory_precomputed_exclude = str(m.get("PRECOMPUTED_EXCLUDE", ""))
        self.memory_oracle = m.get("ORACLE_WRITE", "")
        if self.memory_oracle.endswith("text_embedding") and text_embeddings(roi_heads) is None:
            raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={self.memory_oracle!r} needs a box predictor with class "
                             "text embeddings (a zero-shot head)")
        self.memory_score_thresh = float(m.SCORE_THRESH)
        self.memory_written_feature = str(m.get("WRITTEN_FEATURE", "object_embedding"))
        if self.memory_written_feature == "class_embedding" and text_embeddings(roi_heads) is None:
            raise ValueError("MODEL.MEMORY.WRITTEN_FEATURE='class_embedding' needs a box predictor with class text "
                             "embeddings (a zero-shot head)")
        self._pending_pixel_write = None
        self._memory_pixel_level = levels[0]
        noise = m.get("NOISE", {})
        self.memory_noise = {key.lower(): float(noise.get(key, 0.0)) for key in NOISE_KEYS}
        self.memory_up_axis = m.UP_AXIS
        self._noise_generator = None
        if any(self.memory_noise.values()):
            self._noise_generator = torch.Generator().manual_seed(int(noise.get("SEED", 0)))
        # z_o of the final detections: the features their proposals were scored on, or their boxes pooled again
        self._scored_box_features = (ScoredBoxFeatures(roi_heads) if m.get("OBJECT_EMBEDDING", "scored") == "scored"
                                     else None)
        roi_heads.register_forward_hook(self._attach_object_embeddings)
        self._mamba_hooks = MambaInstanceHooks(roi_heads, self) if self.mamba and memory.instance_dim > 0 else None

    @property
    def memory(self):
        return self.backbone.memory

    # -------------------------------------------------------------------------------- forward
    def _memory_context(self, batched_inputs) -> MemoryContext:
        device = self.device
        geometry = [check_geometry(i, x, self.memory_persist) for i, x in enumerate(batched_inputs)]
        for x in batched_inputs:
            if x.get("memory_reset", False):
                self.memory_store.reset(x["stream_id"])
        if self.training and self.memory_precomputed_exclude == "episode":
            # each frame reads its scene as the other episodes wrote it (one copy per episode of the batch)
            copies = {}
            for x in batched_inputs:
                key = (x["stream_id"], x.get("episode_id"))
                if key not in copies:
                    copies[key] = self.memory_store.state_without_episode(*key, device=device)
            states = [copies[x["stream_id"], x.get("episode_id")] for x in batched_inputs]
        else:
            states = self.memory_store.states_for(
                [x["stream_id"] for x in batched_inputs], [x.get("episode_id") for x in batched_inputs],
                device=device)
        height = max(d.shape[0] for d, _, _ in geometry)
        width = max(d.shape[1] for d, _, _ in geometry)
        divisor = max(int(self.backbone.size_divisibility), 1)
        height, width = -(-height // divisor) * divisor, -(-width // divisor) * divisor
        depth = torch.zeros(len(geometry), height, width)  # padding is no return
        for i, (d, _, _) in enumerate(geometry):
            depth[i, : d.shape[0], : d.shape[1]] = d
        pose = torch.stack([p for _, _, p in geometry])
        if self._noise_generator is not None:  # the sensor noise of MODEL.MEMORY.NOISE, once per frame
            depth, pose = perturb_depth_and_pose(depth, pose, up_axis=self.memory_up_axis,
                                                 generator=self._noise_generator, **self.memory_noise)
        return MemoryContext(
            states=states,
            depth=depth.to(device),
            intrinsics=torch.stack([k for _, k, _ in geometry]).to(device),
            pose=pose.to(device),
        )

    def forward(self, batched_inputs):
        if self.training and self.memory.kind == "implicit_pixel":
            self._apply_pending_pixel_write()
        context = self._memory_context(batched_inputs)
        context.detections = None
        with self.backbone.memory_context(context):
            outputs = super().forward(batched_inputs)
        if self.mamba:
            self._write_banks(context, batched_inputs)
        elif self.memory.kind == "implicit_pixel":
            self._write_pixels(context)
        elif not self.training:
            self._write_objects(context, self._oracle_detections(context, batched_inputs) if self.memory_oracle
                                else context.detections,
                                # GeneralizedRCNN's postprocessing pastes the mask head's masks as the write does
                                outputs if isinstance(self, GeneralizedRCNN) and not self.memory_oracle else None)
        elif self.memory_write_in_training:
            self._write_objects_in_training(batched_inputs)
        return outputs

    @torch.no_grad()
    def _write_banks(self, context: MemoryContext, batched_inputs):
        """MAMBA's writes after each frame: every enhanced level's pixels inside the boxes of the detections scoring
        at least MODEL.MEMORY.MAMBA.WRITE_SCORE (in training: the ground-truth boxes, without an inference pass) and
        the box-head features of the top proposals (in training: of the sampled foreground proposals)."""
        shapes = self.backbone.base.output_shape()
        for b, state in enumerate(context.states):
            if self.training:
                if "instances" not in batched_inputs[b]:
                    continue
                gt = batched_inputs[b]["instances"]
                boxes, scores = gt.gt_boxes.tensor.to(self.device), torch.ones(len(gt), device=self.device)
            else:
                det = context.detections[b]
                boxes, scores = det.pred_boxes.tensor, det.scores
            for name in self.backbone.in_features:
                self.memory.write_pixels(state, name, context.base_features[name][b].detach(),
                                         int(shapes[name].stride), boxes, scores)
        if self._mamba_hooks is not None:
            for state, (features, scores) in zip(context.states, self._mamba_hooks.take()):
                self.memory.write_instances(state, features, scores)

    def _attach_object_embeddings(self, roi_heads, inputs, output):
        context = self.backbone._context
        if context is None or roi_heads.training:
            return None
        instances = output[0]
        scored = self._scored_box_features.take() if self._scored_box_features is not None else None
        for inst, z in zip(instances, compute_object_embeddings(roi_heads, context.features, instances, scored)):
            inst.pred_embeddings = z
        # what the memory writes, at the input resolution: the base model's postprocessing scales and clips its
        # output boxes in place (detector_postprocess), which would otherwise move these to the output resolution
        context.detections = [_with_own_boxes(inst) for inst in instances]
        return None

    def _write_pixels(self, context: MemoryContext):
        """P^t = GRU(G^t, P^{t-1}) (Eq. 13).

        At inference the frame's pixel features are written at once. In training the write is deferred to
        the start of the next training step and made there with that step's weights, from the detached
        previous state and this frame's detached features: the next step's loss trains the GRU through
        exactly one update (truncated back-propagation), and no graph outlives an optimizer step (the
        optimizer changes the GRU's weights in place between steps).
        """
        features = context.base_features[self._memory_pixel_level]
        # the depth padded to whole feature pixels, so that feature pixel u' (stride s) lands where its centre
        # s (u' + 0.5) - 0.5 is (as MemoryBackbone's reads)
        stride = int(self.backbone.base.output_shape()[self._memory_pixel_level].stride)
        h, w = features.shape[-2:]
        dh, dw = context.depth.shape[-2:]
        depth = pad_depth(context.depth, max(h * stride, dh), max(w * stride, dw))
        if self.training:
            self._pending_pixel_write = (context.states, depth, context.intrinsics, context.pose, features.detach())
            return
        self.memory.write(context.states, depth, context.intrinsics, context.pose, features)

    def _apply_pending_pixel_write(self):
        for stream_id in self.memory_store.stream_ids:  # cut every stream's history at this step
            self.memory_store.get(stream_id).detach_()
        pending, self._pending_pixel_write = self._pending_pixel_write, None
        if pending is not None:
            self.memory.write(*pending)

    def _oracle_detections(self, context: MemoryContext, batched_inputs) -> List[Instances]:
        """The ground truth of each input as detections to write (``MODEL.MEMORY.ORACLE_WRITE``, an upper bound):
        its boxes (and masks, when the dataset has them) with score 1 and, as features, the model's own z_o of those
        boxes (``model_embedding``) or the text embedding of their class (``text_embedding``; ``matched_text_embedding``:
        only the objects that a detection of the frame, of their class and scoring above tau_s, overlaps with
        IoU >= 0.5; ``true_positive_text_embedding``: the frame's own detections that overlap an object of their
        class by IoU >= 0.5, with their boxes and scores and their class's text embedding)."""
        mode, written = self.memory_oracle, []
        if mode in ("matched_text_embedding", "true_positive_text_embedding") and context.detections is None:
            raise RuntimeError(f"MODEL.MEMORY.ORACLE_WRITE={mode!r} needs the frame's detections")
        for i, x in enumerate(batched_inputs):
            if "instances" not in x:
                raise KeyError(f"{_where(i, x)} has no 'instances': MODEL.MEMORY.ORACLE_WRITE={mode!r} writes the "
                               "ground truth, which the test data must carry (the embodied mapper keeps it)")
            gt = x["instances"].to(self.device)
            if mode == "true_positive_text_embedding":
                det = context.detections[i]
                tp = det[self._class_matches(det, gt).any(dim=1)]  # at any score: the write applies tau_s
                tp.pred_embeddings = text_embeddings(self.roi_heads)[tp.pred_classes]
                written.append(tp)
                continue
            if mode == "matched_text_embedding":
                det = context.detections[i]
                gt = gt[self._class_matches(det[det.scores > self.memory_score_thresh], gt).any(dim=0)]
            inst = Instances(gt.image_size)
            inst.pred_boxes = gt.gt_boxes
            inst.scores = torch.ones(len(gt), device=self.device)
            inst.pred_classes = gt.gt_classes
            if gt.has("gt_masks"):
                masks = gt.gt_masks
                if isinstance(masks, PolygonMasks):
                    masks = BitMasks.from_polygon_masks(masks, *gt.image_size)
                inst.pred_masks = masks.tensor.bool()
            if mode == "model_embedding":
                inst.pred_embeddings = compute_object_embeddings(self.roi_heads, context.features, [inst])[0]
            else:
                inst.pred_embeddings = text_embeddings(self.roi_heads)[gt.gt_classes]
            written.append(inst)
        return written

    def _class_matches(self, detections: Instances, gt: Instances) -> torch.Tensor:
        """(N, M) bool: detection n overlaps ground-truth object m of its class by IoU >= 0.5."""
        from detectron2.structures import pairwise_iou

        if len(gt) == 0 or len(detections) == 0:
            return torch.zeros(len(detections), len(gt), dtype=torch.bool, device=self.device)
        iou = pairwise_iou(detections.pred_boxes.to(self.device), gt.gt_boxes)
        same = detections.pred_classes.to(self.device)[:, None] == gt.gt_classes[None, :]
        return (iou >= 0.5) & same

    def _write_objects(self, context: MemoryContext, detections: Optional[List[Instances]], outputs=None):
        """Write the detections (Eq. 4-7) with the frame's depth, at every ``MODEL.MEMORY.WRITE_STRIDE``-th pixel of
        their masks or boxes (``MODEL.MEMORY.WRITE_REGION``); each with its z_o, or with its class's text embedding
        (``MODEL.MEMORY.WRITTEN_FEATURE``). ``outputs``: the model's outputs for these detections, whose masks the
        write takes where they are what it would paste (:func:`_output_masks`)."""
        if detections is None:
            raise RuntimeError("the ROI heads produced no detections to write (was the forward hook bypassed?)")
        classes = text_embeddings(self.roi_heads) if self.memory_written_feature == "class_embedding" else None
        stride = self.memory_write_stride
        height, width = context.depth.shape[-2:]
        depth, intrinsics = subsample_pixels(context.depth, context.intrinsics, stride)
        observations = []
        for b, inst in enumerate(detections):
            masks = inst.pred_masks if self.memory_write_masks and inst.has("pred_masks") and len(inst) > 0 else None
            soft = masks is not None and masks.dim() == 4  # N x 1 x M x M masks of the mask head
            if masks is not None and not soft:  # image masks: padded as the depth is, sampled with it below
                masks = torch.nn.functional.pad(masks.bool(), (0, width - masks.shape[-1], 0, height - masks.shape[-2]))
            features = (inst.pred_embeddings if classes is None else classes[inst.pred_classes]).detach()
            obs = ObjectObservations(features=features, scores=inst.scores.detach(),
                                     masks=None if soft else masks, boxes=inst.pred_boxes.tensor.detach())
            obs = obs.subsample(stride)
            if soft:  # pasted directly at the kept pixels (or the output's, pasted the same way already)
                pasted = _output_masks(inst, outputs[b], depth.shape[-2:]) if outputs and stride == 1 else None
                if pasted is None:
                    pasted = paste_masks_in_image(masks[:, 0], Boxes(obs.boxes), depth.shape[-2:], threshold=0.5)
                obs = ObjectObservations(obs.features, obs.scores, masks=pasted, boxes=obs.boxes)
            observations.append(obs)
        self.memory.write(context.states, depth, intrinsics, context.pose, observations)

    @torch.no_grad()
    def _write_objects_in_training(self, batched_inputs):
        # the oracle writes the ground truth; the method writes what inference detects without it
        stripped = batched_inputs if self.memory_oracle else [
            {k: v for k, v in x.items() if k != "instances"} for x in batched_inputs]
        self.train(False)
        try:
            self.forward(stripped)  # inference pass: writes this batch's detections (or ground truth)
        finally:
            self.train(True)

    # -------------------------------------------------------------------------------- streams
    def reset_memory(self, stream_id=None):
        self.memory_store.reset(stream_id)

    def save_memory(self, path, stream_ids=None):
        self.memory_store.save(path, stream_ids)

    def load_memory(self, path):
        return self.memory_store.load(path, device=self.device)

    @contextlib.contextmanager
    def isolated_memory(self):
        """Run the ``with`` block on an empty store of its own; the model's streams (e.g. the precomputed
        memory of the training scenes) are untouched and back in place afterwards. Evaluation during
        training uses it."""
        kept = self.memory_store
        self.memory_store = MemoryStore(self.memory, persist=kept.persist, dtype=kept.dtype)
        try:
            yield self.memory_store
        finally:
            self.memory_store = kept


def embodied_class(meta_arch: type) -> type:
    """The embodied subclass of ``meta_arch`` (made once per class)."""
    if issubclass(meta_arch, EmbodiedDetector):
        raise ValueError(f"{meta_arch.__name__} is already embodied")
    if meta_arch not in _CLASSES:
        _CLASSES[meta_arch] = type(
            f"Embodied{meta_arch.__name__}",
            (EmbodiedDetector, meta_arch),
            {"__module__": __name__, "__doc__": f"{meta_arch.__name__} with spatial memory (detic_memory)."},
        )
    return _CLASSES[meta_arch]

