"""Exact resumption of an interrupted training: the resumed run ends with the weights an uninterrupted run ends with,
bit for bit.

Detectron2's ``resume_or_load(resume=True)`` restores the weights, the optimizer, the LR scheduler and the iteration,
but not the random number generators nor the data loader's place in its stream, so a resumed run draws other
proposals and other episodes than the run it continues. :class:`ExactResumeHook` saves, every ``period``
iterations, everything a step depends on:

- the model and every checkpointable of the trainer's checkpointer (optimizer, scheduler, hooks, AMP's grad scaler),
  as Detectron2's checkpoints hold them;
- the states of the generators of torch (CPU and every CUDA device), NumPy and Python's ``random``;
- the iteration, from which the episode sampler (:class:`~detic_memory.data.samplers.EpisodeBatchSampler`, seeded on
  its own) is fast-forwarded: it draws and drops the batches of the iterations done, without loading a frame.

Files in ``OUTPUT_DIR``: ``resume_<iteration>.pth`` (written atomically; the previous one is removed once the new one
is in place) and ``resume.json`` (which file, its iteration, the digest of the config the run started with, the
seconds trained so far). Both are removed when the training finishes.

A training is resumable (:func:`resumable`) when nothing outside these states changes between steps: one process,
the data loaded in it (``DATALOADER.NUM_WORKERS`` 0: workers' seeds would differ) by the episode sampler, and no
memory written in training (MAMBA's banks, or another package's keys: :func:`register_resume_check`), whose contents
no checkpoint holds.
"""
import hashlib
import json
import os
import random
import time
from typing import Callable, Dict, List, Optional

import numpy as np
import torch
from detectron2.engine import HookBase
from detectron2.utils import comm

from ..config import MAMBA_TYPES
from ..data.samplers import EpisodeBatchSampler
from ..io import atomic_write, atomic_write_json
from ..modeling import memory_enabled

__all__ = ["ExactResumeHook", "register_resume_check", "resumable", "resume_point", "resume_training", "rng_states", "set_rng_states",
           "RESUME_FILE"]

RESUME_FILE = "resume.json"


def config_digest(config_text: str) -> str:
    return hashlib.sha1(config_text.encode()).hexdigest()


def rng_states() -> Dict:
    """The states of every generator a training step draws from (the global ones), as tensors, numbers and lists
    (what ``torch.load(weights_only=True)`` reads)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    states = {"torch": torch.get_rng_state(),
              "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                        "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
              "python": {"version": int(version), "internal": list(internal), "gauss_next": gauss_next}}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: Dict) -> None:
    """Set the generators to ``states`` (:func:`rng_states`)."""
    torch.set_rng_state(states["torch"])
    n = states["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = states["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss_next"]))
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


_RESUME_CHECKS: List[Callable] = []


def register_resume_check(check: Callable) -> Callable:
    """Add ``check`` (``cfg -> None``, or why the training of ``cfg`` cannot be resumed exactly) to those
    :func:`resumable` asks: a package whose config keys make a training keep state that no checkpoint holds (e.g. a
    memory written in training) registers one. Returns ``check``; registering it again changes nothing."""
    if check not in _RESUME_CHECKS:
        _RESUME_CHECKS.append(check)
    return check


def resumable(cfg) -> Optional[str]:
    """None when ``cfg``'s training can be resumed exactly, else why not (for the log): one process without
    data-loading workers, no MAMBA banks, and every check of :func:`register_resume_check` passing."""
    if comm.get_world_size() > 1:
        return f"a distributed run of {comm.get_world_size()} workers (each worker's generators are not saved)"
    if int(cfg.DATALOADER.NUM_WORKERS) != 0:
        return f"DATALOADER.NUM_WORKERS is {cfg.DATALOADER.NUM_WORKERS} (the workers' seeds are not restored)"
    memory = cfg.MODEL.get("MEMORY")
    if memory is not None and memory_enabled(cfg) and memory.get("TYPE") in MAMBA_TYPES:
        return "MAMBA's banks are filled in training and no checkpoint holds them"
    for check in _RESUME_CHECKS:
        why_not = check(cfg)
        if why_not:
            return why_not
    return None


def _episode_sampler(trainer):
    """The trainer's episode sampler, or None (another loader)."""
    inner = getattr(trainer, "_trainer", trainer)
    loader = getattr(inner, "data_loader", None)
    sampler = getattr(loader, "batch_sampler", None)
    return sampler if isinstance(sampler, EpisodeBatchSampler) else None


