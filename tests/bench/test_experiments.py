"""The experiment harness: experiment files, the cached runner end to end on a tiny experiment, and the report."""
import glob
import hashlib
import json
import os
import re
import subprocess
import sys

import pytest
import torch
import yaml
from PIL import Image

from embodied_bench.experiments import load_experiment, run_experiment, summarize, write_report
from embodied_bench.experiments.report import noise_factor
from embodied_bench.experiments.runner import ExperimentRunner
from embodied_bench.experiments.spec import BenchmarkSpec

# An untrained detector's scores are low: keep every detection, so that memory gets written.
KEEP_ALL = ["MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0",
            "MODEL.MEMORY.SCORE_THRESH", "0.0"]

from helpers import NARROW, REPO

BASE = "configs/synthetic/Detic-C2_R18_Synthetic.yaml"
MEMORY = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"


def tiny_experiment(**changes):
    data = {
        "description": "a tiny experiment for the tests",
        "input_size": [64, 48],
        "splits": {"train": {"style": "train", "scenes": 1, "episodes": 2, "frames": 2, "seed": 1},
                   "test": {"style": "test", "scenes": 1, "episodes": 2, "frames": 2, "seed": 2}},
        "base": {"config": BASE, "split": "train", "iterations": 2, "seed": 0,
                 "opts": ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]},
        "finetune": {"split": "train", "iterations": 1, "base_lr": 0.0001},
        "seeds": [0, 1],
        "arms": [{"model": "control", "config": BASE, "opts": ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]},
                 {"model": "implicit_object", "config": MEMORY, "precompute": True,
                  "opts": ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]}],
        "evaluations": [{"splits": ["test"], "protocol": "scene"},
                        {"splits": ["test"], "protocol": "episode", "models": ["implicit_object"]}],
    }
    data.update(changes)
    return data


def write_yaml(tmp_path, data, name="tiny.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("change, message", [
    ({"seeds": []}, r"seeds: expected a list of distinct integers"),
    ({"base": {"config": BASE, "split": "nowhere", "iterations": 2}}, r"base.split: not one of the splits"),
    ({"base": {"config": "configs/missing.yaml", "split": "train", "iterations": 2}},
     r"base.config: config file not found: 'configs/missing.yaml'"),
    ({"evaluations": [{"splits": ["test"], "protocol": "forever"}]}, r"evaluations\[0\].protocol: expected one of"),
    ({"evaluations": [{"splits": ["test"], "models": ["mamba"]}]}, r"evaluations\[0\].models: expected a list of"),
    ({"arms": [{"model": "control", "config": BASE, "opts": ["SOLVER.BASE_LR"]}]},
     r"arms\[0\].opts: expected a flat list of KEY VALUE pairs"),
    ({"finetune": {"split": "train", "iterations": 1}}, r"finetune: missing \['base_lr'\]"),
    ({"splits": {"train": {"style": "kitchen", "scenes": 1, "episodes": 1, "frames": 1, "seed": 0}}},
     r"splits.train.style: expected one of"),
    ({"colour": "blue"}, r"\(top level\): unknown keys \['colour'\]"),
    ({"arms": [{"model": "control", "config": BASE, "iterations": 0}]}, r"arms\[0\].iterations: expected an integer"),
    ({"bases": {"fold0": {"hold_out": [2, 2]}}}, r"bases.fold0.hold_out: expected \[k, n\] with n >= 2"),
    ({"bases": {"fold0": {"hold_out": [0, 2], "start": "base"}}}, r"bases.fold0.hold_out: a base that holds a fold"),
    ({"bases": {"fold0": {"hold_out": [0, 2]}},
      "arms": [{"model": "x", "config": MEMORY, "precompute": True, "cross_fit": ["fold0"]}]},
     r"arms\[0\].cross_fit: the bases must hold out each fold of one n once, got \[\(0, 2\)\]"),
    ({"bases": {"fold0": {"hold_out": [0, 2]}, "fold1": {"hold_out": [1, 2]}},
      "arms": [{"model": "x", "config": MEMORY, "cross_fit": ["fold0", "fold1"]}]},
     r"arms\[0\].cross_fit: a cross-fitted memory is a precomputed one"),
    ({"bases": {"fold0": {"hold_out": [0, 2]}, "other": {}},
      "arms": [{"model": "x", "config": MEMORY, "precompute": True, "cross_fit": ["fold0", "other"]}]},
     r"arms\[0\].cross_fit: every base of a cross-fitted memory holds a fold out"),
])
def test_experiment_file_errors_name_the_file_and_key(tmp_path, change, message):
    path = write_yaml(tmp_path, tiny_experiment(**change))
    with pytest.raises(ValueError, match=r"tiny.yaml: " + message):
        load_experiment(path)


def test_shipped_experiments_load():
    folder = os.path.join(REPO, "configs", "experiments")
    names = sorted(n[:-5] for n in os.listdir(folder) if n.endswith(".yaml"))
    assert "main" in names
    for name in names:
        spec = load_experiment(name)
        if isinstance(spec, BenchmarkSpec):
            assert spec.name == name and spec.frames >= 10  # medians of at least 10 frames
            continue
        assert spec.name == name and len(spec.seeds) >= 3  # every row is at least 3 seeds
        assert spec.arms[0].model == "control"
    assert {"table1", "table2", "synonyms", "longterm", "noise", "cost"} <= set(names)


