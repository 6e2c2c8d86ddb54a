"""``EmbodiedTrainer``: Detectron2's ``DefaultTrainer`` for embodied detection.

What it changes, and nothing else:

- the model is :func:`detic_memory.build_model` (the config's own model; wrapped with memory when
  ``MODEL.MEMORY.ENABLED``);
- training batches are whole episodes in frame order (:func:`build_embodied_train_loader`), test loaders walk
  each scene under ``TEST.MEMORY_PROTOCOL`` and mark where memory starts afresh (:func:`build_embodied_test_loader`);
- datasets of evaluator type ``embodied_ap50`` are scored by :class:`EmbodiedAP50Evaluator`;
- the optimizer gives the memory layers (``W_m``, the pixel memory's GRU) the learning rate
  ``SOLVER.BASE_LR * SOLVER.MEMORY_LR_FACTOR`` (the paper: 1e-5 base, 1e-4 memory), and with
  ``SOLVER.MEMORY_ONLY_ITERS`` N > 0 trains only them for the first N iterations (the base frozen);
- ``MODEL.MEMORY.PRECOMPUTED_PATH`` (from ``tools/precompute_memory.py``) is loaded before training, so the
  training frames read their scene's memory as written by the base detector (Section V.A);
- evaluation runs on a memory store of its own, so it never disturbs the training scenes' memory;
- DDP also works on CPU (``gloo``; see :mod:`detic_memory.engine.launch`).
"""
import contextlib
import logging
import os
import time
import weakref
from typing import Dict, List, Optional

import torch
from detectron2.checkpoint import DetectionCheckpointer
from detectron2.data import build_detection_train_loader
from detectron2.engine import AMPTrainer, DefaultTrainer, SimpleTrainer
from detectron2.solver.build import get_default_optimizer_params
from detectron2.utils import comm
from detectron2.utils.logger import setup_logger

from ..data import EmbodiedDatasetMapper, build_dataset_mapper, build_embodied_test_loader, build_embodied_train_loader
from ..evaluation import build_embodied_evaluator
from ..modeling import build_model, memory_enabled
from .launch import create_ddp_model

__all__ = ["EmbodiedTrainer", "build_embodied_optimizer", "evaluation_memory", "memory_parameter_names",
           "train_in_process", "unwrap_model", "with_gradient_clipping"]

logger = logging.getLogger(__name__)

# Parameters of the memory layers inside a MemoryBackbone (named by its attributes).
MEMORY_PARAMETER_PREFIXES = ("backbone.memory_proj.", "backbone.memory.")


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    """The model inside a ``DistributedDataParallel`` wrapper (or the model itself)."""
    return model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model


def memory_parameter_names(model: torch.nn.Module) -> List[str]:
    """Names of the trainable memory-layer parameters (empty for a model without memory)."""
    return [n for n, p in unwrap_model(model).named_parameters()
            if p.requires_grad and n.startswith(MEMORY_PARAMETER_PREFIXES)]


def with_gradient_clipping(cfg, optimizer_class):
    """``optimizer_class`` whose ``step()`` first clips gradients as ``SOLVER.CLIP_GRADIENTS`` says, with
    Detectron2's meaning ("value": each element to +-CLIP_VALUE; "norm": each parameter's gradient to norm
    CLIP_VALUE), skipping parameters without a gradient in this step.

    Detectron2 0.6's own wrapper clips parameter by parameter and fails under current PyTorch on a parameter
    whose ``grad`` is None (an empty foreach list), which the pixel memory's GRU is in its first step.
    """
    clip = cfg.SOLVER.CLIP_GRADIENTS
    if not clip.ENABLED:
        return optimizer_class
    kind, value, norm_type = str(clip.CLIP_TYPE), float(clip.CLIP_VALUE), float(clip.NORM_TYPE)
    if kind not in ("value", "norm"):
        raise ValueError(f"SOLVER.CLIP_GRADIENTS.CLIP_TYPE={kind!r}: expected 'value' or 'norm'")

    def step(self, closure=None):
        params = [p for group in self.param_groups for p in group["params"] if p.grad is not None]
        if kind == "value" and params:
            torch.nn.utils.clip_grad_value_(params, value)
        elif kind == "norm":
            for p in params:
                torch.nn.utils.clip_grad_norm_(p, value, norm_type)
        return optimizer_class.step(self, closure)

    return type(optimizer_class.__name__ + "WithGradientClipping", (optimizer_class,), {"step": step})


