"""An experiment, as its YAML file in ``configs/experiments/`` says it.

::

    description: what the experiment asks
    input_size: [160, 120]            # W, H of the generated frames and of the model's input
    splits:                           # synthetic splits, generated once (datasets/synthetic/<experiment>_<name>)
      train: {style: train, scenes: 128, episodes: 5, frames: 10, seed: 100}
      val:   {style: val,   scenes: 4,   episodes: 5, frames: 10, seed: 5000}
    base:                             # the base detector, trained once; every arm starts from its final weights
      config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
      split: train
      iterations: 4000
      steps: [3200]                   # learning-rate drops
      seed: 0
      eval_split: val                 # optional: AP50 on this split every eval_period iterations (the curve)
      eval_period: 500
      opts: []                        # KEY VALUE overrides
    finetune:                         # the same for every arm: as long, the same optimiser, the same data
      split: train
      iterations: 300
      base_lr: 0.0001
    bases:                            # optional: more base detectors, each the base with other opts (or config)
      linear: {opts: [MODEL.ROI_HEADS.NAME, CustomCascadeROIHeads]}
      # optional: trained on from the base's final weights (start: base), for other iterations and steps
      mask: {opts: [MODEL.MASK_ON, true], start: base, iterations: 1000, steps: [800]}
      # optional: trained as the base on its split without the scenes of fold k of n (hold_out: [k, n]; scene i of
      # the split, in scene order, is in fold i mod n), for cross-fitted memories (an arm's cross_fit)
      fold0: {hold_out: [0, 2]}
      fold1: {hold_out: [1, 2]}
    seeds: [0, 1, 2]                  # one fine-tuning of each arm per seed
    arms:
      - model: control                # the base fine-tuned without memory
        config: configs/synthetic/Detic-C2_R18_Synthetic.yaml
      - model: implicit_object
        config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
        precompute: true              # the fine-tuning reads the train split's memory, written by the base
        opts: []
        iterations: 1000              # optional: this arm fine-tunes this long (default: finetune.iterations)
        base: linear                  # optional: it starts from that base (default: base)
      - model: implicit_object_cross_fitted
        config: configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml
        precompute: true
        cross_fit: [fold0, fold1]     # optional: each fold of the fine-tuning split's memory is written by the
                                      # base that held that fold out (the folds of one n, each once)
    evaluations:
      - {splits: [val, test, ood], protocol: scene}
      - {splits: [test], protocol: episode, models: [implicit_object]}
      # an evaluation with test-time config overrides (no retraining) names itself; its rows carry the name
      - {splits: [test], name: synonyms, opts: [MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH, <file>]}

An experiment can build on another one's runs instead (``extends: main``): it then has only ``description``,
``evaluations`` and optionally more ``arms``, ``bases`` and ``splits`` (new names only: more data to evaluate on);
the splits, base, fine-tuning, seeds, input size and arms are the other experiment's, and so is the cache
(``output/experiments/main/``, ``datasets/synthetic/main_<split>``), so that an arm trained for one is evaluated by
the other without training it again. An arm it adds is trained there too.

A benchmark experiment (``kind: benchmark``, optional ``description`` and ``frames``) runs
``tools/benchmark_memory.py --frames N --json docs/results/<name>.json`` instead: what each memory type costs.

Every error names the file and the key.
"""
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import yaml

from detic_memory.paths import resolve_project_path

__all__ = ["SplitSpec", "BaseSpec", "FinetuneSpec", "ArmSpec", "EvaluationSpec", "ExperimentSpec", "BenchmarkSpec",
           "load_experiment"]

STYLES = ("train", "val", "test", "ood")
PROTOCOLS = ("scene", "episode", "scene_x2")


@dataclass(frozen=True)
class SplitSpec:
    name: str
    style: str
    scenes: int
    episodes: int
    frames: int
    seed: int


@dataclass(frozen=True)
class BaseSpec:
    config: str
    split: str
    iterations: int
    steps: Sequence[int] = ()
    seed: int = 0
    opts: Sequence[str] = ()
    eval_split: Optional[str] = None
    eval_period: int = 0
    start: str = ""  # "": from the config's MODEL.WEIGHTS (from scratch); "base": from the experiment's base
    hold_out: Optional[Sequence[int]] = None  # (k, n): trained without the scenes of fold k of n of its split


@dataclass(frozen=True)
class FinetuneSpec:
    split: str
    iterations: int
    base_lr: float