def test_benchmark_experiment_and_its_report(tmp_path):
    spec = load_experiment(write_yaml(tmp_path, {"kind": "benchmark", "frames": 12, "description": "costs"},
                                      "cost.yaml"))
    assert isinstance(spec, BenchmarkSpec) and (spec.name, spec.frames, spec.description) == ("cost", 12, "costs")
    with pytest.raises(ValueError, match=r"bad.yaml: kind: expected 'benchmark'"):
        load_experiment(write_yaml(tmp_path, {"kind": "survey"}, "bad.yaml"))
    with pytest.raises(ValueError, match=r"bad.yaml: \(top level\): unknown keys \['seeds'\]"):
        load_experiment(write_yaml(tmp_path, {"kind": "benchmark", "seeds": [0]}, "bad.yaml"))
    folder = tmp_path / "results"
    folder.mkdir()
    row = {"model": "mamba", "base_ms": 700.0, "memory_ms": 770.0, "ratio": 1.08, "ratio_of_medians": 1.1,
           "ratio_min": 1.05, "ratio_max": 1.2,
           "stages_ms": {"read": 50.0, "embeddings": 0.0, "write": 12.5}, "rest_ms": 7.5, "stages_ratio": 1.089,
           "frames": 10, "storage_mb_per_100m2": None}
    (folder / "cost.json").write_text(json.dumps({
        "experiment": "cost", "kind": "benchmark", "command": "tools/benchmark_memory.py --frames 10", "commit": "c0",
        "device": "cpu", "threads": 2, "image": [640, 480], "detections": 30, "frames": 10, "wall_time_s": 300,
        # the second row as results before the paired ratio recorded it: its ratio is the ratio of the medians
        "rows": [row, {k: v for k, v in dict(row, model="implicit_object", memory_ms=721.0, ratio=1.03,
                                              storage_mb_per_100m2=2.5).items() if k != "ratio_of_medians"}],
        "figures": {"memory_overhead_ratio": 1.03, "mamba_banks_mb": 737.28,
                    "implicit_object_mb_per_100m2_200m": {"float32": 2.5, "float16": 1.3,
                                                          "float16_relative_error": 0.0001}}}))
    lines = write_report(str(folder), str(tmp_path / "results.md")).splitlines()
    assert "| mamba | 700.0 | 770.0 | 1.080 [1.050–1.200] | 1.100 | 50.0 | 0.0 | 12.5 | 1.089 | – |" in lines
    assert "| implicit_object | 700.0 | 721.0 | – [1.050–1.200] | 1.030 | 50.0 | 0.0 | 12.5 | 1.089 | 2.50 |" in lines
    assert ("- end-to-end time with implicit object memory over without (box path, the headline; the median of the "
            "per-frame ratios): 1.030") in lines
    assert ("- implicit object memory after 200m of path: float32 2.50 MB per 100 m², float16 1.30 (|M| relative "
            "error 0.010 %)") in lines