def build_embodied_optimizer(cfg, model: torch.nn.Module) -> torch.optim.Optimizer:
    """Detectron2's optimizer (norm/bias rules, gradient clipping) with memory layers at ``MEMORY_LR_FACTOR`` x lr.

    ``SOLVER.OPTIMIZER`` (Detic's key): "SGD" (default; the paper) or "ADAMW".

    The learning-rate schedule multiplies every group's own initial lr, so the ratio holds throughout.
    """
    memory_names = set(memory_parameter_names(model))
    memory_params = {id(p) for n, p in unwrap_model(model).named_parameters() if n in memory_names}
    groups = get_default_optimizer_params(
        model,
        base_lr=cfg.SOLVER.BASE_LR,
        weight_decay_norm=cfg.SOLVER.WEIGHT_DECAY_NORM,
        bias_lr_factor=cfg.SOLVER.BIAS_LR_FACTOR,
        weight_decay_bias=cfg.SOLVER.WEIGHT_DECAY_BIAS,
    )
    factor = float(cfg.SOLVER.MEMORY_LR_FACTOR)
    split = []  # Detectron2 merges parameters of equal settings into one group: take the memory ones out
    for group in groups:
        base = [p for p in group["params"] if id(p) not in memory_params]
        memory = [p for p in group["params"] if id(p) in memory_params]
        if base:
            split.append(dict(group, params=base, memory_layer=False))
        if memory:
            split.append(dict(group, params=memory, lr=group["lr"] * factor, memory_layer=True))
    groups = split
    if memory_names:
        logger.info("Memory layers at lr x %s: %s", factor, sorted(memory_names))
    name = str(cfg.SOLVER.OPTIMIZER).upper()
    if name == "SGD":
        return with_gradient_clipping(cfg, torch.optim.SGD)(
            groups,
            lr=cfg.SOLVER.BASE_LR,
            momentum=cfg.SOLVER.MOMENTUM,
            nesterov=cfg.SOLVER.NESTEROV,
            weight_decay=cfg.SOLVER.WEIGHT_DECAY,
        )
    if name == "ADAMW":
        return with_gradient_clipping(cfg, torch.optim.AdamW)(
            groups, lr=cfg.SOLVER.BASE_LR, weight_decay=cfg.SOLVER.WEIGHT_DECAY
        )
    raise ValueError(f"SOLVER.OPTIMIZER={cfg.SOLVER.OPTIMIZER!r}: expected 'SGD' or 'ADAMW'")


def evaluation_memory(model):
    """Context for an evaluation walk: a fresh memory store of the model's own (its streams, e.g. the
    training scenes' precomputed memory, come back afterwards), yielded; for a model without memory, nothing."""
    inner = unwrap_model(model)
    return inner.isolated_memory() if hasattr(inner, "isolated_memory") else contextlib.nullcontext()


class EmbodiedTrainer(DefaultTrainer):
    """``DefaultTrainer`` for embodied detection (see the module docstring)."""

    def __init__(self, cfg):
        # DefaultTrainer.__init__, with a DDP wrapper that also works for CPU models.
        super(DefaultTrainer, self).__init__()
        if not logging.getLogger("detectron2").isEnabledFor(logging.INFO):
            setup_logger()
        cfg = DefaultTrainer.auto_scale_workers(cfg, comm.get_world_size())
        model = self.build_model(cfg)
        self.load_precomputed_memory(cfg, model)
        optimizer = self.build_optimizer(cfg, model)
        data_loader = self.build_train_loader(cfg)
        model = create_ddp_model(model, broadcast_buffers=False)
        self._trainer = (AMPTrainer if cfg.SOLVER.AMP.ENABLED else SimpleTrainer)(model, data_loader, optimizer)
        self.scheduler = self.build_lr_scheduler(cfg, optimizer)
        self.checkpointer = DetectionCheckpointer(model, cfg.OUTPUT_DIR, trainer=weakref.proxy(self))
        self.start_iter = 0
        self.max_iter = cfg.SOLVER.MAX_ITER
        self.cfg = cfg
        self.register_hooks(self.build_hooks())

    def state_dict(self):
        """The trainer's state for checkpoints: the iteration and the hooks' states (Detectron2's), and the inner
        trainer's optimizer (and AMP's grad scaler), without which a resumed run would restart Adam's moments."""
        state = super().state_dict()
        state["_trainer"] = self._trainer.state_dict()
        return state

    def load_state_dict(self, state_dict):
        super().load_state_dict(state_dict)
        if "_trainer" in state_dict:  # checkpoints saved without it resume the weights and the schedule alone
            self._trainer.load_state_dict(state_dict["_trainer"])

    #: the embodied class its models are built as (:func:`detic_memory.build_model`'s ``embodied``): None, the one
    #: the config names; a trainer subclass may name a registered subclass of EmbodiedDetector
    embodied_class = None

    @classmethod
    def build_model(cls, cfg):
        model = build_model(cfg, embodied=cls.embodied_class)
        logger.info("Model: %s (%.2f M parameters)", type(model).__name__,
                    sum(p.numel() for p in model.parameters()) / 1e6)
        return model

    @staticmethod
    def load_precomputed_memory(cfg, model):
        """Load ``MODEL.MEMORY.PRECOMPUTED_PATH`` into the model's memory store (when memory is on)."""
        path = cfg.MODEL.MEMORY.PRECOMPUTED_PATH if "MEMORY" in cfg.MODEL else ""
        if not path:
            return
        if not memory_enabled(cfg):
            raise ValueError(f"MODEL.MEMORY.PRECOMPUTED_PATH={path!r} is set but memory is off (set "
                             "MODEL.MEMORY.ENABLED True or MODEL.META_ARCHITECTURE EmbodiedDetector)")
        if not os.path.isfile(path):
            raise FileNotFoundError(f"MODEL.MEMORY.PRECOMPUTED_PATH: no memory file at {path!r} "
                                    "(make it with tools/precompute_memory.py)")
        unwrap_model(model).load_memory(path)
        logger.info("Loaded the precomputed memory of %d streams from %s", len(unwrap_model(model).memory_store), path)

    @classmethod
    def build_optimizer(cls, cfg, model):
        return build_embodied_optimizer(cfg, model)

    def build_hooks(self):
        hooks = super().build_hooks()
        warmup = int(self.cfg.SOLVER.MEMORY_ONLY_ITERS)
        if warmup > 0:
            from .hooks import FrozenBaseWarmupHook

            hooks.insert(0, FrozenBaseWarmupHook(warmup))
        return hooks

    @classmethod
    def build_train_loader(cls, cfg):
        mapper = build_dataset_mapper(cfg, True)
        if isinstance(mapper, EmbodiedDatasetMapper):
            return build_embodied_train_loader(cfg, mapper=mapper)
        return build_detection_train_loader(cfg, mapper=mapper)

    @classmethod
    def build_test_loader(cls, cfg, dataset_name):
        return build_embodied_test_loader(cfg, dataset_name)

    @classmethod
    def build_evaluator(cls, cfg, dataset_name, output_folder=None):
        return build_embodied_evaluator(cfg, dataset_name, output_folder)

    @classmethod
    def test(cls, cfg, model, evaluators=None) -> Dict:
        """``DefaultTrainer.test`` on a fresh memory store (memory on) that is dropped afterwards."""
        with evaluation_memory(model):
            return super().test(cfg, model, evaluators)


