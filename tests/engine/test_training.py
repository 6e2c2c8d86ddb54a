"""Training and evaluation end to end on a tiny synthetic split: the base detector, memory pre-computation,
training with memory, the test protocols, results.json, checkpoint selection and a 2-process CPU run."""
import json
import os
import subprocess
import sys

import pytest
import torch
from detectron2.checkpoint import DetectionCheckpointer

from detic_memory.data import build_embodied_test_loader
from detic_memory.data.classes import PAPER_15_CLASSES
from detic_memory.engine import (
    EmbodiedTrainer,
    memory_parameter_names,
    memory_reading_disabled,
    precompute_memory,
    read_eval_records,
    select_checkpoint,
)
from detic_memory.modeling import MemoryStore

from helpers import REPO, TINY, tiny_cfg
from helpers import SYNTHETIC_BASE as BASE
from helpers import SYNTHETIC_IMPLICIT_OBJECT as IMPLICIT

# An untrained detector's scores are low: keep every detection, so that memory gets written.
KEEP_ALL = ["MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0",
            "MODEL.MEMORY.SCORE_THRESH", "0.0"]


def bench_cfg(config_file, output_dir, *opts):
    """A config with the benchmark's research switches (embodied_bench.diagnostics)."""
    from embodied_bench.diagnostics import load_config as load_bench_config

    return tiny_cfg(config_file, output_dir, *opts, load=load_bench_config)


def train(cfg, trainer_class=EmbodiedTrainer):
    trainer = trainer_class(cfg)
    trainer.resume_or_load(resume=False)
    trainer.train()
    return trainer


def check_results(output_dir, dataset="tiny_val", protocol="scene"):
    with open(os.path.join(output_dir, "results.json")) as f:
        entry = json.load(f)[dataset]
    assert entry["num_images"] == 6 and entry["protocol"] == protocol  # 2 episodes x 3 frames, each once
    assert 0.0 <= entry["AP50"] <= 100.0
    assert list(entry["per_class"]) == PAPER_15_CLASSES
    assert list(entry["per_stage"]) == ["1-10", "11-25", "26-50", "51-100"]
    assert entry["per_stage"]["11-25"] is None  # 2 episodes: no image in a later stage
    return entry


# A training: every test that uses it is marked slow.
@pytest.fixture(scope="module")
def base_run(tiny_datasets, tmp_path_factory):
    out = tmp_path_factory.mktemp("base_run")
    train(tiny_cfg(BASE, out))
    return out


@pytest.mark.slow
def test_base_training_writes_checkpoints_metrics_and_results(base_run):
    for name in ("model_0000001.pth", "model_final.pth", "metrics.json", "last_checkpoint"):
        assert os.path.isfile(os.path.join(base_run, name)), name
    records = read_eval_records(os.path.join(base_run, "metrics.json"))
    assert [it for it, _ in records] == [1, 3]  # the periodic eval at iteration 1, the final one after training
    chosen = select_checkpoint(records)
    assert chosen.iteration in (1, 3)
    check_results(base_run)


def test_memory_layers_get_their_own_learning_rate(tiny_datasets, tmp_path):
    cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
                   "SOLVER.BASE_LR", "0.001", "SOLVER.MEMORY_LR_FACTOR", "10.0")
    model = EmbodiedTrainer.build_model(cfg)
    optimizer = EmbodiedTrainer.build_optimizer(cfg, model)
    assert memory_parameter_names(model) == ["backbone.memory_proj.weight"]
    lr_of = {id(p): g["lr"] for g in optimizer.param_groups for p in g["params"]}
    assert lr_of[id(model.backbone.memory_proj.weight)] == pytest.approx(0.01)
    assert lr_of[id(model.backbone.base.bottom_up.stem.conv1.weight)] == pytest.approx(0.001)


@pytest.mark.slow
def test_memory_only_warmup_freezes_the_base_then_trains_everything(tiny_datasets, base_run, tmp_path):
    weights = str(base_run / "model_final.pth")

    def run(iterations, warmup):
        cfg = tiny_cfg(IMPLICIT, tmp_path / f"run{iterations}", "MODEL.WEIGHTS", weights,
                       "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.MEMORY.PROJ_INIT", "xavier", "SOLVER.OPTIMIZER",
                       "ADAMW", "SOLVER.MAX_ITER", str(iterations), "SOLVER.MEMORY_ONLY_ITERS", str(warmup),
                       "TEST.EVAL_PERIOD", "0", *KEEP_ALL)
        trainer = EmbodiedTrainer(cfg)
        trainer.resume_or_load(resume=False)
        before = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
        trainer.train()
        after = trainer.model.state_dict()
        return [k for k, v in before.items() if not torch.equal(after[k], v)]

    # two memory-only steps: the base is exactly the checkpoint (no gradient step, no weight decay); W_m moved
    assert run(2, 2) == ["backbone.memory_proj.weight"]
    changed = run(3, 2)  # the third step trains the base too
    assert "backbone.memory_proj.weight" in changed and "backbone.base.bottom_up.stem.conv1.weight" in changed
    # a model without memory layers has nothing to warm up
    with pytest.raises(ValueError, match="SOLVER.MEMORY_ONLY_ITERS=2 trains only the memory layers"):
        train(tiny_cfg(BASE, tmp_path / "plain", "SOLVER.MEMORY_ONLY_ITERS", "2", "TEST.EVAL_PERIOD", "0"))