@pytest.mark.slow
def test_tiny_experiment_end_to_end_and_cached(tmp_path):
    spec = load_experiment(write_yaml(tmp_path, tiny_experiment()))
    kwargs = dict(output_root=str(tmp_path / "out"), datasets_root=str(tmp_path / "datasets"), progress=False,
                  say=lambda *a: None)
    results = run_experiment(spec, results_dir=str(tmp_path / "results"), **kwargs)
    assert json.load(open(tmp_path / "results" / "tiny.json")) == results
    assert [(r["model"], r["split"], r["protocol"]) for r in results["rows"]] == [
        ("control", "test", "scene"), ("implicit_object", "test", "scene"), ("implicit_object", "test", "episode")]
    for row in results["rows"]:
        assert row["seeds"] == [0, 1] and len(row["ap50"]) == 2 and row["num_images"] == 4
        assert all(v is None or 0.0 <= v <= 100.0 for v in row["ap50"])
    # the base once; the memory precomputed once; each arm once per seed; 6 evaluations
    stages = results["stages_run"]
    assert stages.count("train:base") == 1 and stages.count("precompute:implicit_object") == 1
    assert sorted(s for s in stages if s.startswith("train:") and s != "train:base") == [
        "train:control seed 0", "train:control seed 1", "train:implicit_object seed 0", "train:implicit_object seed 1"]
    assert len([s for s in stages if s.startswith("eval:")]) == 6
    # the seeds' fine-tunings differ only by SEED; the control reads no memory, the memory arm the precomputed one
    runner = ExperimentRunner(spec, **kwargs)
    a, b = runner.finetune_config(spec.arm("control"), 0), runner.finetune_config(spec.arm("control"), 1)
    assert (a.SEED, b.SEED) == (0, 1) and a.SOLVER.BASE_LR == b.SOLVER.BASE_LR == 0.0001
    assert a.MODEL.WEIGHTS == os.path.join(str(tmp_path / "out"), "tiny", "base", "model_final.pth")
    memory = runner.finetune_config(spec.arm("implicit_object"), 0)
    folder, name = os.path.split(memory.MODEL.MEMORY.PRECOMPUTED_PATH)
    assert name == "memory.pth" and os.path.basename(os.path.dirname(folder)) == "memories"
    assert (memory.SOLVER.MAX_ITER, memory.SOLVER.WARMUP_ITERS) == (a.SOLVER.MAX_ITER, a.SOLVER.WARMUP_ITERS)
    assert all(row["finetune_iterations"] == 1 for row in results["rows"])
    # an arm's own fine-tuning length
    longer = load_experiment(write_yaml(tmp_path, tiny_experiment(arms=[
        {"model": "control", "config": BASE}, {"model": "control_7", "config": BASE, "iterations": 7}],
        evaluations=[{"splits": ["test"]}]), "long.yaml"))
    long_runner = ExperimentRunner(longer, **kwargs)
    assert [long_runner.finetune_config(arm, 0).SOLVER.MAX_ITER for arm in longer.arms] == [1, 7]
    # every stage records the commit of the code that made it, and each row the commits of the stages it used
    for row in results["rows"]:
        commits = row["stage_commits"]
        assert commits["base"] == results["commit"] and commits["finetune"] == [results["commit"]] * 2
        assert commits["evaluation"] == [results["commit"]] * 2
        assert commits["memory"] == (results["commit"] if row["model"] == "implicit_object" else None)
    # and the machine: torch's threads and version, the CPU's model name and the instruction set its kernels use
    assert (results["machine"]["threads"], results["machine"]["torch"]) == (torch.get_num_threads(), torch.__version__)
    assert isinstance(results["machine"]["cpu"], str) and results["machine"]["cpu"]
    assert results["machine"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    base_stamp = json.load(open(os.path.join(str(tmp_path / "out"), "tiny", "base", "stamp.json")))
    assert base_stamp["machine"] == results["machine"]
    # a second run reuses every stage and gives the same numbers
    again = ExperimentRunner(spec, **kwargs)
    rerun = again.run()
    assert again.ran == [] and rerun["rows"] == results["rows"]
    # the commit is not part of a stage's key: stages made at another commit are reused, and the rows name it
    out = os.path.join(str(tmp_path / "out"), "tiny")
    memory_stamp = glob.glob(os.path.join(out, "memories", "*", "stamp.json"))
    assert len(memory_stamp) == 1
    for stamp_path in (os.path.join(out, "base", "stamp.json"), memory_stamp[0],
                       os.path.join(out, "implicit_object", "seed1", "stamp.json")):
        record = json.load(open(stamp_path))
        assert record["commit"] == results["commit"]
        json.dump(dict(record, commit="0ld"), open(stamp_path, "w"))
    older = ExperimentRunner(spec, **kwargs)
    older_results = older.run()
    assert older.ran == []
    assert [r["ap50"] for r in older_results["rows"]] == [r["ap50"] for r in results["rows"]]
    control_row, memory_row = older_results["rows"][0], older_results["rows"][1]
    assert control_row["stage_commits"] == dict(results["rows"][0]["stage_commits"], base="0ld")
    assert memory_row["stage_commits"]["memory"] == "0ld"
    assert memory_row["stage_commits"]["finetune"] == [results["commit"], "0ld"]

    # a stage trained before the project gained a config key (absent from its saved config.yaml; today at its
    # default) is still the same training; a value that differs, or a config.yaml that another run began since,
    # trains again
    seed0 = os.path.join(str(tmp_path / "out"), "tiny", "control", "seed0")
    config_yaml, stamp = os.path.join(seed0, "config.yaml"), os.path.join(seed0, "stamp.json")

    def save(text, stamp_text=None):
        with open(config_yaml, "w") as f:
            f.write(text)
        with open(stamp, "w") as f:
            json.dump({"config_sha1": hashlib.sha1((stamp_text or text).encode()).hexdigest()}, f)

    text = open(config_yaml).read()
    assert "    MAX_CELLS: 4000000\n" in text
    save(text.replace("    MAX_CELLS: 4000000\n", ""))
    third = ExperimentRunner(spec, **kwargs)
    third.run()
    assert third.ran == []
    save(text.replace("MAX_ITER: 1\n", "MAX_ITER: 2\n"))
    fourth = ExperimentRunner(spec, **kwargs)
    fourth.run()
    assert "train:control seed 0" in fourth.ran and "train:control seed 1" not in fourth.ran
    save(text, stamp_text="another config")
    fifth = ExperimentRunner(spec, **kwargs)
    fifth.run()
    assert "train:control seed 0" in fifth.ran

    # an experiment that extends this one evaluates its trainings, without training again, here with a test-time
    # variant: the classifier's embeddings replaced by the synonyms' (no retraining)
    synonyms = "datasets/metadata/mp3d_clip_synonyms.npy"
    more = load_experiment(write_yaml(tmp_path, {"extends": "tiny", "evaluations": [
        {"splits": ["test"], "models": ["control"], "name": "synonyms",
         "opts": ["MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH", synonyms]}]}, "tiny_more.yaml"))
    assert more.name == "tiny_more" and more.cache_name == "tiny" and more.splits == spec.splits
    assert [a.model for a in more.arms] == [a.model for a in spec.arms]
    extended = ExperimentRunner(more, **kwargs)
    more_results = extended.run()
    assert sorted(extended.ran) == ["eval:control:0:test:scene", "eval:control:1:test:scene"]  # no training
    assert more_results["cache"] == "tiny"
    [row] = more_results["rows"]
    assert (row["model"], row["variant"], row["eval_opts"]) == ("control", "synonyms",
                                                                ["MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH", synonyms])
    eval_cfg, model = extended.evaluation_model(more.arm("control"), 0, "test", "scene", "synonyms",
                                                more.evaluations[0].opts)
    assert eval_cfg.OUTPUT_DIR.endswith(os.path.join("control", "seed0", "eval_test_scene_synonyms"))
    # the synonyms' rows of the file, normalised, are the classifier's class embeddings (hand: numpy)
    import numpy as np
    rows = np.load(os.path.join(REPO, synonyms)).astype(np.float32)
    rows = rows[list(eval_cfg.MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_ROWS)]
    rows = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    box_predictor = model.roi_heads.box_predictor
    box_predictor = box_predictor[-1] if isinstance(box_predictor, torch.nn.ModuleList) else box_predictor
    assert np.allclose(box_predictor.cls_score.class_embeddings.numpy(), rows, atol=1e-6)
    # cached as its own evaluation: the run again reuses everything
    again = ExperimentRunner(more, **kwargs)
    assert again.run()["rows"] == more_results["rows"] and again.ran == []

    # another base (here with a linear classifier), trained once under base_<name>/, and an arm fine-tuned from it
    linear = ["MODEL.ROI_HEADS.NAME", "CustomCascadeROIHeads", "DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]
    other = load_experiment(write_yaml(tmp_path, {
        "extends": "tiny", "bases": {"linear": {"opts": linear}},
        "arms": [{"model": "control_linear", "config": BASE, "opts": linear, "base": "linear"}],
        "evaluations": [{"splits": ["test"], "models": ["control_linear"]}]}, "tiny_linear.yaml"))
    assert other.bases["linear"].iterations == spec.base.iterations and other.bases["linear"].opts == tuple(linear)
    with_linear = ExperimentRunner(other, **kwargs)
    [row] = with_linear.run()["rows"]
    assert row["base"] == "linear" and with_linear.ran.count("train:base linear") == 1
    assert "train:base" not in with_linear.ran  # the experiment's own base is reused
    cfg = with_linear.finetune_config(other.arm("control_linear"), 0)
    assert cfg.MODEL.WEIGHTS == os.path.join(str(tmp_path / "out"), "tiny", "base_linear", "model_final.pth")
    from embodied_bench.diagnostics import load_config
    trained = load_config(os.path.join(str(tmp_path / "out"), "tiny", "base_linear", "config.yaml"))
    assert trained.MODEL.ROI_HEADS.NAME == "CustomCascadeROIHeads"

    # a base trained on from the base's final weights (start: base), for its own iterations and steps
    more_iterations = load_experiment(write_yaml(tmp_path, {
        "extends": "tiny", "bases": {"longer": {"start": "base", "iterations": 2, "steps": [1], "opts": NARROW}},
        "arms": [{"model": "control_longer", "config": BASE, "base": "longer", "opts": NARROW}],
        "evaluations": [{"splits": ["test"], "models": ["control_longer"]}]}, "tiny_longer.yaml"))
    longer = ExperimentRunner(more_iterations, **kwargs)
    longer.run()
    assert longer.ran.count("train:base longer") == 1 and "train:base" not in longer.ran
    trained = load_config(os.path.join(str(tmp_path / "out"), "tiny", "base_longer", "config.yaml"))
    assert trained.MODEL.WEIGHTS == os.path.join(str(tmp_path / "out"), "tiny", "base", "model_final.pth")
    assert trained.SOLVER.MAX_ITER == 2 and tuple(trained.SOLVER.STEPS) == (1,)

    # a split of its own (longer walks to evaluate on), generated in the extended experiment's cache; nothing trained
    walks = load_experiment(write_yaml(tmp_path, {
        "extends": "tiny", "splits": {"test_long": {"style": "test", "scenes": 1, "episodes": 3, "frames": 2,
                                                    "seed": 3}},
        "evaluations": [{"splits": ["test_long"], "protocol": "scene_x2", "models": ["control"]}]}, "tiny_walks.yaml"))
    assert set(walks.splits) == {"train", "test", "test_long"}
    walking = ExperimentRunner(walks, **kwargs)
    [row] = walking.run()["rows"]
    assert sorted(walking.ran) == ["eval:control:0:test_long:scene_x2", "eval:control:1:test_long:scene_x2",
                                   "split:test_long"]
    assert row["num_images"] == 2 * 3 * 2  # its 3 episodes of 2 frames, walked twice
    assert os.path.isdir(str(tmp_path / "datasets" / "synthetic" / "tiny_test_long"))

    # the base retrained (here: its checkpoint rewritten later): what started from it trains again, nothing else
    base_final = os.path.join(str(tmp_path / "out"), "tiny", "base", "model_final.pth")
    later = os.path.getmtime(base_final) + 60
    os.utime(base_final, (later, later))
    retrained = ExperimentRunner(more_iterations, **kwargs)
    retrained.run()
    assert sorted(s for s in retrained.ran if s.startswith("train:")) == [
        "train:base longer", "train:control_longer seed 0", "train:control_longer seed 1"]
    unchanged = ExperimentRunner(more_iterations, **kwargs)
    unchanged.run()
    assert unchanged.ran == []


@pytest.mark.parametrize("data, message", [
    ({"extends": "tiny", "evaluations": [{"splits": ["test"]}], "seeds": [5]},
     r"\(top level\): unknown keys \['seeds'\]"),
    ({"extends": "nowhere", "evaluations": [{"splits": ["test"]}]}, r"extends: experiment file not found"),
    ({"extends": "child", "evaluations": [{"splits": ["test"]}]}, r"extends: an experiment cannot extend itself"),
    ({"extends": "tiny", "evaluations": [{"splits": ["test"], "opts": ["TEST.X", "1"]}]},
     r"evaluations\[0\].name: an evaluation with opts needs a name"),
    ({"extends": "tiny", "arms": [{"model": "control", "config": BASE}], "evaluations": [{"splits": ["test"]}]},
     r"arms\[2\].model: expected a new model name"),
    ({"extends": "tiny", "arms": [{"model": "x", "config": BASE, "base": "linear"}],
      "evaluations": [{"splits": ["test"]}]}, r"arms\[2\].base: not one of the bases \[\]"),
    ({"extends": "tiny", "splits": {"test": {"style": "test", "scenes": 1, "episodes": 1, "frames": 2, "seed": 1}},
      "evaluations": [{"splits": ["test"]}]}, r"splits: \['test'\] are splits of .*tiny.yaml already"),
    ({"extends": "tiny", "bases": {"linear": {"seed": 1}}, "evaluations": [{"splits": ["test"]}]},
     r"bases.linear: unknown keys \['seed'\]"),
    ({"extends": "tiny", "bases": {"linear": {"start": "scratch"}}, "evaluations": [{"splits": ["test"]}]},
     r"bases.linear.start: expected 'base' \(train on from the base's final weights\), got 'scratch'"),
])
def test_extending_experiment_errors_name_the_file_and_key(tmp_path, data, message):
    write_yaml(tmp_path, tiny_experiment())
    with pytest.raises(ValueError, match=r"child.yaml: " + message):
        load_experiment(write_yaml(tmp_path, data, "child.yaml"))


def results_file(tmp_path, rows, name="hand"):
    folder = tmp_path / "results"
    folder.mkdir(exist_ok=True)
    data = {"experiment": name, "commit": "abc123", "description": "hand-made numbers", "config": "x.yaml",
            "seeds": [0, 1, 2], "splits": {}, "base_iterations": 10, "finetune_iterations": 5, "rows": rows,
            "wall_time_s": 12.0}
    (folder / f"{name}.json").write_text(json.dumps(data))
    return folder


def test_precomputed_memory_is_shared_by_arms_that_write_the_same_memory():
    from embodied_bench.diagnostics import load_config
    from embodied_bench.experiments.runner import memory_write_config

    config = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"

    def key(*opts):
        return memory_write_config(load_config(config, list(opts)))

    paper = key()
    # only the read (lambda, W_m's init), online training writes and the output path: the same memory
    assert key("MODEL.MEMORY.WEIGHT", "20.0", "MODEL.MEMORY.PROJ_INIT", "xavier", "MODEL.MEMORY.WRITE_IN_TRAINING",
               "True", "MODEL.MEMORY.PRECOMPUTED_PATH", "x.pth", "SOLVER.BASE_LR", "0.1", "OUTPUT_DIR", "/x") == paper
    # what is written, by which weights, from which frames: another memory
    # a write key added later, set to its default, leaves the key as it was before the key existed
    assert key("MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES", "False") == paper
    assert "NORMALIZE_OBJECT_FEATURES" not in paper
    for opts in (("MODEL.MEMORY.SCORE_THRESH", "0.5"), ("MODEL.MEMORY.ORACLE_WRITE", "text_embedding"),
                 ("MODEL.MEMORY.NORMALIZE_OBJECT_FEATURES", "True"),
                 ("MODEL.MEMORY.CELL_SIZE", "0.1"), ("MODEL.WEIGHTS", "other.pth"), ("INPUT.MIN_SIZE_TEST", "240"),
                 ("DATASETS.TRAIN", "('embodied_synthetic_val',)")):
        assert key(*opts) != paper, opts


@pytest.mark.slow
def test_a_saved_config_with_the_mappers_noise_keys_at_zero_is_the_same_training(tmp_path):
    """INPUT.DEPTH_NOISE, INPUT.POSE_NOISE_POSITION, INPUT.POSE_NOISE_HEADING, INPUT.GEOMETRY_NOISE_FACTOR and
    INPUT.NOISE_SEED (keys configs saved by trainings may hold, which the project's configs do not) at 0 change nothing:
    the training that saved them is today's config's; any of them at another value made another training; and the
    key of a precomputed memory is the one the memories cached with those keys (at 0) have."""
    from embodied_bench.diagnostics import load_config
    from embodied_bench.experiments.runner import memory_write_config, trained_with

    cfg = load_config(MEMORY)
    config_yaml, stamp = str(tmp_path / "config.yaml"), str(tmp_path / "stamp.json")

    def saved_with(memory_enabled=False, **keys):
        text = yaml.safe_load(cfg.dump())
        text["INPUT"].update(keys)
        text["MODEL"]["MEMORY"]["ENABLED"] = memory_enabled
        text = yaml.safe_dump(text)
        with open(config_yaml, "w") as f:
            f.write(text)
        with open(stamp, "w") as f:
            json.dump({"config_sha1": hashlib.sha1(text.encode()).hexdigest()}, f)
        return trained_with(cfg, config_yaml, stamp)

    zero = dict(DEPTH_NOISE=0.0, POSE_NOISE_POSITION=0.0, POSE_NOISE_HEADING=0.0, GEOMETRY_NOISE_FACTOR=0.0,
                NOISE_SEED=0)
    assert saved_with() and saved_with(**zero)
    # memory switched on both ways (the meta-architecture and MODEL.MEMORY.ENABLED) is the same training
    assert cfg.MODEL.META_ARCHITECTURE == "EmbodiedDetector" and saved_with(memory_enabled=True)
    enabled = cfg.clone()
    enabled.defrost()
    enabled.MODEL.MEMORY.ENABLED = True
    assert memory_write_config(enabled) == memory_write_config(cfg)
    assert not saved_with(**dict(zero, GEOMETRY_NOISE_FACTOR=2.0))
    assert not saved_with(**dict(zero, DEPTH_NOISE=0.1))
    assert not saved_with(**dict(zero, MIN_SIZE_TEST=cfg.INPUT.MIN_SIZE_TEST + 1))  # another value of a kept key
    # the memory's key: the INPUT part as it was dumped with those keys at 0 (hand: YAML keys in sorted order)
    key = memory_write_config(cfg)
    inputs = yaml.safe_load(cfg.INPUT.dump())
    inputs.update(zero)
    assert yaml.safe_dump(inputs) in key


def test_summary_is_median_and_range():
    assert summarize([10.0, 12.0, 11.0]) == {"median": 11.0, "min": 10.0, "max": 12.0, "n": 3}
    assert summarize([None, 5.0, float("nan"), 7.0]) == {"median": 6.0, "min": 5.0, "max": 7.0, "n": 2}
    assert summarize([None]) is None


def test_report_tables_and_figures_from_hand_made_results(tmp_path):
    rows = [
        {"model": "control", "split": "test", "protocol": "scene", "ap50": [10.0, 12.0, 11.0],
         "per_stage": {"1-10": [9.0, 10.0, 11.0], "11-25": [10.0, 11.0, 12.0]}},
        {"model": "implicit_object", "split": "test", "protocol": "scene", "ap50": [14.0, 13.0, 15.0],
         "per_stage": {"1-10": [12.0, 12.0, 12.0], "11-25": [15.0, 14.0, 16.0]}},
        {"model": "control", "split": "ood", "protocol": "scene", "ap50": [5.0, 9.0, 7.0], "per_stage": {}},
        {"model": "implicit_object", "split": "ood", "protocol": "scene", "ap50": [8.0, 6.0, 10.0], "per_stage": {}},
        {"model": "implicit_object", "split": "test", "protocol": "episode", "ap50": [12.5, None, 11.5],
         "per_stage": {}},
        # arms fine-tuned longer than the experiment's 5 iterations compare with the control fine-tuned as long
        {"model": "control_1000", "split": "test", "protocol": "scene", "ap50": [20.0, 21.0, 22.0], "per_stage": {},
         "finetune_iterations": 1000},
        {"model": "implicit_object_1000", "split": "test", "protocol": "scene", "ap50": [25.0, 24.0, 26.0],
         "per_stage": {}, "finetune_iterations": 1000},
        {"model": "control", "split": "test", "protocol": "scene", "ap50": [3.0, 4.0, 5.0], "per_stage": {},
         "variant": "synonyms", "eval_opts": ["MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH", "syn.npy"]},
        {"model": "implicit_object", "split": "test", "protocol": "scene", "ap50": [6.0, 6.0, 6.0], "per_stage": {},
         "variant": "synonyms", "eval_opts": ["MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH", "syn.npy"]},
    ]
    folder = results_file(tmp_path, rows)
    (folder / "headroom").mkdir()
    fractions = [{"found_seen_before": 0.5, "found_first_time": 0.1, "recoverable": 0.25, "never_seen": 0.15},
                 {"found_seen_before": 0.4, "found_first_time": 0.1, "recoverable": 0.3, "never_seen": 0.2},
                 {"found_seen_before": 0.6, "found_first_time": 0.1, "recoverable": 0.2, "never_seen": 0.1}]
    (folder / "headroom" / "hand.json").write_text(json.dumps({"commit": "abc123", "command": "tools/x.py hand", "rows": [
        {"model": "control", "split": "test", "protocol": "scene", "headroom": [{"fractions": f} for f in fractions]}]}))
    text = write_report(str(folder), str(tmp_path / "results.md"))
    assert (tmp_path / "results.md").read_text() == text
    lines = text.splitlines()
    assert "| model | test | ood | test: gain over its control | ood: gain over its control |" in lines
    assert "| control | 11.00 [10.00–12.00] | 7.00 [5.00–9.00] |  |  |" in lines
    # test: 14 - 11 = +3 and 13 > 12 (ranges apart); ood: 8 - 7 = +1 and [6, 10] meets [5, 9] (overlap); per seed
    # (0, 1, 2): test 14 - 10, 13 - 12, 15 - 11; ood 8 - 5, 6 - 9, 10 - 7
    assert ("| implicit_object | 14.00 [13.00–15.00] | 8.00 [6.00–10.00] | +3.00 (ranges apart; per seed +4.00 "
            "+1.00 +4.00) | +1.00 (ranges overlap; per seed +3.00 -3.00 +3.00) |") in lines
    assert "| implicit_object | 12.00 [11.50–12.50] |" in lines  # the episode protocol: two finite seeds
    # 25 - 21 = +4 against control_1000 (not against the 5-iteration control's 11)
    assert ("| implicit_object_1000 | 25.00 [24.00–26.00] | – | +4.00 (ranges apart; per seed +5.00 +3.00 +4.00) vs "
            "control_1000 |  |") in lines
    assert "| control_1000 | 21.00 [20.00–22.00] | – |  |  |" in lines
    assert "commit `abc123`" in text
    # rows that do not say which commits made their stages are flagged, each model once
    assert ("**Stage commits not recorded** (every row): these stages were cached before stages recorded the commit "
            "that made them; each may come from an earlier commit than `abc123`.") in lines
    # the headroom table: percent, median [min-max] over the three seeds
    assert ("| control | test | scene | 50.00 [40.00–60.00] | 10.00 [10.00–10.00] | 25.00 [20.00–30.00] | 15.00 [10.00–20.00] |"
            in lines)
    # a test-time variant gets its own table, headed by what it changed
    assert ("Protocol `scene`, evaluation `synonyms` (at test time: `MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH "
            "syn.npy`):") in lines
    at = lines.index("Protocol `scene`, evaluation `synonyms` (at test time: `MODEL.ROI_BOX_HEAD.ZEROSHOT_WEIGHT_PATH "
                     "syn.npy`):")
    assert lines[at + 2] == "| model | test | test: gain over its control |"
    assert lines[at + 4] == "| control | 4.00 [3.00–5.00] |  |"
    assert lines[at + 5] == "| implicit_object | 6.00 [6.00–6.00] | +2.00 (ranges apart; per seed +3.00 +2.00 +1.00) |"
    # AP50 by stage: median [range] per stage; gains of the medians: 1-10 12 - 10 = +2, 11-25 15 - 11 = +4
    assert ("| model | split (protocol) | episodes 1-10 | episodes 11-25 | 1-10: gain | 11-25: gain |") in lines
    assert "| control | test (scene) | 10.00 [9.00–11.00] | 11.00 [10.00–12.00] |  |  |" in lines
    assert ("| implicit_object | test (scene) | 12.00 [12.00–12.00] | 15.00 [14.00–16.00] | +2.00 | +4.00 |"
            in lines)
    for kind in ("ap50", "stages"):
        image = Image.open(folder / f"hand_{kind}.png")
        assert image.size[0] > 100 and f"](results/hand_{kind}.png)" in text


def test_report_names_the_rows_whose_stages_another_commit_made(tmp_path):
    same = {"base": "abc123", "memory": None, "finetune": ["abc123"] * 2, "evaluation": ["abc123"] * 2}
    rows = [{"model": "control", "split": "test", "protocol": "scene", "ap50": [1.0, 2.0], "per_stage": {},
             "stage_commits": same},
            {"model": "implicit_object", "split": "test", "protocol": "scene", "ap50": [3.0, 4.0], "per_stage": {},
             "stage_commits": dict(same, memory="abc123")}]
    text = write_report(str(results_file(tmp_path, rows)), str(tmp_path / "results.md"), figures=False)
    assert ("Every row's stages (base, memory, fine-tunings, evaluations) were made at commit `abc123`."
            in text.splitlines())
    data = json.load(open(tmp_path / "results" / "hand.json"))
    data["machine"] = {"cpu": "AMD EPYC", "cpu_capability": "AVX512", "threads": 2, "torch": "2.14.1"}
    (tmp_path / "results" / "hand.json").write_text(json.dumps(data))
    text = write_report(str(tmp_path / "results"), str(tmp_path / "results.md"), figures=False)
    assert ("for the stages that were not reused; machine: cpu AMD EPYC, cpu_capability AVX512, threads 2, "
            "torch 2.14.1") in text
    rows[1]["stage_commits"] = dict(same, memory="0ld", finetune=["abc123", "e4dc57b"])
    rows.append(dict(rows[1], split="ood"))  # the same model on another split: named once
    text = write_report(str(results_file(tmp_path, rows)), str(tmp_path / "results.md"), figures=False)
    assert ("**Stages made at another commit than `abc123`** (cached stages reused; their numbers are what that code "
            "gave): implicit_object: `0ld`, `e4dc57b`.") in text.splitlines()
    assert "Every row's stages" not in text and "not recorded" not in text
    rows.append({"model": "explicit_object", "split": "test", "protocol": "scene", "ap50": [5.0, 6.0],
                 "per_stage": {}})  # a row from before stage commits were recorded
    text = write_report(str(results_file(tmp_path, rows)), str(tmp_path / "results.md"), figures=False)
    assert ("**Stage commits not recorded** (explicit_object): these stages were cached before stages recorded the "
            "commit that made them; each may come from an earlier commit than `abc123`.") in text.splitlines()


def test_noise_factor_and_the_noise_figure(tmp_path):
    keys = ["MODEL.MEMORY.NOISE.DEPTH_STD", "MODEL.MEMORY.NOISE.POSITION_STD", "MODEL.MEMORY.NOISE.HEADING_STD"]

    def opts(depth, position, heading):
        return [keys[0], depth, keys[1], position, keys[2], heading]

    assert noise_factor([]) == 0.0 and noise_factor(["MODEL.MEMORY.SCORE_THRESH", "0.3"]) == 0.0
    assert noise_factor(opts(0.2, 0.2, 0.02)) == pytest.approx(2.0)  # twice 0.1 m, 0.1 m, 0.01 rad
    assert noise_factor(opts("1.0", "1.0", "0.1")) == pytest.approx(10.0)  # opts as the command line gives them
    assert noise_factor(opts(0.2, 0.1, 0.01)) is None  # not one multiple of the paper's sigma
    assert noise_factor([keys[0], 0.5]) is None  # depth noise alone
    rows = [{"model": "control", "split": "test", "protocol": "scene", "ap50": [10.0, 11.0, 12.0], "per_stage": {},
             "opts": []}]
    rows += [{"model": f"implicit_object_noise{f}", "split": "test", "protocol": "scene", "per_stage": {},
              "ap50": [14.0 - f, 15.0 - f, 16.0 - f], "opts": opts(0.1 * f, 0.1 * f, 0.01 * f)} for f in (1, 2, 5)]
    folder = results_file(tmp_path, rows)
    text = write_report(str(folder), str(tmp_path / "results.md"))
    assert "](results/hand_noise.png)" in text and Image.open(folder / "hand_noise.png").size[0] > 100
    # results without noise opts have no noise figure
    (tmp_path / "plain").mkdir()
    plain = results_file(tmp_path / "plain", [dict(r, opts=[]) for r in rows])
    assert "hand_noise.png" not in write_report(str(plain), str(tmp_path / "plain.md"))
    assert not (plain / "hand_noise.png").exists()


def test_report_rejects_a_file_that_is_not_a_result(tmp_path):
    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "bad.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(ValueError, match=r"bad.json: not an experiment result"):
        write_report(str(folder), str(tmp_path / "results.md"))


@pytest.mark.slow
def test_run_experiments_tool_report_only(tmp_path):
    folder = results_file(tmp_path, [{"model": "control", "split": "test", "protocol": "scene", "ap50": [1.0, 2.0, 3.0],
                                      "per_stage": {}}])
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results table: hand, protocol scene, splits test -->\n<!-- end of results table -->\n")
    result = subprocess.run([sys.executable, os.path.join(REPO, "tools", "run_experiments.py"), "--report-only",
                             "--results-dir", str(folder), "--report", str(tmp_path / "out.md"),
                             "--readme", str(readme)],
                            capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert "| control | 2.00 [1.00–3.00] |" in (tmp_path / "out.md").read_text()
    assert "| control | 2.00 |  |" in readme.read_text().splitlines()


def test_the_commit_stamp_ignores_the_results_the_harness_writes(tmp_path):
    from embodied_bench.provenance import git_commit

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "docs" / "results" / "main.json").write_text("{}")
    (tmp_path / "docs" / "results.md").write_text("# Results\n")
    (tmp_path / "README.md").write_text("# Title\n")
    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "one")
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert git_commit(str(tmp_path)) == sha
    (tmp_path / "docs" / "results" / "main.json").write_text('{"rows": []}')  # a run's own output
    (tmp_path / "docs" / "results.md").write_text("# Results\nmore\n")
    (tmp_path / "README.md").write_text("# Title\na regenerated table\n")
    assert git_commit(str(tmp_path)) == sha
    (tmp_path / "code.py").write_text("x = 2\n")  # the code differs from the commit
    assert git_commit(str(tmp_path)) == sha + "-dirty"


@pytest.mark.slow
def test_an_interrupted_stage_resumes_to_the_weights_of_one_never_stopped(tmp_path, monkeypatch):
    from embodied_bench.diagnostics import BenchmarkTrainer

    spec = load_experiment(write_yaml(tmp_path, tiny_experiment(base={
        "config": BASE, "split": "train", "iterations": 5, "seed": 0, "opts": ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]})))
    said = []
    kwargs = dict(datasets_root=str(tmp_path / "datasets"), progress=False, say=said.append, resume_every=2)
    straight = ExperimentRunner(spec, output_root=str(tmp_path / "straight"), **kwargs).base()
    run_step = BenchmarkTrainer.run_step

    def stop_at_4(trainer):
        if trainer.iter == 4:
            raise KeyboardInterrupt("killed")
        run_step(trainer)

    monkeypatch.setattr(BenchmarkTrainer, "run_step", stop_at_4)
    first = ExperimentRunner(spec, output_root=str(tmp_path / "resumed"), **kwargs)
    first.commit = "1st"  # the code the interrupted run ran at
    with pytest.raises(KeyboardInterrupt):
        first.base()
    monkeypatch.setattr(BenchmarkTrainer, "run_step", run_step)
    runner = ExperimentRunner(spec, output_root=str(tmp_path / "resumed"), **kwargs)
    runner.commit = "2nd"
    resumed = runner.base()
    assert "[tiny] training base (5 iterations, resumed after iteration 3)" in said
    assert runner.ran == ["train:base"]
    # the stamp names both commits the training ran at, and rows name them
    stamp = json.load(open(os.path.join(os.path.dirname(resumed), "stamp.json")))
    assert (stamp["commit"], stamp["commits"]) == ("2nd", ["1st", "2nd"])
    assert runner._stamped_commit(resumed) == "1st+2nd"
    a, b = torch.load(straight, weights_only=False)["model"], torch.load(resumed, weights_only=False)["model"]
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_a_cross_fitted_memory_writes_each_fold_with_the_base_that_never_saw_it(tmp_path):
    from detectron2.data import DatasetCatalog

    from embodied_bench.experiments.folds import fold_dataset, fold_scene_ids

    two_scenes = {"train": {"style": "train", "scenes": 2, "episodes": 2, "frames": 2, "seed": 1},
                  "test": {"style": "test", "scenes": 1, "episodes": 2, "frames": 2, "seed": 2}}
    arm = {"model": "implicit_object_cross_fitted", "config": MEMORY, "precompute": True,
           "opts": ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW] + KEEP_ALL, "cross_fit": ["fold0", "fold1"]}
    spec = load_experiment(write_yaml(tmp_path, tiny_experiment(
        splits=two_scenes, bases={"fold0": {"hold_out": [0, 2], "opts": NARROW},
                                       "fold1": {"hold_out": [1, 2], "opts": NARROW}},
        arms=tiny_experiment()["arms"] + [arm],
        evaluations=[{"splits": ["test"], "models": ["implicit_object_cross_fitted"]}])))
    assert spec.bases["fold1"].hold_out == (1, 2) and spec.arm("implicit_object_cross_fitted").cross_fit == (
        "fold0", "fold1")
    runner = ExperimentRunner(spec, output_root=str(tmp_path / "out"), datasets_root=str(tmp_path / "datasets"),
                              progress=False, say=lambda *a: None)
    results = runner.run()
    train = runner.datasets()["train"]
    scenes = list(dict.fromkeys(str(d["scene_id"]) for d in DatasetCatalog.get(train)))
    assert len(scenes) == 2 and fold_scene_ids(DatasetCatalog.get(train), 1, 2) == [scenes[1]]
    # each fold base trained on the other fold's scene alone
    for name, kept in (("fold0", scenes[1]), ("fold1", scenes[0])):
        trained = json.load(open(os.path.join(str(tmp_path / "out"), "tiny", f"base_{name}", "stamp.json")))
        assert trained["commit"] == results["commit"]
        config = yaml.safe_load(open(os.path.join(str(tmp_path / "out"), "tiny", f"base_{name}", "config.yaml")))
        [dataset] = config["DATASETS"]["TRAIN"]
        assert {str(d["scene_id"]) for d in DatasetCatalog.get(dataset)} == {kept}
    [row] = results["rows"]
    assert row["stage_commits"]["memory_bases"] == [results["commit"]] * 2
    assert "precompute:implicit_object_cross_fitted" in results["stages_run"]
    # the merged file: both scenes, in the split's order; each scene's memory is what the base that held its fold
    # out writes walking that scene alone, and not what the base (trained on it) writes
    merged = torch.load(runner.precomputed_memory(spec.arm("implicit_object_cross_fitted")), weights_only=False)
    assert list(merged["streams"]) == scenes
    from detectron2.checkpoint import DetectionCheckpointer

    from embodied_bench.diagnostics import BenchmarkTrainer, load_config, precompute_benchmark_memory

    def walk(weights, fold, path):
        cfg = load_config(MEMORY, ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW, "INPUT.MIN_SIZE_TEST", "48",
                                   "INPUT.MAX_SIZE_TEST", "64", "MODEL.WEIGHTS", weights,
                                   "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.DEVICE", "cpu"] + KEEP_ALL)
        model = BenchmarkTrainer.build_model(cfg)
        DetectionCheckpointer(model).load(weights)
        precompute_benchmark_memory(cfg, model, [fold_dataset(train, fold, 2)], path, progress=False)
        [(sid, stream)] = torch.load(path, weights_only=False)["streams"].items()
        assert sid == scenes[fold]
        return stream["state"]

    for fold, name in ((0, "fold0"), (1, "fold1")):
        alone = walk(runner.base(name), fold, str(tmp_path / f"alone{fold}.pth"))
        by_base = walk(runner.base(), fold, str(tmp_path / f"base{fold}.pth"))
        mine = merged["streams"][scenes[fold]]["state"]
        assert set(mine) == set(alone)
        for key, value in alone.items():
            assert torch.equal(mine[key], value) if isinstance(value, torch.Tensor) else mine[key] == value, key
        assert mine["features"].numel() > 0
        assert mine["features"].shape != by_base["features"].shape or not torch.equal(mine["features"],
                                                                                       by_base["features"])


