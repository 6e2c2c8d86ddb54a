"""Memory pre-computation, as the paper trains (Section V.A).

The base detector walks each training scene's episodes in order and writes its confident detections
(score > tau_s) into the scene's memory; the final state of every scene is saved to one file. Training with
memory then reads those states (``MODEL.MEMORY.PRECOMPUTED_PATH``) instead of running the base detector online.

"The base detector" is the memory model with lambda = 0 for the duration of the walk: its enhanced features
equal the base features, so with base weights it detects exactly as the base model does, and writes with its
own object embeddings and thresholds.
"""
import contextlib
import logging
import time
from typing import Dict, Sequence

import torch

from ..data import build_embodied_test_loader
from .trainer import unwrap_model

__all__ = ["precompute_memory", "memory_reading_disabled"]

logger = logging.getLogger(__name__)


@contextlib.contextmanager
def memory_reading_disabled(model):
    """lambda = 0 inside the block: the memory is read but adds nothing, so the model is its base detector."""
    backbone = unwrap_model(model).backbone
    weight, backbone.weight = backbone.weight, 0.0
    try:
        yield model
    finally:
        backbone.weight = weight


def precompute_memory(cfg, model, dataset_names: Sequence[str], output_path: str, progress: bool = True) -> Dict:
    """Walk ``dataset_names`` scene by scene (memory persisting over each scene's episodes), write the base
    detector's detections, and save every scene's memory to ``output_path`` (atomically).

    ``model`` is a memory model (``MODEL.MEMORY.ENABLED``) holding base weights. Returns statistics.

    With ``MODEL.MEMORY.PRECOMPUTED_EXCLUDE 'episode'`` the file also holds what each episode wrote (the state at
    its end less the state at its start), so that training can read each scene without the frame's own episode.
    """
    inner = unwrap_model(model)
    if not hasattr(inner, "memory_store"):
        raise ValueError("precompute_memory needs a model with memory: set MODEL.MEMORY.ENABLED True")
    if inner.memory.kind == "implicit_pixel":
        raise ValueError("MODEL.MEMORY.TYPE='implicit_pixel' is trained end to end with its memory written "
                         "online; it has no precomputed memory (train it without MODEL.MEMORY.PRECOMPUTED_PATH)")
    loader = build_embodied_test_loader(cfg, list(dataset_names), protocol="scene")
    frames = len(loader.dataset)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=frames, desc="precompute memory", unit="frame")
    start = time.perf_counter()
    was_training = inner.training
    inner.eval()
    try:
        exclude = str(cfg.MODEL.MEMORY.get("PRECOMPUTED_EXCLUDE", ""))
        with torch.no_grad(), memory_reading_disabled(inner), inner.isolated_memory() as store:
            parts = _EpisodeParts(store) if exclude == "episode" else None
            for batch in loader:
                if parts is not None:
                    parts.before(batch)
                inner(batch)
                if bar is not None:
                    bar.update(len(batch))
            if parts is not None:
                parts.finish()
            store.save(output_path)
            streams = store.stream_ids
            cells = sum(int(store.get(s).num_cells) for s in streams)
    finally:
        inner.train(was_training)
        if bar is not None:
            bar.close()
    stats = {"output": output_path, "datasets": list(dataset_names), "streams": len(streams), "frames": frames,
             "cells": cells, "seconds": round(time.perf_counter() - start, 2)}
    logger.info("Precomputed memory: %s", stats)
    return stats


class _EpisodeParts:
    """Records into ``store.episode_parts`` what each (stream, episode) of a walk wrote: at each episode's first frame
    the stream's state is copied; when the next episode (or the walk's end) comes, the part is the state less that
    copy."""

    def __init__(self, store):
        self.store = store
        self.current = {}  # stream -> (episode, copy of the state at the episode's start, or None: empty)

    def _close(self, stream):
        episode, start = self.current.pop(stream)
        state = self.store.get(stream)
        part = state.clone() if start is None else state.difference(start)
        self.store.episode_parts.setdefault(stream, {})[episode] = part

    def before(self, batch):
        for x in batch:
            stream, episode = x["stream_id"], x.get("episode_id")
            if stream in self.current and self.current[stream][0] == episode and not x.get("memory_reset", False):
                continue
            if stream in self.current:
                self._close(stream)
            if x.get("memory_reset", False) or stream not in self.store:
                self.store.episode_parts.pop(stream, None)
                start = None
            else:
                start = self.store.get(stream).clone()
            self.current[stream] = (episode, start)

    def finish(self):
        for stream in list(self.current):
            self._close(stream)
