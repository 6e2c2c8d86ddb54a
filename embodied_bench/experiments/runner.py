"""Run an experiment (:mod:`embodied_bench.experiments.spec`) and collect its numbers.

Stages, each cached under ``output/experiments/<name>/`` (the extended experiment's name for ``extends``) and
reused when its inputs are the same (a stamp holds the full config it ran with; another config, or a missing output,
runs it again):

1. the synthetic splits (``datasets/synthetic/<name>_<split>``, registered as ``embodied_synthetic_<name>_<split>``);
2. the base detector, trained once (``base/``);
3. per arm that reads a precomputed memory: the fine-tuning split's memory, written by the base
   (``memories/<key>/memory.pth``), shared by the arms whose configs write the same memory (a sweep of lambda, of
   W_m's learning rate or of the fine-tuning reuses one file; another tau_s or oracle writes another); for a
   cross-fitted arm (``cross_fit``), each fold of the split written by the base that was trained without it
   (``base_<name>/``, ``hold_out``);
4. per arm and seed: the base fine-tuned for ``finetune.iterations`` at ``finetune.base_lr`` (``<arm>/seed<s>/``), the
   same for every arm: the control is the base fine-tuned as long without memory;
5. per evaluation: AP50 (overall and per stage) of each arm and seed on each split under the protocol, cached in
   ``<arm>/seed<s>/evaluations.json``.

Each stage records the commit of the code that made it (its stamp's ``commit``, an evaluation's entry's ``commit``;
``unknown`` for a stage cached before stages recorded it). The commit is not part of a stage's key: a stage made at
another commit with the same config is reused, and each row lists the commits of the stages it used
(``stage_commits``), so that a row whose stages predate its JSON's commit says so.

:func:`run_experiment` returns the experiment's results: ``{"experiment", "commit", "description", "rows": [{"model",
"split", "protocol", "seeds", "ap50": [one per seed], "per_stage": {stage: [one per seed]}, "num_images",
"stage_commits": {"base", "memory", "memory_bases" (a cross-fitted memory's), "finetune": [one per seed],
"evaluation": [one per seed]}}], ...}``.
"""
import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional, Sequence

import torch
import yaml
from detectron2.checkpoint import DetectionCheckpointer
from detectron2.data import DatasetCatalog, MetadataCatalog

from detic_memory.config import MAMBA_TYPES, NOISE_KEYS
from detic_memory.data import register_all_embodied_synthetic
from detic_memory.engine import read_eval_records, train_in_process
from detic_memory.engine.precompute import merge_memory_shards
from detic_memory.engine.resume import config_digest, resume_point
from detic_memory.engine.trainer import unwrap_model
from detic_memory.io import atomic_write_json
from detic_memory.modeling import is_embodied_meta_architecture
from detic_memory.paths import PROJECT_ROOT

from ..diagnostics import BenchmarkTrainer, load_config, precompute_benchmark_memory
from ..provenance import git_commit, machine
from ..synthetic.generate import generate_split_cached
from .folds import fold_dataset, scene_order
from .spec import ArmSpec, BenchmarkSpec, ExperimentSpec

__all__ = ["ExperimentRunner", "run_experiment", "KEYS_ADDED_LATER"]

# The cache's key mapping. Keys added after configs were first saved (by trainings, in checkpoints' folders), with
# the value a config saved without the key behaved as: such a config is read with that value, not the default.
KEYS_ADDED_LATER = {
    "MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES": False,
    "MODEL.MEMORY.OBJECT_EMBEDDING": "final_box",
    "MODEL.MEMORY.WRITE_STRIDE": 1,
    "MODEL.MEMORY.STORAGE_DTYPE": "float32",
    "MODEL.MEMORY.WRITTEN_FEATURE": "object_embedding",
    "MODEL.MEMORY.DECAY": 1.0,
    "MODEL.MEMORY.MIN_OCCUPANCY": 0.0,
    "MODEL.MEMORY.WRITE_REGION": "auto",
}


