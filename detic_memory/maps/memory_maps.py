"""Semantic maps and spatial queries of an embodied model's memory (:mod:`detic_memory.maps.semantic_map`,
:mod:`detic_memory.maps.files`), from a model or a predictor.

    model = build_model(cfg); model.load_memory("kitchen.pth")        # or predictor = EmbodiedPredictor(cfg)
    export_memory_map(model, "kitchen", "output/maps/kitchen", vocabulary)
    query_memory(model, "kitchen", clip_text_embeddings(["a red mug"])[0], top=5)

``vocabulary``: an object with ``names`` (C) and ``embeddings`` (C x D) (:class:`detic_memory.vocabulary.Vocabulary`),
or None for the model's own classifier (its class text embeddings; names from the predictor's config's test
dataset when it has as many, else ``"class k"``).
"""
import os
from typing import Dict, Hashable, List, Optional, Sequence, Tuple

import torch

from ..config import load_config
from ..modeling import build_model, memory_enabled
from ..modeling.object_embeddings import text_embeddings
from ..vocabulary import dataset_class_names
from .files import export_semantic_map
from .semantic_map import OBJECT_MEMORY_KINDS, SemanticMap, build_semantic_map, cell_classes, check_memory_kind

__all__ = ["load_memory_model", "has_semantic_map", "model_vocabulary", "resolve_stream_id", "memory_cell_labels",
           "memory_semantic_map", "stream_cell_classes", "export_memory_map", "query_memory", "query_embedding",
           "answer_query"]


def _model_and_cfg(model_or_predictor):
    """(the embodied model, the predictor's config or None)."""
    model = getattr(model_or_predictor, "model", model_or_predictor)
    cfg = getattr(model_or_predictor, "cfg", None)
    if not hasattr(model, "memory") or not hasattr(model, "memory_store"):
        raise ValueError(f"{type(model).__name__} has no memory: semantic maps need an embodied model with an object "
                         "memory (MODEL.META_ARCHITECTURE EmbodiedDetector)")
    return model, cfg


def load_memory_model(config_file: str, memory_path: str, opts: Sequence[str] = ()):
    """(cfg, model): the model of ``config_file`` (built for its memory module and classifier: no weights are
    loaded) with the memory file ``memory_path`` loaded. Errors name the file at fault: a missing memory file, a
    config without memory or with a memory type that stores no object embeddings, a file of another memory type."""
    if not os.path.isfile(memory_path):
        raise FileNotFoundError(f"memory file {memory_path}: no such file (save one with tools/run_stream.py "
                                "--save-memory)")
    cfg = load_config(config_file, list(opts))
    if not memory_enabled(cfg):
        raise ValueError(f"config {config_file} has no memory (MODEL.META_ARCHITECTURE EmbodiedDetector)")
    try:
        check_memory_kind(cfg.MODEL.MEMORY.TYPE)
    except ValueError as e:
        raise ValueError(f"config {config_file}: {e}") from None
    model = build_model(cfg)
    model.eval()
    model.load_memory(memory_path)
    return cfg, model


def has_semantic_map(model_or_predictor) -> bool:
    """Whether the model's memory stores object embeddings (and so has a semantic map)."""
    model = getattr(model_or_predictor, "model", model_or_predictor)
    return getattr(getattr(model, "memory", None), "kind", None) in OBJECT_MEMORY_KINDS


def model_vocabulary(model_or_predictor, vocabulary=None) -> Tuple[List[str], torch.Tensor]:
    """(names, (C, D) embeddings) of ``vocabulary``; when it is None, of the predictor's run-time vocabulary
    (``set_vocabulary``), else of the model's classifier (named by the predictor's config's test dataset when it has
    as many classes, else ``class k``)."""
    if vocabulary is None:
        vocabulary = getattr(model_or_predictor, "vocabulary", None)
    if vocabulary is not None:
        names = [str(n) for n in vocabulary.names]
        emb = torch.as_tensor(vocabulary.embeddings).detach().to("cpu", torch.float32)
        return names, emb
    model, cfg = _model_and_cfg(model_or_predictor)
    emb = text_embeddings(model.roi_heads)
    if emb is None:
        raise ValueError("the model's classifier has no class text embeddings: pass a vocabulary")
    emb = emb.detach().to("cpu", torch.float32)
    names = dataset_class_names(cfg, emb.shape[0]) if cfg is not None else [f"class {k}" for k in
                                                                             range(emb.shape[0])]
    return names, emb


def resolve_stream_id(store, stream_id, source: str = "the memory") -> Hashable:
    """The key of ``store`` meaning ``stream_id`` (itself, or the one whose ``str`` it is: ids from a command line
    are strings); a KeyError naming ``source`` and the streams it has otherwise."""
    if stream_id in store:
        return stream_id
    matches = [sid for sid in store.stream_ids if str(sid) == str(stream_id)]
    if len(matches) == 1:
        return matches[0]
    raise KeyError(f"{source} has no stream {stream_id!r}; its streams: {[str(s) for s in store.stream_ids]}")


def memory_cell_labels(memory, state, class_embeddings: torch.Tensor) -> Optional[torch.Tensor]:
    """The labels an object memory gives its cells itself, under ``class_embeddings``: the explicit memory's
    (Eq. 11-12; the embeddings are set on the memory module for the read and its own put back afterwards), None for
    the implicit memory, whose cells take the class of highest cosine (:func:`~.semantic_map.build_semantic_map`).
    The one place where the two object memories' maps part."""
    if memory.kind != "explicit_object":
        return None
    kept = memory.class_embeddings.clone()
    try:
        memory.set_class_embeddings(class_embeddings.to(kept.device))
        return memory.cell_labels(state)
    finally:
        memory.set_class_embeddings(kept)