@dataclass(frozen=True)
class ArmSpec:
    model: str
    config: str
    precompute: bool = False
    opts: Sequence[str] = ()
    iterations: Optional[int] = None  # fine-tuning iterations of this arm; None: finetune.iterations
    base: str = ""  # the base it starts from: "" = the experiment's base, else a name of ``bases``
    cross_fit: Sequence[str] = ()  # bases (with hold_out) that write the precomputed memory, each its held-out fold


@dataclass(frozen=True)
class EvaluationSpec:
    splits: Sequence[str]
    protocol: str = "scene"
    models: Optional[Sequence[str]] = None  # None: every arm
    name: str = ""  # set for an evaluation with test-time overrides: its rows carry it as "variant"
    opts: Sequence[str] = ()  # KEY VALUE overrides of the evaluation's config (the trained weights are the same)


@dataclass
class ExperimentSpec:
    name: str
    path: str
    description: str
    input_size: Sequence[int]
    splits: Dict[str, SplitSpec]
    base: BaseSpec
    finetune: FinetuneSpec
    seeds: List[int]
    arms: List[ArmSpec]
    evaluations: List[EvaluationSpec] = field(default_factory=list)
    cache_name: str = ""  # whose cache (output/experiments/<cache_name>/) the runs share; "" = its own name
    bases: Dict[str, BaseSpec] = field(default_factory=dict)  # the other bases, by name

    def __post_init__(self):
        self.cache_name = self.cache_name or self.name

    def arm(self, model: str) -> ArmSpec:
        return next(a for a in self.arms if a.model == model)


@dataclass(frozen=True)
class BenchmarkSpec:
    """``kind: benchmark``: tools/benchmark_memory.py's figures as an experiment's result."""
    name: str
    path: str
    description: str
    frames: int = 10


