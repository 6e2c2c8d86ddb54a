"""A new user's trainers on a memory config: Detectron2's own DefaultTrainer stops at the first batch with an error
that says what to use, and the few-lines DefaultTrainer subclass with the embodied loaders trains and evaluates."""
import json
import os

import pytest
from detectron2.config import get_cfg
from detectron2.data import DatasetCatalog
from detectron2.engine import DefaultTrainer

from detic_memory import EmbodiedDetector, add_detic_memory_config
from detic_memory.data import build_embodied_test_loader, build_embodied_train_loader, register_embodied_dataset
from detic_memory.evaluation import build_embodied_evaluator
from embodied_bench.synthetic.generate import generate_split

from helpers import REPO

IMPLICIT = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")


class Trainer(DefaultTrainer):
    @classmethod
    def build_train_loader(cls, cfg):
        return build_embodied_train_loader(cfg)
    @classmethod
    def build_test_loader(cls, cfg, dataset_name):
        return build_embodied_test_loader(cfg, dataset_name)
    @classmethod
    def build_evaluator(cls, cfg, dataset_name, output_folder=None):
        return build_embodied_evaluator(cfg, dataset_name, output_folder)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """A training scene of 2 episodes x 2 frames and a validation scene of 1 episode x 2 frames, 64 x 48."""
    root = tmp_path_factory.mktemp("user_trainer_datasets")
    for split, episodes in (("train", 2), ("val", 1)):
        folder = root / split
        generate_split(str(folder), split, 1, episodes, 2, (64, 48), seed=3, progress=False)
        register_embodied_dataset(f"user_trainer_{split}", str(folder / "annotations.json"))
    return "user_trainer_train", "user_trainer_val"


def user_cfg(datasets, output_dir):
    """The memory config as Detectron2's tools/train_net.py's setup() reads it (get_cfg, the plugin's keys, the file,
    the command line's opts), made tiny: 1 iteration on 64 x 48 frames from random weights, no precomputed memory,
    every detection kept (an untrained detector's scores are low) so that the evaluation walk writes memory."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(IMPLICIT)
    train, val = datasets
    cfg.merge_from_list([
        "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "", "DATASETS.TRAIN", f"('{train}',)",
        "DATASETS.TEST", f"('{val}',)", "INPUT.MIN_SIZE_TRAIN", "(48,)", "INPUT.MAX_SIZE_TRAIN", "64",
        "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST", "64", "SOLVER.MAX_ITER", "1", "SOLVER.WARMUP_ITERS", "1",
        "SOLVER.STEPS", "()", "TEST.EVAL_PERIOD", "1", "SEED", "0", "OUTPUT_DIR", str(output_dir),
        "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0",
        "MODEL.MEMORY.SCORE_THRESH", "0.0",
    ])
    return cfg


def test_detectron2_default_trainer_stops_at_the_first_batch_saying_what_to_use(datasets, tmp_path):
    trainer = DefaultTrainer(user_cfg(datasets, tmp_path))
    assert isinstance(trainer.model, EmbodiedDetector)  # Detectron2's build_model builds the embodied model
    with pytest.raises(KeyError) as info:
        trainer.train()  # Detectron2's DatasetMapper: no depth, intrinsics, pose or stream_id
    message = str(info.value)
    assert "has no 'depth'" in message
    for name in ("detic_memory.engine.EmbodiedTrainer", "detic_memory.data.build_embodied_train_loader(cfg)",
                 "build_train_loader", "detic_memory.data.build_embodied_test_loader(cfg, dataset_name)",
                 "build_test_loader"):
        assert name in message, name


@pytest.mark.slow
def test_a_default_trainer_subclass_with_the_embodied_loaders_trains_and_evaluates(datasets, tmp_path):
    cfg = user_cfg(datasets, tmp_path)
    trainer = Trainer(cfg)
    assert isinstance(trainer.model, EmbodiedDetector)
    trainer.resume_or_load(resume=False)
    trainer.train()  # 1 iteration, then Detectron2's EvalHook evaluates DATASETS.TEST with the loaders above
    assert os.path.isfile(tmp_path / "model_final.pth")
    with open(tmp_path / "results.json") as f:
        entry = json.load(f)["user_trainer_val"]
    assert entry["num_images"] == 2 and entry["protocol"] == "scene"  # 1 episode x 2 frames, each once
    assert 0.0 <= entry["AP50"] <= 100.0
    # the walk ran the embodied model: it wrote the validation scene's memory
    scene = str(DatasetCatalog.get("user_trainer_val")[0]["scene_id"])
    assert scene in trainer.model.memory_store and len(trainer.model.memory_store.get(scene).cells()) > 0