def test_readme_tables_are_regenerated_between_their_markers(tmp_path):
    from embodied_bench.experiments import update_readme_tables

    rows = [
        {"model": "control", "split": "test", "protocol": "scene", "ap50": [10.0, 12.0, 11.0], "per_stage": {}},
        {"model": "control", "split": "ood", "protocol": "scene", "ap50": [5.0, 9.0, 7.0], "per_stage": {}},
        {"model": "implicit_object", "split": "test", "protocol": "scene", "ap50": [14.0, 13.0, 15.0],
         "per_stage": {}},
        {"model": "implicit_object", "split": "ood", "protocol": "scene", "ap50": [8.0, 6.0, 10.0], "per_stage": {}},
        # another protocol and a test-time variant stay out of a table of protocol scene
        {"model": "implicit_object", "split": "test", "protocol": "episode", "ap50": [1.0, 1.0, 1.0],
         "per_stage": {}},
        {"model": "implicit_object", "split": "test", "protocol": "scene", "ap50": [2.0, 2.0, 2.0], "per_stage": {},
         "variant": "synonyms"},
    ]
    folder = results_file(tmp_path, rows)
    readme = tmp_path / "README.md"
    start = "<!-- results table: hand, protocol scene, splits test ood -->"
    end = "<!-- end of results table -->"
    readme.write_text(f"# Title\n\nProse before.\n\n{start}\n| stale | table |\n{end}\n\nProse after.\n")
    assert update_readme_tables(str(readme), str(folder)) == 1
    # medians: control 11 and 7; implicit 14 (+3, 13 > 12: apart) and 8 (+1, [6, 10] meets [5, 9])
    assert readme.read_text() == (
        f"# Title\n\nProse before.\n\n{start}\n"
        "| model | test | ood | test gain | ood gain |\n| --- | --- | --- | --- | --- |\n"
        "| control | 11.00 | 7.00 |  |  |\n"
        "| implicit_object | 14.00 | 8.00 | +3.00 (apart) | +1.00 |\n"
        f"{end}\n\nProse after.\n")
    again = readme.read_text()
    assert update_readme_tables(str(readme), str(folder)) == 1 and readme.read_text() == again
    # a marker naming what is not there fails, naming the README's line and what is missing; the file is kept
    for marker, message in [("<!-- results table: gone, protocol scene, splits test -->", "gone.json"),
                            ("<!-- results table: hand, protocol scene_x2, splits test -->", "'scene_x2'"),
                            ("<!-- results table: hand, protocol scene, splits test val -->", "['val']")]:
        readme.write_text(f"x\n{marker}\n{end}\n")
        with pytest.raises(ValueError, match=re.escape("README.md:2: ") + ".*" + re.escape(message)):
            update_readme_tables(str(readme), str(folder))
        assert readme.read_text() == f"x\n{marker}\n{end}\n"
    readme.write_text(f"x\n{start}\n| no end |\n")
    with pytest.raises(ValueError, match="README.md:2: no '<!-- end of results table -->' after the marker"):
        update_readme_tables(str(readme), str(folder))


