"""Retrain one cached training stage at the code checked out now and compare its weights with the cached ones, bit
for bit: the check that a stage another commit made is what this commit's code gives (on the same machine).

A stage is a folder the runner trained (``output/experiments/<name>/<arm>/seed<k>``, ``.../base``): its
``config.yaml`` (the whole config it trained with), ``stamp.json`` (the commit, machine and starting weights'
modification time) and ``model_final.pth``. The retraining reads the same config, starts from the same weights and
writes into another folder; the cached stage is left as it is.
"""
from __future__ import annotations

import json
import os
from typing import Dict, Mapping

import torch

__all__ = ["compare_state_dicts", "reproduce_stage"]


def compare_state_dicts(cached: Mapping[str, torch.Tensor], retrained: Mapping[str, torch.Tensor]) -> Dict:
    """How two model state dicts differ: ``tensors`` (the names both hold), ``differing`` (names whose tensors are
    not bit-identical, or differ in shape or dtype), ``only_cached`` / ``only_retrained`` (names one side lacks) and
    ``max_abs_difference`` (over the differing tensors of equal shape; 0.0 when none). ``identical`` is True when
    nothing differs."""
    common = sorted(set(cached) & set(retrained))
    differing, largest = [], 0.0
    for name in common:
        a, b = cached[name], retrained[name]
        if a.shape != b.shape or a.dtype != b.dtype:
            differing.append(name)
            continue
        if not torch.equal(a, b):
            differing.append(name)
            if a.is_floating_point():
                largest = max(largest, (a.double() - b.double()).abs().max().item())
            else:
                largest = max(largest, (a.long() - b.long()).abs().max().item())
    only_cached = sorted(set(cached) - set(retrained))
    only_retrained = sorted(set(retrained) - set(cached))
    return {"tensors": len(common), "differing": differing, "only_cached": only_cached,
            "only_retrained": only_retrained, "max_abs_difference": largest,
            "identical": not (differing or only_cached or only_retrained)}


def _model_state(path: str) -> Dict[str, torch.Tensor]:
    checkpoint = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(checkpoint, dict) or "model" not in checkpoint:
        raise ValueError(f"{path}: not a Detectron2 checkpoint (no 'model' entry)")
    return checkpoint["model"]


def reproduce_stage(stage_dir: str, output_dir: str, datasets_root: str = "datasets") -> Dict:
    """Retrain the stage in ``stage_dir`` into ``output_dir`` and compare the final weights
    (:func:`compare_state_dicts`). Returns that comparison with ``stage`` (the stamp: commit, machine, seconds) and
    ``retrained`` (the commit and machine now, the seconds it took). Raises ``FileNotFoundError`` /
    ``ValueError`` naming the file, dataset or weights when the stage cannot be retrained as it was."""
    from detectron2.data import DatasetCatalog

    from detic_memory.data import register_all_embodied_synthetic
    from detic_memory.engine import train_in_process
    from detic_memory.engine.resume import config_digest

    from ..diagnostics import BenchmarkTrainer, load_config
    from ..provenance import git_commit, machine
    from .runner import _weights_mtime

    paths = {name: os.path.join(stage_dir, name) for name in ("config.yaml", "stamp.json", "model_final.pth")}
    for path in paths.values():
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: missing; {stage_dir} is not a finished training stage")
    with open(paths["stamp.json"]) as f:
        stamp = json.load(f)
    if os.path.abspath(output_dir) == os.path.abspath(stage_dir):
        raise ValueError(f"{output_dir}: the retraining must not write into the stage it compares with")
    with open(paths["config.yaml"]) as f:
        if config_digest(f.read()) != stamp.get("config_sha1"):  # a later training started there and stopped
            raise ValueError(f"{paths['config.yaml']}: not the config {paths['stamp.json']} says its "
                             f"model_final.pth finished with (config_sha1 {stamp.get('config_sha1')!r})")
    cfg = load_config(paths["config.yaml"], ["OUTPUT_DIR", output_dir])
    weights = cfg.MODEL.WEIGHTS
    if weights:
        if not os.path.isfile(weights):
            raise FileNotFoundError(f"{paths['config.yaml']}: MODEL.WEIGHTS {weights!r} does not exist")
        now = _weights_mtime(cfg)
        if stamp.get("weights_mtime") is not None and now != stamp["weights_mtime"]:
            raise ValueError(f"{weights}: modified since {stage_dir} trained from it (stamp.json's weights_mtime "
                             f"{stamp['weights_mtime']}, now {now}): the stage's start is gone")
    precomputed = cfg.MODEL.MEMORY.PRECOMPUTED_PATH
    if precomputed and not os.path.isfile(precomputed):
        raise FileNotFoundError(f"{paths['config.yaml']}: MODEL.MEMORY.PRECOMPUTED_PATH {precomputed!r} "
                                f"does not exist")
    register_all_embodied_synthetic(datasets_root)
    for name in cfg.DATASETS.TRAIN:
        if name not in DatasetCatalog.list():
            raise ValueError(f"{paths['config.yaml']}: DATASETS.TRAIN names {name!r}, which is not a dataset under "
                             f"{datasets_root}/synthetic (a fold of a split is registered only by the runner)")
    os.makedirs(output_dir, exist_ok=True)
    model, seconds = train_in_process(cfg, "reproduce", BenchmarkTrainer)
    del model
    result = compare_state_dicts(_model_state(paths["model_final.pth"]),
                                 _model_state(os.path.join(output_dir, "model_final.pth")))
    result["stage"] = {key: stamp.get(key) for key in ("commit", "machine", "seconds")}
    result["retrained"] = {"commit": git_commit(), "machine": machine(), "seconds": round(seconds, 1)}
    return result
