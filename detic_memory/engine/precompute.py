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
from typing import Callable, Dict, Optional, Sequence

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


def precompute_memory(cfg, model, dataset_names: Sequence[str], output_path: str, progress: bool = True,
                      mapper=None, walk_observer: Optional[Callable] = None) -> Dict:
    """Walk ``dataset_names`` scene by scene (memory persisting over each scene's episodes), write the base
    detector's detections, and save every scene's memory to ``output_path`` (atomically).

    ``model`` is a memory model (``MODEL.MEMORY.ENABLED``) holding base weights. Returns statistics.

    ``mapper``: the test loader's mapper (default: the config's). ``walk_observer(store)``, when given, returns an
    object whose ``before(batch)`` is called before each batch of the walk and ``finish()`` after the last one,
    before the store is saved (e.g. to record what each episode wrote).
    """
    inner = unwrap_model(model)
    if not hasattr(inner, "memory_store"):
        raise ValueError("precompute_memory needs a model with memory: set MODEL.MEMORY.ENABLED True")
    if inner.memory.kind == "implicit_pixel":
        raise ValueError("MODEL.MEMORY.TYPE='implicit_pixel' is trained end to end with its memory written "
                         "online; it has no precomputed memory (train it without MODEL.MEMORY.PRECOMPUTED_PATH)")
    loader = build_embodied_test_loader(cfg, list(dataset_names), mapper=mapper, protocol="scene")
    frames = len(loader.dataset)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=frames, desc="precompute memory", unit="frame")
    start = time.perf_counter()
    was_training = inner.training
    inner.eval()
    try:
        with torch.no_grad(), memory_reading_disabled(inner), inner.isolated_memory() as store:
            observer = walk_observer(store) if walk_observer is not None else None
            for batch in loader:
                if observer is not None:
                    observer.before(batch)
                inner(batch)
                if bar is not None:
                    bar.update(len(batch))
            if observer is not None:
                observer.finish()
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
