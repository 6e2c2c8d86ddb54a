"""``DiagnosticEmbodiedDetector``: the plugin's ``EmbodiedDetector`` with the benchmark's research switches
(:mod:`embodied_bench.diagnostics.config`), through the plugin's documented hooks only. With every switch at its
default it is the plugin's model, output for output and write for write."""
from typing import List

import torch
import torch.nn.functional as F
from detectron2.modeling import META_ARCH_REGISTRY
from detectron2.structures import BitMasks, Instances, PolygonMasks, pairwise_iou

from detic_memory.modeling import EmbodiedDetector, build_memory, compute_object_embeddings
from detic_memory.modeling.embodied_detector import describe_input
from detic_memory.modeling.object_embeddings import box_feature_dim, text_embeddings

from .config import BOX_FEATURE_WRITES, check_benchmark_config
from .memory import EpisodePartsStore, OccupancyGatedObjectMemory

__all__ = ["DiagnosticEmbodiedDetector"]


def _with_fields(inst: Instances, **fields) -> Instances:
    """A copy of ``inst`` (its fields shared) with ``fields`` set."""
    out = Instances(inst.image_size, **inst.get_fields())
    for key, value in fields.items():
        out.set(key, value)
    return out


@META_ARCH_REGISTRY.register()
class DiagnosticEmbodiedDetector(EmbodiedDetector):
    """``EmbodiedDetector`` with ``MODEL.MEMORY.ORACLE_WRITE``, ``WRITTEN_FEATURE`` (its box-feature writes take the
    box features the plugin records with ``record_box_features``), ``WRITE_IN_TRAINING``,
    ``PRECOMPUTED_EXCLUDE`` and ``MIN_OCCUPANCY`` (:func:`~embodied_bench.diagnostics.add_benchmark_config`)."""

    memory_store_class = EpisodePartsStore

    def __init__(self, cfg):
        check_benchmark_config(cfg)
        super().__init__(cfg)
        m = cfg.MODEL.MEMORY
        self.memory_oracle = str(m.ORACLE_WRITE)
        self.memory_written_feature = str(m.WRITTEN_FEATURE)
        self.record_box_features = self.memory_written_feature in BOX_FEATURE_WRITES
        self.memory_write_in_training = bool(m.WRITE_IN_TRAINING)
        self.memory_precomputed_exclude = str(m.PRECOMPUTED_EXCLUDE)
        classes = text_embeddings(self.roi_heads)
        if self.memory_oracle.endswith("text_embedding") and classes is None:
            raise ValueError(f"MODEL.MEMORY.ORACLE_WRITE={self.memory_oracle!r} needs a box predictor with class "
                             "text embeddings (a zero-shot head)")
        if self.memory_written_feature == "class_embedding" and classes is None:
            raise ValueError("MODEL.MEMORY.WRITTEN_FEATURE='class_embedding' needs a box predictor with class text "
                             "embeddings (a zero-shot head)")

    def build_spatial_memory(self, cfg, **kwargs):
        written = cfg.MODEL.MEMORY.WRITTEN_FEATURE
        if written in BOX_FEATURE_WRITES:  # the memory holds x (and z_o beside it): d2 from the box head
            kwargs["feature_dim"] = box_feature_dim(self.roi_heads) + (
                kwargs["feature_dim"] if written == "box_feature_and_embedding" else 0)
        occupancy = float(cfg.MODEL.MEMORY.MIN_OCCUPANCY)
        if occupancy == 0:
            return super().build_spatial_memory(cfg, **kwargs)
        plain = build_memory(cfg, **kwargs)  # the implicit object memory of the config, then gated
        return OccupancyGatedObjectMemory(
            occupancy, feature_dim=plain.feature_dim, cell_size=plain.cell_size, up_axis=plain.up_axis,
            score_thresh=plain.score_thresh, max_depth=plain.max_depth, max_cells=plain.max_cells,
            on_full=plain.on_full, evict_fraction=plain.evict_fraction,
            depth_tolerance=plain.depth_tolerance, normalize_features=plain.normalize_features)

    # -------------------------------------------------------------------------------- the hooks
    def memory_states(self, batched_inputs) -> list:
        if not (self.training and self.memory_precomputed_exclude == "episode"):
            return super().memory_states(batched_inputs)
        # each frame reads its scene as the other episodes wrote it (one copy per episode of the batch)
        copies = {}
        for x in batched_inputs:
            key = (x["stream_id"], x.get("episode_id"))
            if key not in copies:
                copies[key] = self.memory_store.state_without_episode(*key, device=self.device)
        return [copies[x["stream_id"], x.get("episode_id")] for x in batched_inputs]

    def detections_to_write(self, context, batched_inputs, outputs):
        if self.memory_oracle:
            detections, outputs = self._oracle_detections(context, batched_inputs), None
        else:
            detections, outputs = super().detections_to_write(context, batched_inputs, outputs)
        if self.memory_written_feature == "class_embedding":
            classes = text_embeddings(self.roi_heads)
            detections = [_with_fields(d, pred_embeddings=classes[d.pred_classes]) for d in detections]
        elif self.memory_written_feature == "box_feature":
            detections = [_with_fields(d, pred_embeddings=d.pred_box_features) for d in detections]
        elif self.memory_written_feature == "box_feature_and_embedding":
            detections = [_with_fields(d, pred_embeddings=torch.cat(
                [F.normalize(d.pred_box_features, dim=1), F.normalize(d.pred_embeddings, dim=1)], dim=1))
                for d in detections]
        return detections, outputs

    def forward(self, batched_inputs):
        outputs = super().forward(batched_inputs)
        if self.training and self.memory_write_in_training and self.memory.kind in ("implicit_object",
                                                                                    "explicit_object"):
            self._write_in_training(batched_inputs)
        return outputs

    # -------------------------------------------------------------------------------- the switches
    @torch.no_grad()
    def _write_in_training(self, batched_inputs):
        # the oracle writes the ground truth; the method writes what inference detects without it
        stripped = batched_inputs if self.memory_oracle else [
            {k: v for k, v in x.items() if k != "instances"} for x in batched_inputs]
        self.train(False)
        try:
            self.forward(stripped)  # inference pass: writes this batch's detections (or ground truth)
        finally:
            self.train(True)

    def _oracle_detections(self, context, batched_inputs) -> List[Instances]:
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
                raise KeyError(f"{describe_input(i, x)} has no 'instances': MODEL.MEMORY.ORACLE_WRITE={mode!r} writes the "
                               "ground truth, which the test data must carry (the benchmark's test mapper keeps it)")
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
        if len(gt) == 0 or len(detections) == 0:
            return torch.zeros(len(detections), len(gt), dtype=torch.bool, device=self.device)
        iou = pairwise_iou(detections.pred_boxes.to(self.device), gt.gt_boxes)
        same = detections.pred_classes.to(self.device)[:, None] == gt.gt_classes[None, :]
        return (iou >= 0.5) & same