def test_the_committed_results_regenerate_the_report(tmp_path):
    """Every ``docs/results/*.json`` is an experiment result the report reads (benchmarks' figures live in
    ``docs/results/benchmarks/``)."""
    folder = os.path.join(REPO, "docs", "results")
    text = write_report(folder, str(tmp_path / "results.md"), figures=False)
    for path in glob.glob(os.path.join(folder, "*.json")):
        assert f"## {json.load(open(path))['experiment']}\n" in text, path


def test_a_stream_soaks_result_reads_in_the_report(tmp_path):
    folder = tmp_path / "results"
    folder.mkdir()
    mark = {"resident_bytes": 900 * 2 ** 20, "memory_bytes": 4 * 2 ** 20, "cells": 1800, "cells_evicted": 1095}
    save = {"position": 1000, "seconds": 0.02, "checkpoint_bytes": 3_400_000, "journal_bytes": 13_000_000}
    result = {"experiment": "soak_stream", "kind": "soak", "rows": [], "command": "tools/benchmark_memory.py "
              "--soak-stream 2000", "commit": "abc", "frames": 2000, "period": 200, "device": "cpu", "threads": 2,
              "image": "160x120", "max_cells": 2000, "autosave_every": 1000, "after_warmup": mark,
              "end": dict(mark, resident_bytes=901 * 2 ** 20, cells_evicted=40000), "most_cells": 2000,
              "first_tenth_ms": 60.0, "last_tenth_ms": 61.5, "time_drift_percent": 2.5, "autosaves": 2,
              "autosave_first": save, "autosave_last": dict(save, position=2000, journal_bytes=26_000_000),
              "autosave_seconds_median_first_tenth": 0.02, "autosave_seconds_median_last_tenth": 0.021,
              "checkpoint_bytes_largest": 3_400_000, "outputs_bytes": {"detections.json": 9_000_000},
              "detections": 100000, "assemble_seconds": 3.0, "seconds": 130.0, "resident_growth_mb": 1.049,
              "memory_growth_mb": 0.0, "growth_beyond_memory_mb": 1.049}
    (folder / "soak_stream.json").write_text(json.dumps(result))
    text = write_report(str(folder), str(tmp_path / "results.md"), figures=False)
    assert "| 200 (warm-up) | 900.0 | 4.0 | 1800 | 1095 |" in text and "| 2000 (end) | 901.0 | 4.0 | 1800 | 40000 |" in text
    assert "beyond it: 1.0 MB" in text and "drift +2.5 %" in text and "the map's largest size: 2000 cells" in text
    assert "2 autosaves: median 0.020 s over the first tenth of them, 0.021 s over the last" in text


