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
3. at inference, attaches ``pred_embeddings`` (z_o of every final detection) to the outputs; then the memory
   type's writer (:mod:`~detic_memory.modeling.memory_writers`) writes the frame: its detections to an object
   memory (Eq. 4-7), its pixel features to the pixel memory, boxes and proposals to MAMBA's banks.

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
from typing import Dict, Optional

import torch
from detectron2.modeling import META_ARCH_REGISTRY
from detectron2.modeling.meta_arch import GeneralizedRCNN
from detectron2.structures import Instances

from ..config import MAMBA_TYPES, NOISE_KEYS, check_memory_config, memory_weight
from ..geometry import camera_problem, metric_depth, perturb_depth_and_pose
from ..memory.grid import coordinate_dtype, to_device_together
from .mamba_hooks import box_head_output
from .memory_backbone import MemoryBackbone, MemoryContext, resolve_memory_levels
from .memory_factory import build_memory
from .memory_store import MemoryStore
from .memory_writers import build_memory_writer
from .object_embeddings import ScoredBoxFeatures, compute_object_embeddings, object_embedding_dim, text_embeddings

__all__ = ["EmbodiedDetector", "embodied_class", "GEOMETRY_KEYS", "check_geometry", "describe_input",
           "EMBODIED_META_ARCHITECTURE", "is_embodied_meta_architecture", "memory_enabled", "base_meta_architecture"]

logger = logging.getLogger(__name__)

GEOMETRY_KEYS = ("depth", "intrinsics", "pose", "stream_id")
_CLASSES: Dict[tuple, type] = {}


def describe_input(index: int, item: dict) -> str:
    """How an error names input ``index`` of a batch: its position and, when it has one, its file name or image id."""
    name = item.get("file_name", item.get("image_id"))
    return f"batched_inputs[{index}]" + (f" ({name})" if name is not None else "")


def check_geometry(index: int, item: dict, persist: str = "scene"):
    """Validated (depth, intrinsics, pose) float32 tensors of one input dict, or a clear error."""
    where = describe_input(index, item)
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
    depth = metric_depth(torch.as_tensor(item["depth"]), where=f"{where}: 'depth'")
    if depth.dim() == 3 and depth.shape[0] == 1:
        depth = depth[0]
    intrinsics = torch.as_tensor(item["intrinsics"], dtype=torch.float32)
    pose = torch.as_tensor(item["pose"], dtype=torch.float32)
    problem = camera_problem(intrinsics, pose, tuple(depth.shape), (height, width))
    if problem is not None:
        key, reason = problem
        value = item[key] if key != "depth" else None
        shown = "" if value is None or getattr(value, "ndim", 2) > 2 else f": {torch.as_tensor(value).tolist()}"
        raise ValueError(f"{where}: '{key}' {reason}{shown}")
    return depth, intrinsics, pose


def _with_own_boxes(inst: Instances) -> Instances:
    """The same detections with a copy of their boxes (the other fields shared)."""
    out = Instances(inst.image_size, **inst.get_fields())
    if out.has("pred_boxes"):
        out.pred_boxes = out.pred_boxes.clone()
    return out


