"""Memory pre-computation, as the paper trains (Section V.A).

The base detector walks each training scene's episodes in order and writes its confident detections
(score > tau_s) into the scene's memory; the final state of every scene is saved to one file. Training with
memory then reads those states (``MODEL.MEMORY.PRECOMPUTED_PATH``) instead of running the base detector online.

"The base detector" is the memory model with lambda = 0 for the duration of the walk: its enhanced features
equal the base features, so with base weights it detects exactly as the base model does, and writes with its
own object embeddings and thresholds.

In a distributed job (Detectron2's ``comm``, e.g. under :func:`detic_memory.engine.launch`) every worker walks its
own whole scenes (the test loader's deterministic split: :func:`detic_memory.data.samplers.shard_scenes`), saves
them to a shard file beside the output (:func:`shard_path`), and after a barrier rank 0 merges the shards into the
output file, in the walk's stream order: the same file, state for state, as one process writes.
"""
import contextlib
import logging
import os
import time
from typing import Callable, Dict, List, Optional, Sequence

import torch
from detectron2.utils import comm

from ..data import build_embodied_test_loader
from .trainer import unwrap_model

__all__ = ["precompute_memory", "memory_reading_disabled", "shard_path", "merge_memory_shards"]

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


def shard_path(output_path: str, rank: int, world_size: int) -> str:
    """The file worker ``rank`` of ``world_size`` writes its streams' memory to (beside ``output_path``)."""
    return f"{output_path}.shard-{rank}-of-{world_size}"


def merge_memory_shards(store, shard_paths: Sequence[str], output_path: str,
                        stream_order: Optional[Sequence] = None) -> List:
    """Load every shard file into ``store`` (an empty store of the walk's class: subclasses keep their own data,
    e.g. the benchmark's episode parts) and save it to ``output_path`` atomically, streams in ``stream_order``
    (default: shard by shard). A stream in two shards, or a missing shard, is an error. Returns the stream ids."""
    if len(store):
        raise ValueError(f"merge_memory_shards needs an empty store, this one holds {len(store)} streams")
    owner: Dict = {}
    for path in shard_paths:
        if not os.path.isfile(path):
            raise FileNotFoundError(f"memory shard not found: {path} (with several machines, the output folder "
                                    "must be one that every machine sees)")
        before = set(store.stream_ids)
        ids = store.load(path)
        for sid in ids:
            if sid in before:
                raise ValueError(f"stream {sid!r} is in two memory shards: {owner[sid]} and {path}")
            owner[sid] = path
    order = list(stream_order) if stream_order is not None else list(owner)
    if len(order) != len(owner) or set(order) != set(owner):
        raise ValueError(f"stream order {order} does not list the shards' streams {list(owner)} once each")
    store.save(output_path, stream_ids=order)
    return order


def precompute_memory(cfg, model, dataset_names: Sequence[str], output_path: str, progress: bool = True,
                      mapper=None, walk_observer: Optional[Callable] = None) -> Dict:
    """Walk ``dataset_names`` scene by scene (memory persisting over each scene's episodes), write the base
    detector's detections, and save every scene's memory to ``output_path`` (atomically).

    ``model`` is a memory model (``MODEL.MEMORY.ENABLED``) holding base weights. Returns statistics (of all the
    workers' scenes together; ``workers``: the world size).

    ``mapper``: the test loader's mapper (default: the config's). ``walk_observer(store)``, when given, returns an
    object whose ``before(batch)`` is called before each batch of the walk and ``finish()`` after the last one,
    before the store is saved (e.g. to record what each episode wrote).

    Called by every worker of a distributed job (all with the same arguments), it splits the scenes among them
    (whole scenes; at least one per worker) and rank 0 writes the merged file once every worker's shard is
    written; the other workers return after it is.
    """
    inner = unwrap_model(model)
    if not hasattr(inner, "memory_store"):
        raise ValueError("precompute_memory needs a model with memory: set MODEL.MEMORY.ENABLED True")
    if inner.memory.kind == "implicit_pixel":
        raise ValueError("MODEL.MEMORY.TYPE='implicit_pixel' is trained end to end with its memory written "
                         "online; it has no precomputed memory (train it without MODEL.MEMORY.PRECOMPUTED_PATH)")
    world, rank = comm.get_world_size(), comm.get_rank()
    loader = build_embodied_test_loader(cfg, list(dataset_names), mapper=mapper, protocol="scene")  # this worker's
    items = loader.dataset.items  # the walk, one frame a batch, in order
    frames = len(items)
    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=frames, desc="precompute memory" + (f" (worker 0 of {world})" if world > 1 else ""),
                   unit="frame")
    start = time.perf_counter()
    was_training = inner.training
    inner.eval()
    first_scene: Dict = {}  # stream id -> the scene id of its first frame: the walk goes scene by scene, by id
    try:
        with torch.no_grad(), memory_reading_disabled(inner), inner.isolated_memory() as store:
            observer = walk_observer(store) if walk_observer is not None else None
            for step, batch in enumerate(loader):
                for x in batch:
                    first_scene.setdefault(x["stream_id"], (str(items[step]["scene_id"]), step))
                if observer is not None:
                    observer.before(batch)
                inner(batch)
                if bar is not None:
                    bar.update(len(batch))
            if observer is not None:
                observer.finish()
            store.save(output_path if world == 1 else shard_path(output_path, rank, world))
            streams = store.stream_ids
            cells = sum(int(store.get(s).num_cells) for s in streams)
            new_store = type(store)  # the merge's store: the walk's class, with its own saved data
            persist, dtype = store.persist, store.dtype
    finally:
        inner.train(was_training)
        if bar is not None:
            bar.close()
    mine = {"frames": frames, "cells": cells, "streams": [(first_scene.get(s, ("", 0)), s) for s in streams]}
    if world > 1:
        shards = comm.all_gather(mine)  # the barrier: every worker's shard is written once this returns
        if rank == 0:
            walked = [(key, r, sid) for r, shard in enumerate(shards) for key, sid in shard["streams"]]
            order = [sid for _, _, sid in sorted(walked, key=lambda entry: entry[:2])]  # one process's order
            paths = [shard_path(output_path, r, world) for r in range(world)]
            merge_memory_shards(new_store(inner.memory, persist=persist, dtype=dtype), paths, output_path, order)
            for path in paths:
                os.remove(path)
        comm.synchronize()  # the merged file is there for every worker
    else:
        shards = [mine]
    stats = {"output": output_path, "datasets": list(dataset_names), "streams": sum(len(s["streams"]) for s in shards),
             "frames": sum(s["frames"] for s in shards), "cells": sum(s["cells"] for s in shards), "workers": world,
             "seconds": round(time.perf_counter() - start, 2)}
    if rank == 0:
        logger.info("Precomputed memory: %s", stats)
    return stats