def test_a_live_soaks_result_reads_in_the_report(tmp_path):
    folder = tmp_path / "results"
    folder.mkdir()
    marks = [{"frame": f, "resident_bytes": (900 + f // 1000) * 2 ** 20, "memory_file_bytes": 3 * 2 ** 20,
              "detections_received": f - 5, "diagnostics": {}} for f in (100, 200)]
    result = {"experiment": "soak_live", "kind": "soak", "rows": [], "command": "tools/benchmark_live.py --soak 200",
              "commit": "abc", "frames": 200, "period": 200, "rate": 8.0, "device": "cpu", "threads": 1,
              "image": "160x120", "max_cells": 2000, "autosave_every": 100, "marks": marks,
              "after_warmup": marks[0], "end": marks[1], "processed": 195, "dropped": {"queue": 5, "no_pose": 0},
              "most_cells": 1990, "lag_first_tenth_ms": 88.5, "lag_last_tenth_ms": 92.5, "lag_drift_percent": 4.52,
              "lag_p95_first_tenth_ms": 120.0, "lag_p95_last_tenth_ms": 130.0, "model_ms_after_warmup": 76.1,
              "model_ms_end": 82.4, "node_exit_status": 0, "resident_growth_mb": -0.4, "seconds": 30.0}
    (folder / "soak_live.json").write_text(json.dumps(result))
    text = write_report(str(folder), str(tmp_path / "results.md"), figures=False)
    assert "| 100 (warm-up) | 900.0 | 3.0 | 95 |" in text and "| 200 (end) | 900.0 | 3.0 | 195 |" in text
    assert "median 88.5 ms over the first tenth, 92.5 ms over the last (drift +4.5 %)" in text
    assert "dropped: queue 5;" in text and "1990 cells (the cap 2000)" in text and "growth after the warm-up: -0.4 MB" in text