@pytest.mark.slow
def test_reading_disabled_is_exactly_the_base_detector(tiny_datasets, base_run, tmp_path):
    base_cfg = tiny_cfg(BASE, tmp_path, "MODEL.WEIGHTS", str(base_run / "model_final.pth"), *KEEP_ALL)
    base = EmbodiedTrainer.build_model(base_cfg).eval()
    DetectionCheckpointer(base).load(base_cfg.MODEL.WEIGHTS)
    mem_cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", base_cfg.MODEL.WEIGHTS, "MODEL.MEMORY.PROJ_INIT", "xavier",
                       "MODEL.MEMORY.PRECOMPUTED_PATH", "", *KEEP_ALL)
    memory_model = EmbodiedTrainer.build_model(mem_cfg).eval()
    DetectionCheckpointer(memory_model).load(mem_cfg.MODEL.WEIGHTS)
    frames = [b[0] for b in build_embodied_test_loader(base_cfg, "tiny_val")][:3]
    with torch.no_grad():
        for frame in frames[:2]:  # fill the memory, so that reading it would change the features
            memory_model([frame])
        enhanced = memory_model([frames[2]])[0]["instances"]
        with memory_reading_disabled(memory_model):
            plain = memory_model([frames[2]])[0]["instances"]
        expected = base([frames[2]])[0]["instances"]
    assert memory_model.backbone.weight == 5.0  # restored after the block
    assert len(expected) > 0
    assert torch.equal(plain.pred_boxes.tensor, expected.pred_boxes.tensor)
    assert torch.equal(plain.scores, expected.scores)
    assert not (len(enhanced) == len(expected) and torch.equal(enhanced.scores, expected.scores))


@pytest.mark.slow
def test_precompute_then_train_with_memory(tiny_datasets, base_run, tmp_path):
    weights = str(base_run / "model_final.pth")
    memory_file = str(tmp_path / "memory" / "train_memory.pth")
    cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH", "", *KEEP_ALL)
    model = EmbodiedTrainer.build_model(cfg)
    DetectionCheckpointer(model).load(weights)
    stats = precompute_memory(cfg, model, ["tiny_train"], memory_file, progress=False)
    assert stats["streams"] == 2 and stats["frames"] == 12

    store = MemoryStore(model.memory)
    store.load(memory_file)
    assert sorted(store.stream_ids) == ["synth_train_0000", "synth_train_0001"]
    for sid in store.stream_ids:
        state = store.get(sid)
        assert state.num_cells > 0 and state.cell_values().abs().sum() > 0  # views and written objects

    cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH", memory_file,
                   "SOLVER.MAX_ITER", "2", *KEEP_ALL)
    trainer = train(cfg)
    w_m = trainer.model.backbone.memory_proj.weight
    assert w_m.abs().sum() > 0  # zero-initialised: only gradients through the read memory can move it
    assert sorted(trainer.model.memory_store.stream_ids) == sorted(store.stream_ids)  # evaluation left them alone
    check_results(tmp_path)