class ExactResumeHook(HookBase):
    """Every ``period`` iterations (not at the last), save what :func:`resume_training` needs to go on exactly.

    Register it after every other hook (``trainer.register_hooks`` appends), so that the evaluation and the metrics
    of the iteration are written before the state that follows them is saved."""

    def __init__(self, period: int, config_text: str, start_weights_mtime: Optional[float] = None,
                 seconds_before: float = 0.0, note: Optional[Dict] = None):
        if period < 1:
            raise ValueError(f"ExactResumeHook: period must be >= 1, got {period}")
        self.period = int(period)
        self.digest = config_digest(config_text)
        self.start_weights_mtime = start_weights_mtime
        self.seconds_before = float(seconds_before)
        self.note = dict(note or {})  # kept in resume.json as the caller gave it (e.g. the code's commits)
        self._started = None

    def before_train(self):
        if _episode_sampler(self.trainer) is None:
            raise ValueError("ExactResumeHook needs the episode loader (EpisodeBatchSampler) to fast-forward it")
        self._started = time.perf_counter()

    def after_step(self):
        done = self.trainer.iter + 1
        if done % self.period or done >= self.trainer.max_iter:
            return
        folder = self.trainer.checkpointer.save_dir
        name = f"resume_{self.trainer.iter:07d}.pth"
        checkpointer = self.trainer.checkpointer
        data = {"model": checkpointer.model.state_dict()}
        for key, obj in checkpointer.checkpointables.items():
            data[key] = obj.state_dict()
        data["iteration"] = self.trainer.iter
        data["rng"] = rng_states()
        atomic_write(os.path.join(folder, name), lambda f: torch.save(data, f))
        previous = _read(folder)
        atomic_write_json(os.path.join(folder, RESUME_FILE), {
            "checkpoint": name, "iteration": self.trainer.iter, "config_sha1": self.digest,
            "weights_mtime": self.start_weights_mtime,
            "seconds": round(self.seconds_before + time.perf_counter() - self._started, 1), "note": self.note})
        if previous and previous.get("checkpoint") != name:
            _remove(os.path.join(folder, previous["checkpoint"]))

    def after_train(self):
        if self.trainer.iter >= self.trainer.max_iter:  # finished (Detectron2 counts past the last): nothing to resume
            folder = self.trainer.checkpointer.save_dir
            previous = _read(folder)
            if previous:
                _remove(os.path.join(folder, previous["checkpoint"]))
            _remove(os.path.join(folder, RESUME_FILE))


def _read(folder: str) -> Optional[Dict]:
    path = os.path.join(folder, RESUME_FILE)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            record = json.load(f)
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) and "checkpoint" in record else None


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def resume_point(folder: str, config_text: str, start_weights_mtime: Optional[float] = None) -> Optional[Dict]:
    """``resume.json`` of ``folder`` when it was written by a training of exactly ``config_text`` from starting
    weights of modification time ``start_weights_mtime`` and its checkpoint is there; else None (train from the
    start)."""
    record = _read(folder)
    if record is None or record.get("config_sha1") != config_digest(config_text):
        return None
    if record.get("weights_mtime") != start_weights_mtime:
        return None
    if not os.path.isfile(os.path.join(folder, record["checkpoint"])):
        return None
    return record


def resume_training(trainer, point: Dict) -> None:
    """Load ``point`` (:func:`resume_point`) into ``trainer`` (built, its hooks registered, not yet trained): the
    weights and the trainer's states, the iteration to start from, the sampler's place and the generators."""
    path = os.path.join(trainer.checkpointer.save_dir, point["checkpoint"])
    rest = trainer.checkpointer.load(path)  # the model and every checkpointable; returns what is left
    if "rng" not in rest or "iteration" not in rest:
        raise ValueError(f"{path}: not a resume checkpoint (no 'rng' or 'iteration')")
    trainer.start_iter = int(rest["iteration"]) + 1
    sampler = _episode_sampler(trainer)
    if sampler is None:
        raise ValueError("resume_training needs the episode loader (EpisodeBatchSampler) to fast-forward it")
    sampler.skip_batches(trainer.start_iter)
    set_rng_states(rest["rng"])