def _memory_switched_on_one_way(config: dict) -> dict:
    """``config`` (a config as a dict) with ``MODEL.MEMORY.ENABLED`` True where ``MODEL.META_ARCHITECTURE`` names an
    embodied meta-architecture: a config that switched memory on by both keys and one that uses the meta-architecture
    alone build the same model, and are the same config to the cache."""
    model = config.get("MODEL", {})
    if is_embodied_meta_architecture(model.get("META_ARCHITECTURE", "")) and "MEMORY" in model:
        model["MEMORY"]["ENABLED"] = True
    return config


# Keys that configs saved by trainings (and the keys of cached memories) may hold but the project's configs do not:
# sensor noise set in the data mapper's INPUT.* (sensor noise is the model's, MODEL.MEMORY.NOISE.*), each with the
# value at which it changed nothing. A saved config holding one at that value ran as today's config without it; at
# any other value it is stale.
KEYS_REMOVED = {"INPUT.DEPTH_NOISE": 0.0, "INPUT.POSE_NOISE_POSITION": 0.0, "INPUT.POSE_NOISE_HEADING": 0.0,
                "INPUT.GEOMETRY_NOISE_FACTOR": 0.0, "INPUT.NOISE_SEED": 0}


def _write_json(path: str, data) -> None:
    atomic_write_json(path, data, sort_keys=True)


def _read_json(path: str):
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def _weights_mtime(cfg) -> Optional[float]:
    """The modification time of the weights ``cfg`` starts from (None when it starts from none)."""
    start = cfg.MODEL.WEIGHTS
    return os.path.getmtime(start) if start and os.path.isfile(start) else None


def _load_config_dict(written: Dict):
    """The config ``written`` (a saved config's YAML as a dict, complete: no ``_BASE_``) read with today's
    defaults."""
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "config.yaml")
        with open(path, "w") as f:
            yaml.safe_dump(written, f)
        return load_config(path)


def trained_with(cfg, config_yaml: str, stamp: str) -> bool:
    """Whether the training that saved ``config_yaml`` (its config, written when it started) finished -- ``stamp``
    holds the digest of that file, written when it ended -- and had the config ``cfg``, from the same starting
    weights (the stamp's ``weights_mtime``: a base retrained since makes what started from it stale; a stamp from
    before it recorded this is trusted as before). The saved config is read with today's defaults, so a key added
    to the project since (at its default) does not make a finished training stale, nor does a key of
    :data:`KEYS_REMOVED` at the value where it changed nothing; any value that differs does."""
    record = _read_json(stamp) or {}
    recorded = record.get("config_sha1")
    if not recorded or not os.path.isfile(config_yaml):
        return False
    start_mtime = _weights_mtime(cfg)
    if record.get("weights_mtime", start_mtime) != start_mtime:
        return False
    with open(config_yaml) as f:
        text = f.read()
    if config_digest(text) != recorded:
        return False  # another config started there since that training finished
    written = yaml.safe_load(text) or {}
    removed = False
    for path, neutral in KEYS_REMOVED.items():
        *parents, leaf = path.split(".")
        node = written
        for part in parents:
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict) and leaf in node:
            if node.pop(leaf) != neutral:
                return False  # it ran with a setting the project does not have
            removed = True
    try:
        saved = _load_config_dict(written) if removed else load_config(config_yaml)
    except (KeyError, ValueError, AssertionError):  # a key the project no longer has
        return False
    saved = yaml.safe_load(saved.dump())
    for path, legacy in KEYS_ADDED_LATER.items():  # a key the saved config predates: it ran with the legacy value
        *parents, leaf = path.split(".")
        in_file, in_saved = written, saved
        for part in parents:
            in_file = in_file.get(part, {}) if isinstance(in_file, dict) else {}
            in_saved = in_saved.setdefault(part, {})
        if not (isinstance(in_file, dict) and leaf in in_file):
            in_saved[leaf] = legacy
    # as values (dumps differ in YAML anchors)
    return _memory_switched_on_one_way(saved) == _memory_switched_on_one_way(yaml.safe_load(cfg.dump()))