@pytest.mark.slow
def test_precompute_episode_parts_then_train_without_the_frames_own_episode(tiny_datasets, base_run, tmp_path,
                                                                            monkeypatch):
    """The benchmark's PRECOMPUTED_EXCLUDE 'episode'."""
    from embodied_bench.diagnostics import BenchmarkTrainer, EpisodePartsStore, precompute_benchmark_memory

    weights = str(base_run / "model_final.pth")
    memory_file = str(tmp_path / "memory" / "train_memory.pth")
    exclude = ["MODEL.MEMORY.PRECOMPUTED_EXCLUDE", "episode"]
    cfg = bench_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH", "", *KEEP_ALL,
                    *exclude)
    model = BenchmarkTrainer.build_model(cfg)
    DetectionCheckpointer(model).load(weights)
    precompute_benchmark_memory(cfg, model, ["tiny_train"], memory_file, progress=False)
    store = EpisodePartsStore(model.memory)
    store.load(memory_file)
    for sid in store.stream_ids:  # 2 episodes a scene: its parts partition its walk
        full = store.get(sid)
        parts = store.episode_parts[sid]
        assert sorted(parts) == [0, 1]
        views = torch.zeros(full.num_cells, dtype=torch.int64)
        written = torch.zeros(full.num_cells, full.feature_dim)
        for part in parts.values():
            rows = full.lookup(part.keys[: part.num_cells])
            assert bool((rows >= 0).all())
            views[rows] += part.counts[: part.num_cells]
            written[rows] += part.cell_values(normalise=False)
        assert torch.equal(views, full.counts[: full.num_cells])
        torch.testing.assert_close(written, full.cell_values(normalise=False), atol=1e-5, rtol=1e-5)
        assert parts[0].num_cells > 0 and parts[1].num_cells > 0
        # the scene without episode 0 holds exactly episode 1's views and features
        without = store.state_without_episode(sid, 0)
        rows = without.lookup(parts[1].keys[: parts[1].num_cells])
        assert torch.equal(without.counts[rows], parts[1].counts[: parts[1].num_cells])
        assert int(without.counts[: without.num_cells].sum()) == int(parts[1].counts[: parts[1].num_cells].sum())
    with pytest.raises(KeyError, match="has no episode 7"):
        store.state_without_episode(store.stream_ids[0], 7)

    read_without = []
    original = EpisodePartsStore.state_without_episode

    def spy(self, stream_id, episode_id, device=None):
        read_without.append((stream_id, episode_id))
        return original(self, stream_id, episode_id, device)

    monkeypatch.setattr(EpisodePartsStore, "state_without_episode", spy)
    cfg = bench_cfg(IMPLICIT, tmp_path / "train", "MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH",
                    memory_file, "SOLVER.MAX_ITER", "2", "TEST.EVAL_PERIOD", "0", *KEEP_ALL, *exclude)
    trainer = train(cfg, BenchmarkTrainer)
    assert len(read_without) == 4  # 2 steps x 2 episodes, each frame without its own episode
    assert trainer.model.backbone.memory_proj.weight.abs().sum() > 0
    # a memory file made without the parts is refused by name
    plain = str(tmp_path / "memory" / "plain.pth")
    store_only = MemoryStore(model.memory)  # the plugin's store: it loads the states and leaves the parts out
    store_only.load(memory_file)
    store_only.save(plain)
    cfg = bench_cfg(IMPLICIT, tmp_path / "train2", "MODEL.WEIGHTS", weights, "MODEL.MEMORY.PRECOMPUTED_PATH",
                    plain, "SOLVER.MAX_ITER", "1", "TEST.EVAL_PERIOD", "0", *KEEP_ALL, *exclude)
    with pytest.raises(KeyError, match="made without MODEL.MEMORY.PRECOMPUTED_EXCLUDE 'episode'"):
        train(cfg, BenchmarkTrainer)


@pytest.mark.parametrize("protocol, empty_reads", [
    ("scene", [True, False, False, False, False, False]),
    ("episode", [True, False, False, True, False, False]),
    ("scene_x2", [True] + [False] * 11),  # the second pass reads what the first one wrote
])
@pytest.mark.slow
def test_test_protocols_reset_memory_where_the_walk_says(tiny_datasets, tmp_path, protocol, empty_reads):
    cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
                   "TEST.MEMORY_PROTOCOL", protocol)
    model = EmbodiedTrainer.build_model(cfg).eval()
    seen = []
    read = model.memory.read_projected

    def spy(states, *args, **kwargs):
        seen.append(states[0].num_cells == 0)
        return read(states, *args, **kwargs)

    model.memory.read_projected = spy
    model.memory_store.state("synth_val_0000")  # left over from an earlier run: the walk's first frame resets it
    model.memory_store.get("synth_val_0000").insert(torch.tensor([7]))
    with torch.no_grad():
        for batch in build_embodied_test_loader(cfg, "tiny_val"):
            model(batch)
    assert seen == empty_reads


@pytest.mark.slow
def test_two_process_cpu_training_run(tiny_datasets, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets), OMP_NUM_THREADS="1")
    # the workers meet in a file (no TCP port to pick, and race for)
    cmd = [sys.executable, os.path.join(REPO, "tools", "train_net.py"), "--num-gpus", "2",
           "--dist-url", (tmp_path / "rendezvous").as_uri(), "--config-file", BASE, *TINY, "SOLVER.MAX_ITER", "2",
           "TEST.EVAL_PERIOD", "0",
           "DATASETS.TEST", "('embodied_synthetic_train',)", "OUTPUT_DIR", str(out)]  # 2 scenes: one per worker
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log = open(out / "log.txt").read()
    assert "World size: 2" in log
    assert os.path.isfile(out / "model_final.pth")
    entry = json.load(open(out / "results.json"))["embodied_synthetic_train"]
    assert entry["num_images"] == 12  # both workers' scenes (2 x 6 frames) gathered on the main process