def train_in_process(cfg, description: str = "train", trainer_class=None, resume_every: int = 0,
                     resume_note: Optional[Dict] = None):
    """Train ``cfg`` here, as ``tools/train_net.py`` does on one process, with a progress bar: ``config.yaml``
    written (atomically) to ``OUTPUT_DIR``, the RNGs seeded with ``cfg.SEED`` (the same episodes in the same order
    every run). ``trainer_class``: :class:`EmbodiedTrainer` or a subclass of it.

    ``resume_every`` > 0 saves the training's whole state every that many iterations
    (:class:`~detic_memory.engine.resume.ExactResumeHook`) and, when ``OUTPUT_DIR`` holds such a state of this very
    config from the same starting weights, goes on from it: the final weights are those of an uninterrupted run, bit
    for bit. A config that cannot be resumed exactly (:func:`~detic_memory.engine.resume.resumable`) trains from the
    start, saving no state. ``resume_note`` (optional): a dict the saved states carry (``note`` of resume.json).
    Returns (the trained model, seconds of
    training, those before a resumption included)."""
    from detectron2.utils.env import seed_all_rng

    from ..io import atomic_write
    from .hooks import ProgressBarHook
    from .resume import ExactResumeHook, resumable, resume_point, resume_training

    point, before = None, 0.0
    if resume_every > 0:
        why_not = resumable(cfg)
        if why_not:
            logger.info("%s: not resumable (%s); trains from the start without resume states", description, why_not)
            resume_every = 0
        else:
            weights = cfg.MODEL.WEIGHTS
            weights_mtime = os.path.getmtime(weights) if weights and os.path.isfile(weights) else None
            point = resume_point(cfg.OUTPUT_DIR, cfg.dump(), weights_mtime)
            before = float(point["seconds"]) if point else 0.0
    atomic_write(os.path.join(cfg.OUTPUT_DIR, "config.yaml"), lambda f: f.write(cfg.dump().encode()))
    seed_all_rng(cfg.SEED)
    trainer = (trainer_class or EmbodiedTrainer)(cfg)
    trainer.register_hooks([ProgressBarHook(description)])
    if resume_every > 0:  # last: it saves what follows the iteration's evaluation and metrics
        trainer.register_hooks([ExactResumeHook(resume_every, cfg.dump(), weights_mtime, before, resume_note)])
    trainer.resume_or_load(resume=False)
    if point is not None:
        logger.info("%s: resuming after iteration %d from %s", description, point["iteration"],
                    os.path.join(cfg.OUTPUT_DIR, point["checkpoint"]))
        resume_training(trainer, point)
    start = time.perf_counter()
    trainer.train()
    return trainer.model, before + time.perf_counter() - start