def memory_write_config(cfg) -> str:
    """The part of ``cfg`` that decides what a precomputed memory holds, as text: the model (its weights, the memory
    type and every write setting) and the input, without what only the read or the training uses (lambda, W_m's
    initialisation, online writes in training, the precomputed path itself)."""
    model = cfg.MODEL.clone()
    model.defrost()
    if is_embodied_meta_architecture(model.META_ARCHITECTURE):  # memory on one way or two: the same memory
        model.MEMORY.ENABLED = True
    for key, neutral in (("WEIGHT", -1.0), ("PROJ_INIT", "zeros"), ("WRITE_IN_TRAINING", False),
                         ("PRECOMPUTED_PATH", "")):
        model.MEMORY[key] = neutral
    # keys added after memories were first cached are left out of the key at their legacy value, so that a memory
    # written before the key existed (which wrote exactly what that value does) stays valid
    for path, legacy in KEYS_ADDED_LATER.items():
        key = path[len("MODEL.MEMORY."):] if path.startswith("MODEL.MEMORY.") else None
        if key and model.MEMORY[key] == legacy:
            model.MEMORY.pop(key, None)
    if model.MEMORY.TYPE not in MAMBA_TYPES:  # MAMBA's settings (added later) change no other memory
        model.MEMORY.pop("MAMBA", None)
    if not any(model.MEMORY.NOISE[key] for key in NOISE_KEYS):  # no noise (added later): the seed changes nothing
        model.MEMORY.pop("NOISE", None)
    inputs = cfg.INPUT.clone()
    inputs.defrost()
    for path, neutral in KEYS_REMOVED.items():  # keyed as the memories cached while these keys existed
        inputs[path[len("INPUT."):]] = neutral
    return model.dump() + inputs.dump() + repr(tuple(cfg.DATASETS.TRAIN))


