"""``EmbodiedDatasetMapper``: one dataset dict -> what the embodied model consumes.

Output per frame: Detectron2's ``image`` (C x H x W uint8 tensor in ``cfg.INPUT.FORMAT``), ``height``,
``width``, ``file_name``, ``image_id``, ``instances`` (training: ``gt_boxes``, ``gt_classes``, ``gt_masks`` when
the dataset has masks and ``MODEL.MASK_ON``), plus ``depth`` (H x W float32 tensor, metres, aligned with
``image`` after any resize; 0 = no return), ``intrinsics`` (3 x 3 float32 tensor for that image), ``pose``
(4 x 4 float32 camera-to-world), ``stream_id`` (the scene id), ``episode_id``, ``frame_index``, and the test
walk's ``pass_index`` / ``memory_reset`` / ``stream_step`` when the loader added them.

Configs select a mapper by name with ``INPUT.DATASET_MAPPER_NAME`` (see :func:`build_dataset_mapper`).
"""
import copy
import logging
from typing import Any, Dict, List

import numpy as np
import torch
from detectron2.config import configurable
from detectron2.data import DatasetMapper
from detectron2.data import detection_utils as utils
from detectron2.data import transforms as T
from detectron2.utils.registry import Registry

from .format import read_depth
from .transforms import transform_depth, transform_intrinsics

__all__ = ["MAPPER_REGISTRY", "EmbodiedDatasetMapper", "build_dataset_mapper"]

logger = logging.getLogger(__name__)

MAPPER_REGISTRY = Registry("EMBODIED_DATASET_MAPPER")
MAPPER_REGISTRY.__doc__ = "Dataset mappers selectable with cfg.INPUT.DATASET_MAPPER_NAME."
MAPPER_REGISTRY.register(DatasetMapper)

PASS_THROUGH_KEYS = ("episode_id", "frame_index", "pass_index", "memory_reset", "stream_step")


def build_dataset_mapper(cfg, is_train: bool):
    """The mapper named by ``cfg.INPUT.DATASET_MAPPER_NAME`` (default ``EmbodiedDatasetMapper``)."""
    name = cfg.INPUT.DATASET_MAPPER_NAME
    return MAPPER_REGISTRY.get(name)(cfg, is_train)


@MAPPER_REGISTRY.register()
class EmbodiedDatasetMapper:
    """Loads RGB, depth, intrinsics and pose of a frame and applies geometry-consistent augmentations.

    Args:
        is_train: keep annotations as ``instances`` (test: annotations are dropped, as Detectron2 does).
        keep_test_annotations: keep them at test too (e.g. for diagnostics that write the ground truth).
        augmentations: Detectron2 augmentations; only resize and crop are allowed (flips raise
            :class:`~detic_memory.data.transforms.GeometryTransformError`).
        image_format: e.g. "BGR" (``cfg.INPUT.FORMAT``).
        use_instance_mask: produce ``gt_masks``; ``instance_mask_format`` "polygon" or "bitmask" (RLE
            segmentations always use "bitmask").
    """

    @configurable
    def __init__(self, is_train: bool = True, *, augmentations: List = (), image_format: str = "BGR",
                 use_instance_mask: bool = False, instance_mask_format: str = "polygon",
                 recompute_boxes: bool = False, keep_test_annotations: bool = False):
        self.is_train = is_train
        self.keep_test_annotations = keep_test_annotations
        self.augmentations = T.AugmentationList(list(augmentations))
        self.image_format = image_format
        self.use_instance_mask = use_instance_mask
        self.instance_mask_format = instance_mask_format
        self.recompute_boxes = recompute_boxes

    @classmethod
    def from_config(cls, cfg, is_train: bool = True):
        if is_train:
            augs = [T.ResizeShortestEdge(cfg.INPUT.MIN_SIZE_TRAIN, cfg.INPUT.MAX_SIZE_TRAIN,
                                         cfg.INPUT.MIN_SIZE_TRAIN_SAMPLING)]
            if cfg.INPUT.CROP.ENABLED:
                augs.insert(0, T.RandomCrop(cfg.INPUT.CROP.TYPE, cfg.INPUT.CROP.SIZE))
            if cfg.INPUT.RANDOM_FLIP != "none":
                logger.warning("EmbodiedDatasetMapper: INPUT.RANDOM_FLIP=%r ignored: a flipped image is not the view "
                               "of a camera with a rigid pose, so depth/pose geometry would be wrong",
                               cfg.INPUT.RANDOM_FLIP)
        else:
            augs = [T.ResizeShortestEdge(cfg.INPUT.MIN_SIZE_TEST, cfg.INPUT.MAX_SIZE_TEST, "choice")]
        return {
            "is_train": is_train,
            "augmentations": augs,
            "image_format": cfg.INPUT.FORMAT,
            "use_instance_mask": cfg.MODEL.MASK_ON,
            "instance_mask_format": cfg.INPUT.MASK_FORMAT,
            "recompute_boxes": cfg.MODEL.MASK_ON and cfg.INPUT.CROP.ENABLED,
        }

    def __call__(self, dataset_dict: Dict[str, Any]) -> Dict[str, Any]:
        d = copy.deepcopy(dataset_dict)
        image = utils.read_image(d["file_name"], format=self.image_format)
        utils.check_image_size(d, image)
        depth = read_depth(d["depth_file_name"], float(d.get("depth_scale") or 1000.0))
        if depth.shape != image.shape[:2]:
            raise ValueError(f"{d['depth_file_name']}: depth is {depth.shape[1]}x{depth.shape[0]} but the image "
                             f"{d['file_name']} is {image.shape[1]}x{image.shape[0]}")
        aug_input = T.AugInput(image)
        transforms = self.augmentations(aug_input)
        image = aug_input.image
        K = transform_intrinsics(np.asarray(d["intrinsics"], dtype=np.float64), transforms)
        depth = transform_depth(depth, transforms)
        pose = np.asarray(d["pose"], dtype=np.float64)

        h, w = image.shape[:2]
        out = {
            "file_name": d["file_name"],
            "image_id": d.get("image_id"),
            "height": d.get("height", h),
            "width": d.get("width", w),
            "image": torch.as_tensor(np.ascontiguousarray(image.transpose(2, 0, 1))),
            "depth": torch.from_numpy(depth),
            "intrinsics": torch.as_tensor(K, dtype=torch.float32),
            "pose": torch.as_tensor(pose, dtype=torch.float32),
            "stream_id": str(d.get("scene_id")),
        }
        for k in PASS_THROUGH_KEYS:
            if k in d:
                out[k] = d[k]
        if not (self.is_train or self.keep_test_annotations):
            return out
        objs = [obj for obj in d.pop("annotations", []) if obj.get("iscrowd", 0) == 0]
        if not self.use_instance_mask:
            for obj in objs:
                obj.pop("segmentation", None)
        annos = [utils.transform_instance_annotations(obj, transforms, (h, w)) for obj in objs]
        mask_format = self.instance_mask_format
        if any(isinstance(a.get("segmentation"), (dict, np.ndarray)) for a in annos):
            mask_format = "bitmask"
        instances = utils.annotations_to_instances(annos, (h, w), mask_format=mask_format)
        if self.recompute_boxes and instances.has("gt_masks"):
            instances.gt_boxes = instances.gt_masks.get_bounding_boxes()
        out["instances"] = utils.filter_empty_instances(instances)
        return out
