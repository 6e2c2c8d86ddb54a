"""Memory across visits (the paper's Section VI, in miniature): three visits of each of a few synthetic places, some
objects moved between visits, the object-recall task and AP50 per visit, for

- ``base``: the control detector (no memory);
- ``reset``: the memory detector, memory emptied before each visit;
- ``kept``: the memory detector, the memory saved after each visit and loaded for the next (as ``tools/run_stream.py
  --save-memory`` / ``--memory`` do);
- ``kept_decay``: the same, each loaded memory decayed by ``MODEL.MEMORY.DECAY`` (forgetting, beyond the paper).

The detectors are an experiment's fine-tuned arms (``tools/run_experiments.py``; reused from its cache, trained if
missing), one per seed. Visit 1 of ``kept`` and ``kept_decay`` is that of ``reset`` (all start empty), run once.
"""
import json
import os
import time
from typing import Dict, List, Optional

from detic_memory.data.streams import open_stream
from detic_memory.io import atomic_write_json
from detic_memory.runtime.predictor import BasePredictor, EmbodiedPredictor
from detic_memory.runtime.stream_runner import run_stream

from ..provenance import git_commit
from ..synthetic.visits import render_visits
from .report import summarize
from .runner import ExperimentRunner
from .spec import ExperimentSpec

__all__ = ["ARMS", "run_visits"]

ARMS = ("base", "reset", "kept", "kept_decay")


def _places(output: str, places: int, visits: int, swaps: int, frames: int, substeps: int, size, seed: int,
            say) -> List[Dict]:
    """The first ``places`` test-style scenes that have ``swaps`` pairs of movable objects per visit, rendered
    (reused when the stamp matches)."""
    made, index = [], 0
    while len(made) < places:
        if index > 50 * places:
            raise RuntimeError(f"no {places} scenes with {swaps} pairs of movable objects per visit among the first "
                               f"{index}")
        folder = os.path.join(output, "places", f"scene_{index:04d}")
        stamp_path = os.path.join(folder, "stamp.json")
        args = {"scene_index": index, "visits": visits, "swaps": swaps, "frames": frames, "substeps": substeps,
                "size": list(size), "seed": seed, "version": 2}
        stamp = None
        if os.path.isfile(stamp_path):
            with open(stamp_path) as f:
                stamp = json.load(f)
        if stamp is None or stamp.get("args") != args:
            try:
                info = render_visits(folder, scene_index=index, visits=visits, swaps=swaps, frames_per_visit=frames,
                                     substeps=substeps, size=tuple(size), seed=seed)
            except ValueError as e:  # too few movable objects: the next scene
                say(f"[visits] scene {index}: {e}; skipped")
                index += 1
                continue
            stamp = {"args": args, "info": info}
            atomic_write_json(stamp_path, stamp)
        made.append(stamp["info"])
        index += 1
    return made


def _memory_config(cfg, decay: float = 1.0):
    cfg = cfg.clone()
    cfg.defrost()
    cfg.MODEL.MEMORY.PRECOMPUTED_PATH = ""
    cfg.MODEL.MEMORY.DECAY = float(decay)
    cfg.freeze()
    return cfg


def _weights(cfg, weights: str):
    cfg = cfg.clone()
    cfg.defrost()
    cfg.MODEL.WEIGHTS = weights
    cfg.freeze()
    return cfg


def _run(predictor, folder: str, out: str, place: str, recall_episode_length: int) -> Dict:
    stream = open_stream(os.path.join(folder, "annotations.json"))
    summary = run_stream(predictor, stream, out, stream_id=place, video=False, overlays=False, progress=False,
                         recall_episode_length=recall_episode_length)
    with open(os.path.join(out, "recall.json")) as f:
        recall = json.load(f)
    overall = recall["overall"]
    return {"ap50": summary["ap50"], "tp": overall["tp"], "fp": overall["fp"], "fn": overall["fn"],
            "tn": overall["tn"], "decisions": recall["rules"]["num_classes"] * overall["episodes"],
            "frames": summary["frames"]}