class ExperimentRunner:
    def __init__(self, spec: ExperimentSpec, output_root: Optional[str] = None, datasets_root: Optional[str] = None,
                 progress: bool = True, say=print, resume_every: int = 0):
        self.spec = spec
        self.output = os.path.join(output_root or os.path.join(PROJECT_ROOT, "output", "experiments"),
                                   spec.cache_name)
        self.datasets_root = datasets_root or os.path.join(PROJECT_ROOT, "datasets")
        self.progress = progress
        self.say = say
        self.device = "cuda" if torch.cuda.is_available() else "cpu"
        self._datasets: Dict[str, str] = {}
        # each stage is resolved (loaded, hashed, trained if needed) once per runner
        self._bases: Dict[str, str] = {}
        self._memory: Dict[str, str] = {}
        self._finetuned: Dict = {}
        self.ran: List[str] = []  # the stages that ran (not reused), for the log and the tests
        self.commit = git_commit()  # the code this runner runs: recorded by every stage it makes
        self.machine = machine()  # and where: recorded by each training (another CPU trains to other weights)
        # > 0: each training saves its whole state that often and an interrupted one goes on from it, exactly
        # (detic_memory.engine.resume)
        self.resume_every = int(resume_every)

    # ------------------------------------------------------------------------------------------------ stages
    def datasets(self) -> Dict[str, str]:
        """Split name -> registered dataset name (generated when missing or different)."""
        if self._datasets:
            return self._datasets
        width, height = self.spec.input_size
        for name, s in self.spec.splits.items():
            folder_name = f"{self.spec.cache_name}_{name}"
            folder = os.path.join(self.datasets_root, "synthetic", folder_name)
            if generate_split_cached(folder, s.style, s.scenes, s.episodes, s.frames, (width, height), s.seed,
                                     workers=min(2, os.cpu_count() or 1), progress=self.progress):
                self.say(f"[{self.spec.name}] generated the {name} split ({s.scenes} scenes x {s.episodes} episodes "
                         f"x {s.frames} frames, style {s.style})")
                self.ran.append(f"split:{name}")
            self._datasets[name] = f"embodied_synthetic_{folder_name}"
            registered = self._datasets[name]
            if registered in DatasetCatalog.list() and os.path.abspath(
                    MetadataCatalog.get(registered).get("json_file", "")) != os.path.abspath(
                    os.path.join(folder, "annotations.json")):  # the name of another root's split: this one's now
                DatasetCatalog.remove(registered)
                MetadataCatalog.remove(registered)
        register_all_embodied_synthetic(self.datasets_root)
        return self._datasets

    def _opts(self, split: str, output_dir: str, iterations: int, steps=(), seed: int = 0) -> List[str]:
        width, height = self.spec.input_size
        return ["INPUT.MIN_SIZE_TRAIN", f"({height},)", "INPUT.MAX_SIZE_TRAIN", str(width),
                "INPUT.MIN_SIZE_TEST", str(height), "INPUT.MAX_SIZE_TEST", str(width),
                "DATASETS.TRAIN", f"('{self.datasets()[split]}',)", "DATASETS.TEST", "()", "TEST.EVAL_PERIOD", "0",
                "SOLVER.MAX_ITER", str(iterations), "SOLVER.STEPS", str(tuple(steps)),
                "SOLVER.CHECKPOINT_PERIOD", str(10 ** 9), "SEED", str(seed), "OUTPUT_DIR", output_dir,
                "MODEL.DEVICE", self.device]

    def _train_cached(self, cfg, label: str) -> str:
        """Train ``cfg`` unless ``OUTPUT_DIR`` holds a final checkpoint trained with exactly this config from the same
        starting weights (:func:`trained_with`)."""
        final = os.path.join(cfg.OUTPUT_DIR, "model_final.pth")
        stamp = os.path.join(cfg.OUTPUT_DIR, "stamp.json")
        start_mtime = _weights_mtime(cfg)  # before training: the stamp records what it started from
        if os.path.isfile(final) and trained_with(cfg, os.path.join(cfg.OUTPUT_DIR, "config.yaml"), stamp):
            return final
        point = resume_point(cfg.OUTPUT_DIR, cfg.dump(), start_mtime) if self.resume_every > 0 else None
        self.say(f"[{self.spec.name}] training {label} ({cfg.SOLVER.MAX_ITER} iterations"
                 + (f", resumed after iteration {point['iteration']})" if point else ")"))
        # each segment's commit, kept with the saved states; a state that names none ran at code unknown
        earlier = [] if point is None else ((point.get("note") or {}).get("commits") or ["unknown"])
        commits = list(dict.fromkeys(list(earlier) + [self.commit]))
        model, seconds = train_in_process(cfg, f"  {label}" if self.progress else label, BenchmarkTrainer,
                                          resume_every=self.resume_every, resume_note={"commits": commits})
        del model
        done = {"config_sha1": config_digest(cfg.dump()), "seconds": round(seconds, 1), "weights_mtime": start_mtime,
                "commit": self.commit, "machine": self.machine}
        if len(commits) > 1:  # resumed at other code: every commit it ran at
            done["commits"] = commits
        _write_json(stamp, done)
        self.ran.append(f"train:{label}")
        return final

    def base(self, name: str = "") -> str:
        """The final checkpoint of the base detector (``name`` "") or of the other base ``name`` (``bases``, trained
        under ``base_<name>/``, from scratch or, with ``start: base``, from the base's final checkpoint)."""
        if name in self._bases:
            return self._bases[name]
        b = self.spec.bases[name] if name else self.spec.base
        folder = f"base_{name}" if name else "base"
        opts = list(b.opts) + self._opts(b.split, os.path.join(self.output, folder), b.iterations, b.steps, b.seed)
        if b.start == "base":  # trained on from the base's final weights (retrained when the base is)
            opts += ["MODEL.WEIGHTS", self.base("")]
        if b.hold_out:  # the split without the scenes of one fold
            opts += ["DATASETS.TRAIN", f"('{fold_dataset(self.datasets()[b.split], *b.hold_out, without=True)}',)"]
        if b.eval_split:  # the learning curve: AP50 on eval_split every eval_period iterations
            opts += ["DATASETS.TEST", f"('{self.datasets()[b.eval_split]}',)", "TEST.EVAL_PERIOD", str(b.eval_period)]
        self._bases[name] = self._train_cached(load_config(b.config, opts), folder.replace("_", " "))
        return self._bases[name]

    def base_curve(self) -> List:
        """[iteration, AP50 on base.eval_split] pairs logged while the base trained (empty without eval_split)."""
        metrics = os.path.join(self.output, "base", "metrics.json")
        if not self.spec.base.eval_split or not os.path.isfile(metrics):
            return []
        return [[it, ap] for it, ap in read_eval_records(metrics)]

    def precomputed_memory(self, arm: ArmSpec) -> str:
        """The fine-tuning split's memory written by the base detector, for ``arm``'s memory type."""
        if arm.model in self._memory:
            return self._memory[arm.model]
        if arm.cross_fit:
            self._memory[arm.model] = self._cross_fitted_memory(arm)
            return self._memory[arm.model]
        weights = self.base(arm.base)
        cfg = load_config(arm.config, list(arm.opts) + self._opts(self.spec.finetune.split, self.output, 1) +
                          ["MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH", ""])
        key = {"write_config_sha1": config_digest(memory_write_config(cfg)),
               "weights_mtime": os.path.getmtime(weights)}
        folder = os.path.join(self.output, "memories", key["write_config_sha1"][:12])
        path, stamp = os.path.join(folder, "memory.pth"), os.path.join(folder, "stamp.json")
        recorded = {k: v for k, v in (_read_json(stamp) or {}).items() if k != "commit"}
        if recorded == key and os.path.isfile(path):
            self._memory[arm.model] = path
            return path
        self.say(f"[{self.spec.name}] pre-computing the {self.spec.finetune.split} split's memory for {arm.model}")
        cfg.defrost()
        cfg.OUTPUT_DIR = folder
        cfg.freeze()
        model = BenchmarkTrainer.build_model(cfg)
        DetectionCheckpointer(model).load(weights)
        precompute_benchmark_memory(cfg, model, [self.datasets()[self.spec.finetune.split]], path,
                                    progress=self.progress)
        del model
        _write_json(stamp, dict(key, commit=self.commit))
        self.ran.append(f"precompute:{arm.model}")
        self._memory[arm.model] = path
        return path

    def _cross_fitted_memory(self, arm: ArmSpec) -> str:
        """The fine-tuning split's memory with each fold written by the base of ``arm.cross_fit`` that held it out
        (so that every training scene's memory comes from a detector that never trained on it, as a test scene's
        does), the folds' streams merged into one file in the split's scene order."""
        split = self.datasets()[self.spec.finetune.split]
        parts = []
        for name in arm.cross_fit:
            fold, folds = self.spec.bases[name].hold_out
            weights = self.base(name)
            cfg = load_config(arm.config, list(arm.opts) + self._opts(self.spec.finetune.split, self.output, 1) +
                              ["MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH", ""])
            parts.append((fold, folds, weights, cfg))
        text = "".join(memory_write_config(cfg) for *_, cfg in parts) + repr([(k, n) for k, n, *_ in parts])
        key = {"write_config_sha1": config_digest(text), "weights_mtime": [os.path.getmtime(w) for _, _, w, _ in parts]}
        folder = os.path.join(self.output, "memories", key["write_config_sha1"][:12])
        path, stamp = os.path.join(folder, "memory.pth"), os.path.join(folder, "stamp.json")
        recorded = {k: v for k, v in (_read_json(stamp) or {}).items() if k != "commit"}
        if recorded == key and os.path.isfile(path):
            return path
        self.say(f"[{self.spec.name}] pre-computing the {self.spec.finetune.split} split's cross-fitted memory for "
                 f"{arm.model} ({', '.join(arm.cross_fit)})")
        fold_paths, model = [], None
        for fold, folds, weights, cfg in parts:
            cfg.defrost()
            cfg.OUTPUT_DIR = folder
            cfg.freeze()
            model = BenchmarkTrainer.build_model(cfg)
            DetectionCheckpointer(model).load(weights)
            fold_paths.append(os.path.join(folder, f"fold{fold}of{folds}.pth"))
            precompute_benchmark_memory(cfg, model, [fold_dataset(split, fold, folds)], fold_paths[-1],
                                        progress=self.progress)
        order = scene_order(DatasetCatalog.get(split))
        with unwrap_model(model).isolated_memory() as store:  # an empty store of the walk's class
            merge_memory_shards(store, fold_paths, path, order)
        del model
        for fold_path in fold_paths:
            os.remove(fold_path)
        _write_json(stamp, dict(key, commit=self.commit))
        self.ran.append(f"precompute:{arm.model}")
        return path

    def finetune_config(self, arm: ArmSpec, seed: int):
        ft = self.spec.finetune
        memory = self.precomputed_memory(arm) if arm.precompute else ""
        opts = list(arm.opts) + self._opts(ft.split, os.path.join(self.output, arm.model, f"seed{seed}"),
                                           arm.iterations or ft.iterations, (), seed)
        opts += ["MODEL.WEIGHTS", self.base(arm.base), "SOLVER.BASE_LR", str(ft.base_lr), "SOLVER.WARMUP_ITERS", "0"]
        cfg = load_config(arm.config, opts, freeze=False)
        if "MEMORY" in cfg.MODEL:
            cfg.MODEL.MEMORY.PRECOMPUTED_PATH = memory
        cfg.freeze()
        return cfg

    def finetune(self, arm: ArmSpec, seed: int):
        """(config, final checkpoint) of ``arm`` fine-tuned from the base with ``seed``."""
        if (arm.model, seed) not in self._finetuned:
            cfg = self.finetune_config(arm, seed)
            self._finetuned[arm.model, seed] = (cfg, self._train_cached(cfg, f"{arm.model} seed {seed}"))
        return self._finetuned[arm.model, seed]

    def evaluation_model(self, arm: ArmSpec, seed: int, split: str, protocol: str, variant: str = "",
                         opts: Sequence[str] = ()):
        """(config, model with the fine-tuned weights) of one arm and seed for a walk of one split; ``opts`` override
        the evaluation's config (a variant named ``variant``), not the weights."""
        cfg, weights = self.finetune(arm, seed)
        eval_cfg = cfg.clone()
        eval_cfg.defrost()
        if opts:
            eval_cfg.merge_from_list(list(opts))
        eval_cfg.DATASETS.TEST = (self.datasets()[split],)
        eval_cfg.TEST.MEMORY_PROTOCOL = protocol
        eval_cfg.OUTPUT_DIR = os.path.join(cfg.OUTPUT_DIR, f"eval_{split}_{protocol}" + (f"_{variant}" if variant
                                                                                          else ""))
        eval_cfg.freeze()
        model = BenchmarkTrainer.build_model(eval_cfg)
        DetectionCheckpointer(model).load(weights)
        return eval_cfg, model

    def evaluate(self, arm: ArmSpec, seed: int, split: str, protocol: str, variant: str = "",
                 opts: Sequence[str] = ()) -> Dict:
        """AP50 of one fine-tuned arm on one split under one protocol (cached), with the test-time overrides ``opts``
        of the evaluation variant ``variant``."""
        cfg, weights = self.finetune(arm, seed)
        cache_path = os.path.join(cfg.OUTPUT_DIR, "evaluations.json")
        cache = _read_json(cache_path) or {}
        key = f"{split}|{protocol}|{os.path.getmtime(weights)}"
        if opts:  # the overrides are part of the key (an evaluation without any keeps the key it always had)
            key += f"|{variant}|{config_digest(repr(tuple(opts)))}"
        if key in cache:
            return cache[key]
        dataset = self.datasets()[split]
        self.say(f"[{self.spec.name}] evaluating {arm.model} seed {seed} on {split} ({protocol}"
                 + (f", {variant}" if variant else "") + ")")
        eval_cfg, model = self.evaluation_model(arm, seed, split, protocol, variant, opts)
        BenchmarkTrainer.test(eval_cfg, model)  # the evaluator writes the whole result to OUTPUT_DIR/results.json
        del model
        result = (_read_json(os.path.join(eval_cfg.OUTPUT_DIR, "results.json")) or {}).get(dataset)
        if result is None:
            raise RuntimeError(f"the evaluation of {arm.model} seed {seed} on {dataset} wrote no results.json entry "
                               f"in {eval_cfg.OUTPUT_DIR}")
        entry = {"ap50": result["AP50"], "per_stage": result["per_stage"], "num_images": result["num_images"],
                 "commit": self.commit}
        cache[key] = entry
        _write_json(cache_path, cache)
        self.ran.append(f"eval:{arm.model}:{seed}:{split}:{protocol}")
        return entry

    @staticmethod
    def _stamped_commit(output: str) -> str:
        """The commit in the stamp beside ``output`` (a stage's checkpoint or memory file)."""
        record = _read_json(os.path.join(os.path.dirname(output), "stamp.json")) or {}
        if record.get("commits"):  # a training resumed at other code: "first+second"
            return "+".join(record["commits"])
        return record.get("commit", "unknown")

    def stage_commits(self, arm: ArmSpec, evaluations: Sequence[Dict]) -> Dict:
        """The commits of the stages one row used: its base, its precomputed memory (None without one), and per
        seed its fine-tuning and its evaluation (``evaluations``: the entries :meth:`evaluate` returned)."""
        return {
            "base": self._stamped_commit(self.base(arm.base)),
            "memory": self._stamped_commit(self.precomputed_memory(arm)) if arm.precompute else None,
            "memory_bases": [self._stamped_commit(self.base(name)) for name in arm.cross_fit],
            "finetune": [self._stamped_commit(self.finetune(arm, seed)[1]) for seed in self.spec.seeds],
            "evaluation": [e.get("commit", "unknown") for e in evaluations],
        }

    # ------------------------------------------------------------------------------------------------ all
    def run(self) -> Dict:
        start, commit = time.time(), self.commit
        self.datasets()
        self.base()
        rows = []
        for evaluation in self.spec.evaluations:
            models = evaluation.models or [a.model for a in self.spec.arms]
            for model in models:
                arm = self.spec.arm(model)
                for split in evaluation.splits:
                    per_seed = [self.evaluate(arm, seed, split, evaluation.protocol, evaluation.name,
                                              evaluation.opts) for seed in self.spec.seeds]
                    stages = sorted({k for e in per_seed for k in e["per_stage"]},
                                    key=lambda s: int(str(s).split("-")[0]))
                    rows.append({
                        "model": model, "split": split, "protocol": evaluation.protocol, "seeds": self.spec.seeds,
                        "ap50": [e["ap50"] for e in per_seed],
                        "per_stage": {s: [e["per_stage"].get(s) for e in per_seed] for s in stages},
                        "num_images": per_seed[0]["num_images"],
                        "finetune_iterations": arm.iterations or self.spec.finetune.iterations,
                        "config": arm.config, "opts": list(arm.opts),  # what the arm trained and ran with
                        "stage_commits": self.stage_commits(arm, per_seed),
                    })
                    if arm.base:
                        rows[-1]["base"] = arm.base
                    if evaluation.name:
                        rows[-1].update(variant=evaluation.name, eval_opts=list(evaluation.opts))
        return {
            "experiment": self.spec.name,
            "description": self.spec.description,
            "commit": commit,
            "machine": self.machine,
            "config": os.path.relpath(self.spec.path, PROJECT_ROOT),
            "cache": self.spec.cache_name,  # whose trainings (output/experiments/<cache>/) the rows come from
            "seeds": self.spec.seeds,
            "splits": {n: dict(style=s.style, scenes=s.scenes, episodes=s.episodes, frames=s.frames, seed=s.seed)
                       for n, s in self.spec.splits.items()},
            "base_iterations": self.spec.base.iterations,
            "base_curve": {"split": self.spec.base.eval_split, "points": self.base_curve()},
            "finetune_iterations": self.spec.finetune.iterations,
            "rows": rows,
            "stages_run": list(self.ran),
            "wall_time_s": round(time.time() - start, 1),
        }