@META_ARCH_REGISTRY.register()
class EmbodiedDetector:
    """``MODEL.MEMORY.BASE_META_ARCHITECTURE`` with spatial memory (see the module docstring).

    ``EmbodiedDetector(cfg)`` returns an ``Embodied<X>`` (:func:`embodied_class`) of the config's base
    meta-architecture ``X``: ``MODEL.MEMORY.BASE_META_ARCHITECTURE`` when ``MODEL.META_ARCHITECTURE`` is
    ``EmbodiedDetector``, else ``MODEL.META_ARCHITECTURE`` itself. Every embodied model is built from a config.

    A subclass (registered under its own name, e.g. a benchmark's diagnostics) is made embodied the same way, and may
    override the documented hooks: :meth:`build_spatial_memory` (the memory module), :meth:`memory_states` (the
    states a batch reads) and :meth:`detections_to_write` (what a frame writes to an object memory);
    ``memory_store_class`` is the class of its store.
    """

    memory_store_class = MemoryStore
    # True: each detection also carries ``pred_box_features``, the box feature x its z_o is projected from
    record_box_features = False
    _wraps: Optional[type] = None  # the base meta-architecture of a class made by embodied_class

    def __new__(cls, *args, **kwargs):
        if cls._wraps is None:  # a registry entry point: pick the embodied class of the config's base
            cfg = args[0] if args else kwargs["cfg"]
            cls = embodied_class(META_ARCH_REGISTRY.get(base_meta_architecture(cfg)), cls)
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
        if m.TYPE in MAMBA_TYPES:
            instance_dim, stages = box_head_output(roi_heads) if m.TYPE == "mamba" else (0, 1)
            memory = self.build_spatial_memory(cfg, pixel_dim=pixel_dim, levels=levels, instance_dim=instance_dim,
                                               instance_stages=stages)
        else:
            memory = self.build_spatial_memory(cfg, pixel_dim=pixel_dim, feature_dim=object_embedding_dim(roi_heads),
                                               class_embeddings=text_embeddings(roi_heads))
        self.backbone = MemoryBackbone(
            base=self.backbone, memory=memory, in_features=levels, weight=weight, proj_init=m.PROJ_INIT
        )
        self.memory_store = self.memory_store_class(memory, persist=m.PERSIST, dtype=getattr(torch, m.STORAGE_DTYPE))
        self.memory_persist = m.PERSIST
        self.memory_score_thresh = float(m.SCORE_THRESH)
        self.memory_noise = {key.lower(): float(m.NOISE[key]) for key in NOISE_KEYS}
        self.memory_up_axis = m.UP_AXIS
        self._noise_generator = None
        if any(self.memory_noise.values()):
            self._noise_generator = torch.Generator().manual_seed(int(m.NOISE.SEED))
        # the context of the forward pass in progress (None between passes): the ROI heads' hooks read it
        self.frame_context: Optional[MemoryContext] = None
        # z_o of the final detections: the features their proposals were scored on, or their boxes pooled again
        self._scored_box_features = ScoredBoxFeatures(roi_heads) if m.OBJECT_EMBEDDING == "scored" else None
        roi_heads.register_forward_hook(self._attach_object_embeddings)
        self.memory_writer = build_memory_writer(self, cfg)

    def build_spatial_memory(self, cfg, **kwargs):
        """The memory module of ``MODEL.MEMORY.TYPE`` (:func:`~detic_memory.modeling.memory_factory.build_memory`,
        given the backbone's and the heads' sizes)."""
        return build_memory(cfg, **kwargs)

    @property
    def memory(self):
        return self.backbone.memory

    # -------------------------------------------------------------------------------- forward
    def memory_states(self, batched_inputs) -> list:
        """One memory state per input, in batch order: its stream's, from the model's store (inputs of one stream
        share it)."""
        return self.memory_store.states_for(
            [x["stream_id"] for x in batched_inputs], [x.get("episode_id") for x in batched_inputs],
            device=self.device)

    def _memory_context(self, batched_inputs) -> MemoryContext:
        device = self.device
        geometry = [check_geometry(i, x, self.memory_persist) for i, x in enumerate(batched_inputs)]
        for x in batched_inputs:
            if x.get("memory_reset", False):
                self.memory_store.reset(x["stream_id"])
        states = self.memory_states(batched_inputs)
        height = max(d.shape[0] for d, _, _ in geometry)
        width = max(d.shape[1] for d, _, _ in geometry)
        divisor = max(int(self.backbone.size_divisibility), 1)
        height, width = -(-height // divisor) * divisor, -(-width // divisor) * divisor
        depth = torch.zeros(len(geometry), height, width)  # padding is no return
        for i, (d, _, _) in enumerate(geometry):
            depth[i, : d.shape[0], : d.shape[1]] = d
        pose = torch.stack([p for _, _, p in geometry])
        intrinsics = torch.stack([k for _, k, _ in geometry])
        if self._noise_generator is not None:  # the sensor noise of MODEL.MEMORY.NOISE, once per frame
            depth, pose = perturb_depth_and_pose(depth, pose, up_axis=self.memory_up_axis,
                                                 generator=self._noise_generator, **self.memory_noise)
        # what the read and the write derive from the intrinsics and poses, made here on the host, and the frame
        # sent to the device with it in one copy
        cameras = self.memory_cameras(depth, intrinsics, pose)
        parts = {name: camera.device_tensors() for name, camera in cameras.items()}
        moved = to_device_together([depth, intrinsics, pose] + [t for p in parts.values() for t in p], device)
        start = 3
        for name, tensors in parts.items():
            cameras[name] = cameras[name].with_device_tensors(moved[start:start + len(tensors)])
            start += len(tensors)
        return MemoryContext(states=states, depth=moved[0], intrinsics=moved[1], pose=moved[2],
                             host_intrinsics=intrinsics, host_pose=pose, cameras=cameras)

    def memory_cameras(self, depth, intrinsics, pose) -> dict:
        """The grid's constants of this frame batch's read and write (host tensors ``depth`` (B, H, W),
        ``intrinsics``, ``pose``), by stage, for the memories that compute pixel cells: made on the host, before
        the frame goes to the device (:meth:`~detic_memory.memory.grid.GroundGrid.camera_constants`)."""
        grid = getattr(self.memory, "grid", None)
        if grid is None:
            return {}
        cameras = {}
        maps = self.backbone.read_maps(tuple(depth.shape[-2:]))
        if maps is not None:
            size, sizes = maps
            cameras["read"] = grid.camera_constants(intrinsics, pose, size, self.memory.max_depth,
                                                    coordinate_dtype(depth), sizes=sizes)
        write = self.memory_writer.write_camera(self.memory, depth, intrinsics, pose)
        if write is not None:
            cameras["write"] = write
        return cameras

    def forward(self, batched_inputs):
        self.memory_writer.before_forward(self)
        context = self._memory_context(batched_inputs)
        self.frame_context = context
        try:
            with self.backbone.memory_context(context):
                outputs = super().forward(batched_inputs)
        finally:
            self.frame_context = None
        self.memory_writer.after_forward(self, context, batched_inputs, outputs)
        return outputs

    def detections_to_write(self, context: MemoryContext, batched_inputs, outputs):
        """What a frame writes to an object memory: ``(detections, outputs)``, one ``Instances`` per input with
        ``pred_boxes``, ``scores``, ``pred_classes``, ``pred_embeddings`` (the written features) and optionally
        ``pred_masks``, and the model's outputs whose pasted masks the write may take (or None). Here: the frame's
        final detections with their z_o (Eq. 4); GeneralizedRCNN's postprocessing pastes the mask head's masks as
        the write does."""
        return context.detections, outputs if isinstance(self, GeneralizedRCNN) else None

    def object_embeddings(self, roi_heads, features, instances, scored, with_box_features: bool = False):
        """The object embeddings z_o of a batch's final detections
        (:func:`~detic_memory.modeling.object_embeddings.compute_object_embeddings`): a hook, e.g. for a benchmark
        that times or counts this stage on its own."""
        return compute_object_embeddings(roi_heads, features, instances, scored, with_box_features=with_box_features)

    def _attach_object_embeddings(self, roi_heads, inputs, output):
        context = self.frame_context
        if context is None or roi_heads.training:
            return None
        instances = output[0]
        scored = self._scored_box_features.take() if self._scored_box_features is not None else None
        if self.record_box_features:
            z, x = self.object_embeddings(roi_heads, context.features, instances, scored, with_box_features=True)
            for inst, x_i in zip(instances, x):
                inst.pred_box_features = x_i
        else:
            z = self.object_embeddings(roi_heads, context.features, instances, scored)
        for inst, z_i in zip(instances, z):
            inst.pred_embeddings = z_i
        # what the memory writes, at the input resolution: the base model's postprocessing scales and clips its
        # output boxes in place (detector_postprocess), which would otherwise move these to the output resolution
        context.detections = [_with_own_boxes(inst) for inst in instances]
        return None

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
        self.memory_store = type(kept)(self.memory, persist=kept.persist, dtype=kept.dtype)
        try:
            yield self.memory_store
        finally:
            self.memory_store = kept


def embodied_class(meta_arch: type, embodied: type = None) -> type:
    """The subclass of ``embodied`` (:class:`EmbodiedDetector` or a subclass of it) and ``meta_arch``, made once
    per pair: ``Embodied<X>`` for EmbodiedDetector, ``<Prefix>Embodied<X>`` for a subclass ``<Prefix>EmbodiedDetector``."""
    embodied = EmbodiedDetector if embodied is None else embodied
    if issubclass(meta_arch, EmbodiedDetector):
        raise ValueError(f"{meta_arch.__name__} is already embodied")
    if not (isinstance(embodied, type) and issubclass(embodied, EmbodiedDetector)) or embodied._wraps is not None:
        raise TypeError(f"{embodied!r} is not EmbodiedDetector or a registered subclass of it")
    key = (embodied, meta_arch)
    if key not in _CLASSES:
        prefix = embodied.__name__[: -len("Detector")] if embodied.__name__.endswith("Detector") else embodied.__name__
        _CLASSES[key] = type(
            f"{prefix}{meta_arch.__name__}",
            (embodied, meta_arch),
            {"__module__": embodied.__module__, "_wraps": meta_arch,
             "__doc__": f"{meta_arch.__name__} with spatial memory ({embodied.__name__})."},
        )
    return _CLASSES[key]


# ----------------------------------------------------------------------------------------------------------------
# Which configs build an embodied model

EMBODIED_META_ARCHITECTURE = "EmbodiedDetector"


def is_embodied_meta_architecture(name: str) -> bool:
    """Whether ``name`` is ``EmbodiedDetector`` or another registered subclass of it (e.g. a benchmark's)."""
    if name == EMBODIED_META_ARCHITECTURE:
        return True
    registered = META_ARCH_REGISTRY.get(name) if name in META_ARCH_REGISTRY else None
    return isinstance(registered, type) and issubclass(registered, EmbodiedDetector)


def memory_enabled(cfg) -> bool:
    """True when ``cfg`` builds a model with memory: ``MODEL.META_ARCHITECTURE EmbodiedDetector`` (or a registered
    subclass of it), or the tools' shorthand ``MODEL.MEMORY.ENABLED True``."""
    if is_embodied_meta_architecture(cfg.MODEL.META_ARCHITECTURE):
        return True
    return "MEMORY" in cfg.MODEL and bool(cfg.MODEL.MEMORY.ENABLED)


def base_meta_architecture(cfg) -> str:
    """The name of the meta-architecture an embodied model of ``cfg`` wraps."""
    if not is_embodied_meta_architecture(cfg.MODEL.META_ARCHITECTURE):
        return cfg.MODEL.META_ARCHITECTURE
    if "MEMORY" not in cfg.MODEL:
        raise KeyError(
            f"MODEL.META_ARCHITECTURE={cfg.MODEL.META_ARCHITECTURE!r} needs detic_memory's config keys: call "
            "detic_memory.add_detic_memory_config(cfg) before merging the config file"
        )
    name = cfg.MODEL.MEMORY.BASE_META_ARCHITECTURE
    if not name or is_embodied_meta_architecture(name):
        raise ValueError(
            f"MODEL.MEMORY.BASE_META_ARCHITECTURE={name!r}: name the meta-architecture that EmbodiedDetector makes "
            "embodied, e.g. 'GeneralizedRCNN' or Detic's 'CustomRCNN'"
        )
    return name
