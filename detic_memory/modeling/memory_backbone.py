"""``MemoryBackbone``: any Detectron2 backbone whose features are enhanced by a spatial memory (Eq. 8).

    z_e = z_p + lambda * W_m z_m

``z_p`` are the base backbone's features on the enhanced levels, ``z_m`` the egocentric memory
features read for the same frame (``memory.read``), and ``W_m`` a linear projection (a 1x1 convolution
without bias, d2 -> d1) shared by all levels: pixels whose cell holds no memory (unseen, empty, or
invalid depth) are left exactly as the base computed them.

For an FPN, the levels its top block computes (P6/P7, or the max-pooled P6 of Faster R-CNN) are
computed from the *enhanced* input level when that level is enhanced (e.g. CenterNet2's P6 from P5),
exactly as the base FPN would; a top block fed by a bottom-up feature (RetinaNet's P6 from C5) stays
as in the base. By default every level but the top block's is enhanced.

The geometry of the frame (depth, intrinsics, pose) and the memory states are given per forward pass
through :meth:`MemoryBackbone.memory_context`; :class:`~detic_memory.modeling.EmbodiedDetector` does
that. Without a context the backbone returns the base features unchanged.

Under autocast the memory is read in full precision and ``W_m z_m`` cast to the dtype of the level it is added to
(:mod:`~detic_memory.modeling.precision`).

``MemoryBackbone`` is registered in ``BACKBONE_REGISTRY`` so that the name is understood in configs: inside an
embodied model ``MODEL.BACKBONE.NAME MemoryBackbone`` with ``MODEL.MEMORY.BASE_BACKBONE X`` is the same model as
``MODEL.BACKBONE.NAME X``; under any other meta-architecture building it from the registry is an error that says
what to set (it would otherwise run silently as the plain backbone).

Checkpoints: the base backbone is the submodule ``base``; a checkpoint of the base model (keys
``backbone.*``) is mapped onto ``backbone.base.*`` when loaded, so only the memory's own parameters
(``memory_proj`` and, for the pixel memory, ``memory``) are reported missing.
"""
import contextlib
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import torch
from detectron2.config import configurable
from detectron2.modeling import BACKBONE_REGISTRY, Backbone
from detectron2.structures import Instances
from torch import nn

from .precision import full_precision

__all__ = ["MemoryBackbone", "MemoryContext", "default_memory_levels", "resolve_memory_levels", "pad_depth"]