@pytest.mark.slow
def test_eval_only_reproduces_the_final_evaluation(tiny_datasets, base_run, tmp_path):
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets))
    cmd = [sys.executable, os.path.join(REPO, "tools", "train_net.py"), "--eval-only", "--config-file", BASE, *TINY,
           "MODEL.WEIGHTS", str(base_run / "model_final.pth"), "DATASETS.TEST", "('embodied_synthetic_val',)",
           "OUTPUT_DIR", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    again = json.load(open(tmp_path / "results.json"))["embodied_synthetic_val"]
    trained = json.load(open(base_run / "results.json"))["tiny_val"]  # the same frames, evaluated after training
    assert again["AP50"] == trained["AP50"] and again["per_class"] == trained["per_class"]


def test_adamw_optimizer_keeps_the_memory_learning_rate(tiny_datasets, tmp_path):
    cfg = tiny_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
                   "SOLVER.OPTIMIZER", "ADAMW", "SOLVER.BASE_LR", "0.0002", "SOLVER.MEMORY_LR_FACTOR", "10.0")
    model = EmbodiedTrainer.build_model(cfg)
    optimizer = EmbodiedTrainer.build_optimizer(cfg, model)
    assert isinstance(optimizer, torch.optim.AdamW)
    lr_of = {id(p): g["lr"] for g in optimizer.param_groups for p in g["params"]}
    assert lr_of[id(model.backbone.memory_proj.weight)] == pytest.approx(0.002)
    with pytest.raises(ValueError, match="SOLVER.OPTIMIZER"):
        EmbodiedTrainer.build_optimizer(tiny_cfg(BASE, tmp_path, "SOLVER.OPTIMIZER", "LION"), model)


@pytest.mark.slow
def test_precompute_memory_tool(tiny_datasets, base_run, tmp_path):
    env = dict(os.environ, DETIC_MEMORY_DATASETS=str(tiny_datasets))
    output = tmp_path / "precomputed.pth"
    cmd = [sys.executable, os.path.join(REPO, "tools", "precompute_memory.py"), "--no-progress", "--config-file",
           IMPLICIT, "--output", str(output), *TINY, "MODEL.WEIGHTS", str(base_run / "model_final.pth"),
           "DATASETS.TRAIN", "('embodied_synthetic_train',)"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    assert stats["streams"] == 2 and stats["frames"] == 12 and os.path.isfile(output)
    no_weights = subprocess.run(cmd[:-4] + ["MODEL.WEIGHTS", ""], cwd=REPO, env=env, capture_output=True, text=True)
    assert no_weights.returncode == 2 and "MODEL.WEIGHTS is empty" in no_weights.stderr


@pytest.mark.slow
def test_online_memory_during_training(tiny_datasets, base_run, tmp_path):
    """The benchmark's WRITE_IN_TRAINING: no precomputed file; each batch's detections are written to its scene's
    memory."""
    from embodied_bench.diagnostics import BenchmarkTrainer

    cfg = bench_cfg(IMPLICIT, tmp_path, "MODEL.WEIGHTS", str(base_run / "model_final.pth"),
                    "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.MEMORY.WRITE_IN_TRAINING", "True",
                    "SOLVER.MAX_ITER", "2", "TEST.EVAL_PERIOD", "0", *KEEP_ALL)
    trainer = train(cfg, BenchmarkTrainer)
    store = trainer.model.memory_store
    assert set(store.stream_ids) <= {"synth_train_0000", "synth_train_0001"} and len(store) >= 1
    assert all(store.get(s).cell_values().abs().sum() > 0 for s in store.stream_ids)


@pytest.mark.slow
def test_pixel_memory_config_trains_its_gru_end_to_end(tiny_datasets, base_run, tmp_path):
    pixel = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitPixelMemory.yaml")
    cfg = tiny_cfg(pixel, tmp_path, "MODEL.WEIGHTS", str(base_run / "model_final.pth"), "SOLVER.MAX_ITER", "3",
                   "TEST.EVAL_PERIOD", "0", "MODEL.MEMORY.PIXEL_HIDDEN_DIM", "16",
                   "SOLVER.WEIGHT_DECAY", "0.0", "SOLVER.WEIGHT_DECAY_NORM", "0.0")  # only gradients move weights
    model = EmbodiedTrainer.build_model(cfg)
    before = {n: p.detach().clone() for n, p in model.named_parameters() if n.startswith("backbone.memory.")}
    assert before and set(memory_parameter_names(model)) == set(before) | {"backbone.memory_proj.weight"}
    trainer = train(cfg)
    after = dict(trainer.model.named_parameters())
    assert any(not torch.equal(before[n], after[n]) for n in before)  # the GRU learned through the next frame's read
    check_results(tmp_path)
