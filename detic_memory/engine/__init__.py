"""Training: the embodied trainer, a launcher that also runs on CPU (gloo), the exact resume of a training, the
precomputed memory of the training scenes, and the paper's checkpoint selection rule. (What runs a trained model on a
robot is :mod:`detic_memory.runtime`; the config of a run, :func:`detic_memory.config.load_config`.)"""
from .checkpoint_selection import read_eval_records, select_checkpoint
from .hooks import ProgressBarHook
from .launch import create_ddp_model, launch
from .precompute import memory_reading_disabled, precompute_memory
from .setup import setup
from .trainer import (
                      EmbodiedTrainer,
                      build_embodied_optimizer,
                      evaluation_memory,
                      memory_parameter_names,
                      train_in_process,
                      unwrap_model,
)

__all__ = [
    "EmbodiedTrainer",
    "ProgressBarHook",
    "build_embodied_optimizer",
    "create_ddp_model",
    "evaluation_memory",
    "launch",
    "memory_parameter_names",
    "memory_reading_disabled",
    "precompute_memory",
    "read_eval_records",
    "select_checkpoint",
    "setup",
    "train_in_process",
    "unwrap_model",
]