def stream_cell_classes(model_or_predictor, stream_id) -> Optional[Tuple[torch.Tensor, torch.Tensor]]:
    """(cells, labels) on the CPU of the memory of ``stream_id`` drawn as classes of the model's own classifier
    (:func:`~.semantic_map.cell_classes`; -1 for every cell of a memory without object features or a classifier
    without text embeddings), or None when the model has no memory of the stream (yet). The state is read where it
    lives, not moved."""
    store = getattr(model_or_predictor, "memory_store", None)
    if store is None or stream_id not in store:  # a model without memory, or none of this stream yet
        return None
    model = getattr(model_or_predictor, "model", model_or_predictor)
    state = store.get(stream_id)
    text = text_embeddings(model.roi_heads)
    if not has_semantic_map(model) or text is None:  # no object features: the seen cells only
        cells = state.cells().cpu()
        return cells, torch.full((len(cells),), -1, dtype=torch.long)
    text = text.detach()
    cells, labels = cell_classes(state, text, memory_cell_labels(model.memory, state, text))
    return cells.cpu(), labels.cpu()


def memory_semantic_map(model_or_predictor, stream_id, vocabulary=None) -> SemanticMap:
    """The :class:`~detic_memory.maps.semantic_map.SemanticMap` of the memory of ``stream_id`` read with ``vocabulary``.

    The explicit memory's labels are its own (Eq. 11-12) under ``vocabulary``: it is set on the memory module
    (``set_class_embeddings``) for the read and the memory's vocabulary put back afterwards. The model's states
    are not changed (the map reads a copy)."""
    model, _ = _model_and_cfg(model_or_predictor)
    memory = model.memory
    check_memory_kind(getattr(memory, "kind", type(memory).__name__))
    sid = resolve_stream_id(model.memory_store, stream_id)
    state = model.memory_store.get(sid).clone().to("cpu")
    names, emb = model_vocabulary(model_or_predictor, vocabulary)
    return build_semantic_map(state, memory.kind, names, emb, cell_labels=memory_cell_labels(memory, state, emb))


def export_memory_map(model_or_predictor, stream_id, output_dir: str, vocabulary=None) -> Dict[str, str]:
    """Write the map files of the memory of ``stream_id`` (:func:`detic_memory.maps.files.export_semantic_map`:
    ``map.pgm``, ``map.yaml``, ``semantic_map.png``, ``cells.npz``, ``objects.json``, ``objects.ply``) into
    ``output_dir``; returns their paths by key.

    Raises a ValueError for a memory without object embeddings (see :func:`has_semantic_map`) or without an
    observed cell, a KeyError for a stream the model has no memory of."""
    smap = memory_semantic_map(model_or_predictor, stream_id, vocabulary)
    return export_semantic_map(smap, output_dir, title=f"memory of {stream_id}")


def query_memory(model_or_predictor, stream_id, embedding, top: int = 5, vocabulary=None) -> Dict[str, List[Dict]]:
    """The ``top`` objects and cells of the memory of ``stream_id`` most cosine-similar to ``embedding`` (D,)
    (:meth:`detic_memory.maps.semantic_map.SemanticMap.query`): world positions (metres) and similarities. The objects
    are those of the map under ``vocabulary`` (default the model's classifier)."""
    return memory_semantic_map(model_or_predictor, stream_id, vocabulary).query(embedding, top=top)


def query_embedding(vocabulary, text: Optional[str] = None, class_name: Optional[str] = None,
                    clip_weights: Optional[str] = None, cache_dir: Optional[str] = None) -> torch.Tensor:
    """The (D,) embedding a query asks for: ``text`` encoded by CLIP as given (``clip_weights``; no prompt), or the
    embedding of the vocabulary's class ``class_name`` (its case ignored when it names one class only that way)."""
    if (text is None) == (class_name is None):
        raise ValueError("a query is a text or a class name, one of them")
    if text is not None:
        from ..vocabulary import clip_text_embeddings

        return clip_text_embeddings([text], clip_weights=clip_weights, cache_dir=cache_dir)[0]
    names = list(vocabulary.names)
    if class_name in names:
        return vocabulary.embeddings[names.index(class_name)]
    folded = [n.lower() for n in names]
    if class_name.lower() in folded:
        return vocabulary.embeddings[folded.index(class_name.lower())]
    raise ValueError(f"class {class_name!r} is not in the vocabulary {names}")


def answer_query(model_or_predictor, stream_ids, vocabulary, text: Optional[str] = None,
                 class_name: Optional[str] = None, top: int = 5, clip_weights: Optional[str] = None,
                 cache_dir: Optional[str] = None) -> Dict:
    """``{"query": ..., "streams": {stream: {"objects": [...], "cells": [...]}}}``: the ``top`` objects and cells of
    each stream's memory most similar to the query (:func:`query_embedding`; ``tools/query_memory.py --json`` prints
    it, the ROS 2 node's ``~/query_result`` publishes it)."""
    embedding = query_embedding(vocabulary, text, class_name, clip_weights, cache_dir)
    query = f"text {text!r}" if text is not None else f"class {class_name!r}"
    return {"query": query, "streams": {str(sid): memory_semantic_map(model_or_predictor, sid, vocabulary).query(
        embedding, top=top) for sid in stream_ids}}