class _Reader:
    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, message: str):
        raise ValueError(f"{self.path}: {key}: {message}")

    def mapping(self, data, key: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict:
        if not isinstance(data, dict):
            self.fail(key, f"expected a mapping, got {type(data).__name__}")
        missing = [k for k in required if k not in data]
        if missing:
            self.fail(key, f"missing {missing}")
        unknown = [k for k in data if k not in tuple(required) + tuple(optional)]
        if unknown:
            self.fail(key, f"unknown keys {unknown} (known: {list(required) + list(optional)})")
        return data

    def integer(self, value, key: str, minimum: int = 0) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            self.fail(key, f"expected an integer >= {minimum}, got {value!r}")
        return value

    def number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            self.fail(key, f"expected a number > 0, got {value!r}")
        return float(value)

    def config(self, value, key: str) -> str:
        if not isinstance(value, str) or not os.path.isfile(resolve_project_path(value)):
            self.fail(key, f"config file not found: {value!r}")
        return resolve_project_path(value)

    def opts(self, value, key: str) -> List[str]:
        if not isinstance(value, list) or len(value) % 2:
            self.fail(key, f"expected a flat list of KEY VALUE pairs, got {value!r}")
        return [str(v) for v in value]

    def names(self, value, key: str, known: Sequence[str]) -> List[str]:
        if not isinstance(value, list) or not value or any(v not in known for v in value):
            self.fail(key, f"expected a list of {list(known)}, got {value!r}")
        return list(value)


def _experiment_path(path_or_name: str, relative_to: str = "") -> str:
    path = path_or_name
    if not path.endswith((".yaml", ".yml")):
        path = os.path.join(relative_to or os.path.join("configs", "experiments"), path + ".yaml")
    return resolve_project_path(path)


def _read_yaml(path: str):
    if not os.path.isfile(path):
        raise FileNotFoundError(f"experiment file not found: {path}")
    with open(path) as f:
        try:
            return yaml.safe_load(f)
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML ({e})") from e


def load_experiment(path_or_name: str):
    """The experiment of ``configs/experiments/<name>.yaml`` (or of a YAML path): an :class:`ExperimentSpec`, or a
    :class:`BenchmarkSpec` for ``kind: benchmark``."""
    path = _experiment_path(path_or_name)
    data = _read_yaml(path)
    r = _Reader(path)
    experiment = os.path.splitext(os.path.basename(path))[0]
    if isinstance(data, dict) and "kind" in data:
        r.mapping(data, "(top level)", ["kind"], ["description", "frames"])
        if data["kind"] != "benchmark":
            r.fail("kind", f"expected 'benchmark' (or no kind: an experiment of trainings), got {data['kind']!r}")
        return BenchmarkSpec(experiment, path, str(data.get("description", "")).strip(),
                             r.integer(data.get("frames", 10), "frames", 1))
    cache_name = ""
    if isinstance(data, dict) and "extends" in data:
        r.mapping(data, "(top level)", ["extends", "evaluations"], ["description", "arms", "bases", "splits"])
        parent_name = data["extends"]
        if not isinstance(parent_name, str) or not parent_name:
            r.fail("extends", f"expected an experiment name, got {parent_name!r}")
        parent_path = _experiment_path(parent_name, os.path.dirname(path))
        if os.path.abspath(parent_path) == os.path.abspath(path):
            r.fail("extends", "an experiment cannot extend itself")
        if not os.path.isfile(parent_path):
            r.fail("extends", f"experiment file not found: {parent_path}")
        parent = _read_yaml(parent_path)
        if isinstance(parent, dict) and "extends" in parent:
            r.fail("extends", f"{parent_path} extends another experiment itself (one level only)")
        _Reader(parent_path).mapping(parent, "(top level)", ["splits", "base", "finetune", "seeds", "arms",
                                                             "evaluations"], ["description", "input_size", "bases"])
        added = data.get("arms", [])
        if not isinstance(added, list):
            r.fail("arms", "expected a list")
        def merged_mapping(key: str) -> dict:  # the parent's bases or splits and the new ones (new names only)
            more = data.get(key, {})
            if not isinstance(more, dict):
                r.fail(key, f"expected a mapping of {key[:-1]} name -> {key[:-1]}, got {more!r}")
            twice = sorted(set(more) & set(parent.get(key) or {}))
            if twice:
                r.fail(key, f"{twice} are {key} of {parent_path} already")
            return {**(parent.get(key) or {}), **more}

        merged = dict(parent)
        merged.update(description=data.get("description", ""), arms=list(parent["arms"]) + added,
                      evaluations=data["evaluations"], bases=merged_mapping("bases"),
                      splits=merged_mapping("splits"))
        data = merged
        cache_name = os.path.splitext(os.path.basename(parent_path))[0]
    r.mapping(data, "(top level)", ["splits", "base", "finetune", "seeds", "arms", "evaluations"],
              ["description", "input_size", "bases"])
    size = data.get("input_size", [160, 120])
    if not (isinstance(size, list) and len(size) == 2):
        r.fail("input_size", f"expected [W, H], got {size!r}")
    size = [r.integer(v, "input_size", 8) for v in size]

    splits = {}
    if not isinstance(data["splits"], dict) or not data["splits"]:
        r.fail("splits", f"expected a non-empty mapping of split name -> split, got {data['splits']!r}")
    for name, s in data["splits"].items():
        key = f"splits.{name}"
        r.mapping(s, key, ["style", "scenes", "episodes", "frames", "seed"])
        if s["style"] not in STYLES:
            r.fail(key + ".style", f"expected one of {STYLES}, got {s['style']!r}")
        splits[name] = SplitSpec(name, s["style"], r.integer(s["scenes"], key + ".scenes", 1),
                                 r.integer(s["episodes"], key + ".episodes", 1),
                                 r.integer(s["frames"], key + ".frames", 1), r.integer(s["seed"], key + ".seed"))

    b = r.mapping(data["base"], "base", ["config", "split", "iterations"],
                  ["steps", "seed", "opts", "eval_split", "eval_period"])
    for key in ("split", "eval_split"):
        if key in b and b[key] not in splits:
            r.fail(f"base.{key}", f"not one of the splits {list(splits)}")
    if ("eval_split" in b) != ("eval_period" in b):
        r.fail("base", "eval_split and eval_period go together")
    base = BaseSpec(r.config(b["config"], "base.config"), b["split"], r.integer(b["iterations"], "base.iterations", 1),
                    tuple(r.integer(s, "base.steps", 1) for s in b.get("steps", [])),
                    r.integer(b.get("seed", 0), "base.seed"), tuple(r.opts(b.get("opts", []), "base.opts")),
                    b.get("eval_split"), r.integer(b.get("eval_period", 0), "base.eval_period"))

    bases = {}
    if not isinstance(data.get("bases", {}), dict):
        r.fail("bases", f"expected a mapping of base name -> base, got {data['bases']!r}")
    for name, other in (data.get("bases") or {}).items():
        key = f"bases.{name}"
        if not isinstance(name, str) or not name.isidentifier():
            r.fail(key, "a base's name must be a plain word (it names its folder)")
        r.mapping(other, key, [], ["config", "opts", "start", "iterations", "steps", "hold_out"])
        if other.get("start", "") not in ("", "base"):
            r.fail(key + ".start", f"expected 'base' (train on from the base's final weights), got {other['start']!r}")
        hold_out = other.get("hold_out")
        if hold_out is not None:
            if (not isinstance(hold_out, list) or len(hold_out) != 2 or not all(isinstance(v, int) for v in hold_out)
                    or not 0 <= hold_out[0] < hold_out[1] or hold_out[1] < 2):
                r.fail(key + ".hold_out", f"expected [k, n] with n >= 2 and 0 <= k < n, got {hold_out!r}")
            hold_out = tuple(hold_out)
            if other.get("start", "") == "base":
                r.fail(key + ".hold_out", "a base that holds a fold out cannot start from the base (which saw it)")
        bases[name] = BaseSpec(r.config(other["config"], key + ".config") if "config" in other else base.config,
                               base.split, r.integer(other.get("iterations", base.iterations), key + ".iterations", 1),
                               tuple(r.integer(s, key + ".steps", 1) for s in other.get("steps", base.steps)),
                               base.seed, tuple(r.opts(other.get("opts", []), key + ".opts")),
                               start=other.get("start", ""), hold_out=hold_out)

    ft = r.mapping(data["finetune"], "finetune", ["split", "iterations", "base_lr"])
    if ft["split"] not in splits:
        r.fail("finetune.split", f"not one of the splits {list(splits)}")
    finetune = FinetuneSpec(ft["split"], r.integer(ft["iterations"], "finetune.iterations", 1),
                            r.number(ft["base_lr"], "finetune.base_lr"))

    seeds = data["seeds"]
    if not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds):
        r.fail("seeds", f"expected a list of distinct integers, got {seeds!r}")
    seeds = [r.integer(s, "seeds") for s in seeds]

    arms = []
    if not isinstance(data["arms"], list) or not data["arms"]:
        r.fail("arms", "expected a non-empty list")
    for i, a in enumerate(data["arms"]):
        key = f"arms[{i}]"
        r.mapping(a, key, ["model", "config"], ["precompute", "opts", "iterations", "base", "cross_fit"])
        if not isinstance(a["model"], str) or a["model"] in [x.model for x in arms]:
            r.fail(key + ".model", f"expected a new model name, got {a['model']!r}")
        if a.get("base", "") and a["base"] not in bases:
            r.fail(key + ".base", f"not one of the bases {list(bases)}, got {a['base']!r}")
        cross_fit = tuple(r.names(a["cross_fit"], key + ".cross_fit", list(bases))) if "cross_fit" in a else ()
        if cross_fit:
            folds = [bases[b].hold_out for b in cross_fit]
            if not a.get("precompute", False):
                r.fail(key + ".cross_fit", "a cross-fitted memory is a precomputed one: set precompute: true")
            if any(f is None for f in folds):
                r.fail(key + ".cross_fit", f"every base of a cross-fitted memory holds a fold out (hold_out), "
                                           f"got {dict(zip(cross_fit, folds))}")
            n = folds[0][1]
            if sorted(folds) != [(k, n) for k in range(n)]:
                r.fail(key + ".cross_fit", f"the bases must hold out each fold of one n once, got {folds}")
            if finetune.split != base.split:
                r.fail(key + ".cross_fit", f"the folds are of the base's split ({base.split!r}): the fine-tuning "
                                           f"split must be it, got {finetune.split!r}")
        arms.append(ArmSpec(a["model"], r.config(a["config"], key + ".config"), bool(a.get("precompute", False)),
                            tuple(r.opts(a.get("opts", []), key + ".opts")),
                            r.integer(a["iterations"], key + ".iterations", 1) if "iterations" in a else None,
                            a.get("base", ""), cross_fit))
    models = [a.model for a in arms]

    evaluations = []
    if not isinstance(data["evaluations"], list) or not data["evaluations"]:
        r.fail("evaluations", "expected a non-empty list")
    for i, e in enumerate(data["evaluations"]):
        key = f"evaluations[{i}]"
        r.mapping(e, key, ["splits"], ["protocol", "models", "name", "opts"])
        protocol = e.get("protocol", "scene")
        if protocol not in PROTOCOLS:
            r.fail(key + ".protocol", f"expected one of {PROTOCOLS}, got {protocol!r}")
        eval_opts = tuple(r.opts(e.get("opts", []), key + ".opts"))
        eval_name = e.get("name", "")
        if not isinstance(eval_name, str) or (eval_opts and not eval_name.strip()):
            r.fail(key + ".name", f"an evaluation with opts needs a name for its rows, got {eval_name!r}")
        evaluations.append(EvaluationSpec(tuple(r.names(e["splits"], key + ".splits", list(splits))), protocol,
                                          tuple(r.names(e["models"], key + ".models", models)) if "models" in e
                                          else None, eval_name.strip(), eval_opts))
    return ExperimentSpec(experiment, path, str(data.get("description", "")).strip(), size, splits, base, finetune,
                          seeds, arms, evaluations, cache_name, bases)