def pad_depth(depth: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``depth`` (..., H, W) padded at the right and bottom to (height, width) with zeros (no return); the
    intrinsics stay those of the unpadded image."""
    dh, dw = depth.shape[-2:]
    if (dh, dw) == (height, width):
        return depth
    return nn.functional.pad(depth, (0, width - dw, 0, height - dh))


@dataclass
class MemoryContext:
    """What one forward pass of a :class:`MemoryBackbone` needs, and what it leaves behind.

    ``depth`` (B, Hp, Wp) is aligned with the padded image batch the backbone sees (padding is
    invalid depth); ``intrinsics`` (B, 3, 3) are for that padded size (padding at the right and
    bottom does not change them); ``pose`` (B, 4, 4) camera-to-world; ``states`` one MemoryState per
    batch element.
    """

    states: Sequence
    depth: torch.Tensor
    intrinsics: torch.Tensor
    pose: torch.Tensor
    # the frames' intrinsics and poses where they arrived (the host), and the grid's constants made from them for
    # the read ("read") and the write ("write") (:meth:`~detic_memory.memory.grid.GroundGrid.camera_constants`),
    # uploaded with the depth: the memories use them where they match the maps they compute
    host_intrinsics: Optional[torch.Tensor] = None
    host_pose: Optional[torch.Tensor] = None
    cameras: Dict[str, object] = field(default_factory=dict)

    def camera_numbers(self):
        """(intrinsics, pose) where they arrived (the host) when the context has both, else the device's: what the
        memories derive their constants from."""
        if self.host_intrinsics is not None and self.host_pose is not None:
            return self.host_intrinsics, self.host_pose
        return self.intrinsics, self.pose
    # filled by the forward pass
    projected_memory: Dict[str, torch.Tensor] = field(default_factory=dict)  # W_m z_m per level
    base_features: Dict[str, torch.Tensor] = field(default_factory=dict)  # z_p per level
    features: Dict[str, torch.Tensor] = field(default_factory=dict)  # the backbone's output
    # at inference, the final detections of each input (with pred_embeddings, at the input's resolution), set by
    # the embodied model's hook on its ROI heads
    detections: Optional[List[Instances]] = None


def default_memory_levels(backbone: Backbone) -> List[str]:
    """Levels enhanced by default: every output but those computed by an FPN top block."""
    names = list(backbone.output_shape().keys())
    top_block = getattr(backbone, "top_block", None)
    if top_block is not None:
        names = names[: len(names) - int(getattr(top_block, "num_levels", 0))]
    return names


def resolve_memory_levels(backbone: Backbone, in_features: Optional[Sequence[str]] = None):
    """(levels, channels): the levels to enhance (``in_features`` or the default) and their common width d1."""
    shapes = backbone.output_shape()
    levels = list(in_features) if in_features else default_memory_levels(backbone)
    unknown = [f for f in levels if f not in shapes]
    if unknown:
        raise ValueError(f"MODEL.MEMORY.IN_FEATURES {unknown} are not outputs of the backbone ({list(shapes)})")
    channels = {shapes[f].channels for f in levels}
    if len(channels) != 1:
        raise ValueError(
            f"MODEL.MEMORY.IN_FEATURES {levels} have different channel counts {sorted(channels)}; "
            "one W_m projection needs levels of equal width"
        )
    return levels, channels.pop()


class MemoryBackbone(Backbone):
    """A base backbone plus ``lambda * W_m z_m`` on the configured levels (the spatial memories), or with each level
    enhanced by attention over its feature bank (MAMBA: the attention's residual scaled by lambda, 1 by default)."""

    @configurable
    def __init__(
        self,
        *,
        base: Backbone,
        memory: nn.Module,
        in_features: Optional[Sequence[str]] = None,
        weight: float,
        proj_init: str = "zeros",
    ):
        super().__init__()
        self.base = base
        self.memory = memory
        self.weight = float(weight)
        self.in_features, self.pixel_dim = resolve_memory_levels(base, in_features)
        # MAMBA enhances each level by attention over its bank (its own layers); the spatial memories add W_m z_m
        self.attends = hasattr(memory, "enhance_pixels")
        if not self.attends:
            # W_m (Eq. 8): the only new parameters of the object memories.
            self.memory_proj = nn.Conv2d(memory.out_dim, self.pixel_dim, kernel_size=1, bias=False)
            if proj_init == "zeros":
                nn.init.zeros_(self.memory_proj.weight)
            elif proj_init == "xavier":
                nn.init.xavier_uniform_(self.memory_proj.weight)
            else:
                raise ValueError(f"MODEL.MEMORY.PROJ_INIT={proj_init!r}: expected 'zeros' or 'xavier'")
        self._context: Optional[MemoryContext] = None

        top_block = getattr(base, "top_block", None)
        if top_block is not None and getattr(top_block, "in_feature", None) in self.in_features:
            top_block.register_forward_pre_hook(self._enhance_top_block_input)
        self._register_load_state_dict_pre_hook(self._map_base_checkpoint_keys)

    @classmethod
    def from_config(cls, cfg, input_shape):
        # Built from the registry (MODEL.BACKBONE.NAME 'MemoryBackbone'): only the embodied model can give it the
        # frame's geometry and memory states. Inside EmbodiedDetector the name is resolved before the backbone is
        # built; any other meta-architecture would run it as a plain backbone, so it is refused.
        raise ValueError(
            "MODEL.BACKBONE.NAME='MemoryBackbone' reads memory only inside an embodied model, and "
            f"MODEL.META_ARCHITECTURE={cfg.MODEL.META_ARCHITECTURE!r} is not one. Set MODEL.META_ARCHITECTURE "
            "'EmbodiedDetector' and MODEL.MEMORY.BASE_META_ARCHITECTURE to your meta-architecture (or build with "
            "detic_memory.build_model and MODEL.MEMORY.ENABLED True); MODEL.BACKBONE.NAME can then stay your own "
            "backbone, which the embodied model wraps"
        )

    # ----------------------------------------------------------------------------- Backbone API
    def output_shape(self):
        return self.base.output_shape()

    @property
    def size_divisibility(self) -> int:
        return self.base.size_divisibility

    @property
    def padding_constraints(self):
        return getattr(self.base, "padding_constraints", {})

    # ----------------------------------------------------------------------------- memory
    @contextlib.contextmanager
    def memory_context(self, context: MemoryContext):
        """Use ``context``'s geometry and states for the forward passes inside the ``with`` block."""
        previous, self._context = self._context, context
        try:
            yield context
        finally:
            self._context = previous

    def read_maps(self, image_size):
        """What the memory read of a padded image batch of ``image_size`` (H, W) computes: the size of the depth it
        reads and the maps it reads at, ``((grid_h, grid_w), [(h, w), ...])``; None for MAMBA, which reads no
        map ahead.

        Feature pixel u' of a stride-s level is centred at image coordinate s (u' + 0.5) - 0.5 (the convention of
        Detectron2's aligned ROIAlign). The memory reads a map of size (h, w) of an (H, W) depth image at the
        centres of an even resampling, (u' + 0.5) W / w - 0.5, which is that only when W = s w: so it reads a depth
        padded (no return) to a multiple of every stride, and each map's first (h, w) pixels are kept. Images
        already padded to such a multiple (an FPN's size divisibility) read as they are."""
        if self.attends:
            return None
        height, width = int(image_size[0]), int(image_size[1])
        shapes = self.base.output_shape()
        strides = [int(shapes[f].stride) for f in self.in_features]
        step = math.lcm(*strides)
        grid_h, grid_w = -(-height // step) * step, -(-width // step) * step
        return (grid_h, grid_w), [(grid_h // s, grid_w // s) for s in strides]

    def _read_memory(self, context: MemoryContext, image_size):
        if self.attends:  # nothing to read ahead: each level attends over its bank as it is enhanced
            return
        height, width = image_size
        dh, dw = context.depth.shape[-2:]
        if (dh, dw) != (height, width):
            if dh > height or dw > width:
                raise ValueError(f"depth of shape {(dh, dw)} is larger than the padded image batch {(height, width)}")
            # the image batch was padded further (e.g. a square padding constraint): padding is no return
            context.depth = pad_depth(context.depth, height, width)
        shapes = self.base.output_shape()
        sizes = [(-(-height // s), -(-width // s)) for s in (int(shapes[f].stride) for f in self.in_features)]
        (grid_h, grid_w), maps = self.read_maps((height, width))
        depth = pad_depth(context.depth, grid_h, grid_w)
        # W_m z_m, W_m applied once per memory cell the frame sees (not per feature pixel)
        weight = self.memory_proj.weight.view(self.memory_proj.out_channels, self.memory_proj.in_channels)
        with full_precision(depth.device):  # under autocast too: the states' dtype, float32 sums
            maps = self.memory.read_projected(context.states, depth, *context.camera_numbers(), maps, weight,
                                              camera=context.cameras.get("read"))
        context.projected_memory = {f: m[..., :h, :w] for f, m, (h, w) in zip(self.in_features, maps, sizes)}

    def _enhance(self, name: str, z_p: torch.Tensor) -> torch.Tensor:
        context = self._context
        context.base_features[name] = z_p
        if self.attends:  # MAMBA: z_p + lambda attention(z_p, the level's bank), image by image
            enhanced = torch.stack([self.memory.enhance_pixels(st, name, z_p[b]).to(z_p.dtype)
                                    for b, st in enumerate(context.states)])
            return enhanced if self.weight == 1 else torch.add(z_p, enhanced - z_p, alpha=self.weight)
        projected = context.projected_memory[name].to(dtype=z_p.dtype)
        if projected.shape[-2:] != z_p.shape[-2:]:  # a backbone that rounds its sizes differently
            projected = nn.functional.interpolate(projected, size=z_p.shape[-2:], mode="nearest")
        return torch.add(z_p, projected, alpha=self.weight)

    def _enhance_top_block_input(self, module, args):
        if self._context is None:
            return None
        name = module.in_feature
        enhanced = self._enhance(name, args[0])
        self._context.features[name] = enhanced
        return (enhanced,) + tuple(args[1:])

    def forward(self, x):
        context = self._context
        if context is None:
            return self.base(x)
        context.base_features.clear()
        context.features.clear()
        self._read_memory(context, x.shape[-2:])
        outputs = self.base(x)
        for name in self.in_features:
            if name in context.features:  # already enhanced as the top block's input
                outputs[name] = context.features[name]
            else:
                outputs[name] = self._enhance(name, outputs[name])
        context.features = dict(outputs)
        return outputs

    # ----------------------------------------------------------------------------- checkpoints
    def _map_base_checkpoint_keys(self, state_dict, prefix, *args, **kwargs):
        """Move a base model's ``<prefix><name>`` backbone keys to ``<prefix>base.<name>``."""
        own = ("base.", "memory_proj.", "memory.")
        for key in [k for k in state_dict.keys() if k.startswith(prefix)]:
            rest = key[len(prefix):]
            if not rest.startswith(own):
                state_dict[prefix + "base." + rest] = state_dict.pop(key)


BACKBONE_REGISTRY.register(MemoryBackbone)