def run_visits(spec: ExperimentSpec, control: str, memory: str, decay: float = 0.25, places: int = 3,
               visits: int = 3, swaps: int = 2, frames: int = 200, substeps: int = 4, recall_episode_length: int = 100,
               size=(160, 120), seed: int = 9000, output_root: Optional[str] = None, say=print) -> Dict:
    """Run the experiment (see the module's documentation); returns the result (rows per arm and visit)."""
    start, commit = time.time(), git_commit()
    runner = ExperimentRunner(spec, output_root=output_root, progress=False, say=say)
    output = os.path.join(runner.output, "visits")
    made = _places(output, places, visits, swaps, frames, substeps, size, seed, say)
    per = {arm: {v: [] for v in range(1, visits + 1)} for arm in ARMS}  # arm -> visit -> one entry per seed
    for s in runner.spec.seeds:
        control_cfg, control_weights = runner.finetune(runner.spec.arm(control), s)
        memory_cfg, memory_weights = runner.finetune(runner.spec.arm(memory), s)
        results = {arm: {v: [] for v in range(1, visits + 1)} for arm in ARMS}
        for info in made:
            place, folders = info["place"], info["folders"]
            runs = os.path.join(output, "runs", f"seed{s}", place)
            say(f"[visits] seed {s}, {place}: {len(folders)} visits of {info['frames']} frames")
            base = BasePredictor(_weights(control_cfg, control_weights))
            for v, folder in enumerate(folders, start=1):
                results["base"][v].append(_run(base, folder, os.path.join(runs, "base", f"visit_{v}"), place,
                                                recall_episode_length))
            del base
            for arm, factor in (("reset", 1.0), ("kept", 1.0), ("kept_decay", decay)):
                predictor = EmbodiedPredictor(_weights(_memory_config(memory_cfg, factor), memory_weights))
                for v, folder in enumerate(folders, start=1):
                    out = os.path.join(runs, arm, f"visit_{v}")
                    if v == 1 and arm != "reset":
                        results[arm][1].append(results["reset"][1][-1])  # every arm starts empty: the same run
                        continue
                    if arm == "reset":
                        predictor.reset()
                    elif v > 1:
                        previous = "reset" if v == 2 else arm
                        predictor.reset()
                        predictor.load_memory(os.path.join(runs, previous, f"visit_{v - 1}", "memory.pth"))
                    results[arm][v].append(_run(predictor, folder, out, place, recall_episode_length))
                del predictor
        for arm in ARMS:
            for v in range(1, visits + 1):
                runs_of_seed = results[arm][v]
                tp, fp, fn, tn, decisions = (sum(r[k] for r in runs_of_seed)
                                             for k in ("tp", "fp", "fn", "tn", "decisions"))
                aps = [r["ap50"] for r in runs_of_seed if r["ap50"] is not None]
                per[arm][v].append({
                    "precision": tp / (tp + fp) if tp + fp else None, "recall": tp / (tp + fn) if tp + fn else None,
                    "accuracy": (tp + tn) / decisions, "ap50": sum(aps) / len(aps) if aps else None,
                    "counts": [tp, fp, fn, tn]})
    rows = []
    for arm in ARMS:
        for v in range(1, visits + 1):
            entries = per[arm][v]
            rows.append({"arm": arm, "visit": v, "seeds": list(runner.spec.seeds),
                         **{k: [e[k] for e in entries] for k in ("precision", "recall", "accuracy", "ap50")},
                         "counts": [e["counts"] for e in entries]})
    return {"experiment": spec.name, "commit": commit, "control": control, "memory": memory, "decay": decay,
            "places": [{k: m[k] for k in ("place", "moved", "frames")} for m in made],
            "visits": visits, "swaps_per_visit": swaps, "frames_per_visit": frames, "substeps": substeps,
            "recall_episode_length": recall_episode_length,
            "size": list(size), "seed": seed, "rows": rows, "wall_time_s": round(time.time() - start, 1),
            "summary": {f"{r['arm']}|{r['visit']}": {k: summarize(r[k]) for k in ("recall", "precision", "ap50")}
                        for r in rows}}