def run_benchmark(spec: BenchmarkSpec, results_dir: str) -> Dict:
    """``tools/benchmark_memory.py`` for a ``kind: benchmark`` experiment; returns (and writes) its JSON."""
    path = os.path.join(results_dir, f"{spec.name}.json")
    # run from the project root with relative paths, so that the command the result records is one a user can run
    command = [sys.executable, os.path.join("tools", "benchmark_memory.py"), "--frames", str(spec.frames), "--json",
               os.path.relpath(os.path.abspath(path), PROJECT_ROOT)]
    subprocess.run(command, cwd=PROJECT_ROOT, check=True)
    results = _read_json(path)
    results.update(description=spec.description, config=os.path.relpath(spec.path, PROJECT_ROOT))
    _write_json(path, results)
    return results


def run_experiment(spec, results_dir: Optional[str] = None, **kwargs) -> Dict:
    """Run ``spec`` and write ``<results_dir>/<name>.json`` (default ``docs/results/``)."""
    results_dir = results_dir or os.path.join(PROJECT_ROOT, "docs", "results")
    if isinstance(spec, BenchmarkSpec):
        return run_benchmark(spec, results_dir)
    results = ExperimentRunner(spec, **kwargs).run()
    _write_json(os.path.join(results_dir, f"{spec.name}.json"), results)
    return results
