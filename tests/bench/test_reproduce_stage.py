"""Retraining a cached stage at the code now and comparing its weights bit for bit (tools/reproduce_stage.py)."""
import os

import pytest
import torch
import yaml

from embodied_bench.experiments import load_experiment, run_experiment
from embodied_bench.experiments.reproduce import compare_state_dicts

from helpers import NARROW, load_tool

BASE = "configs/synthetic/Detic-C2_R18_Synthetic.yaml"
MEMORY = "configs/synthetic/Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml"
SHORT = ["DATALOADER.FRAMES_PER_EPISODE", "2", *NARROW]


def test_compare_state_dicts_names_what_differs():
    cached = {"w": torch.tensor([1.0, 2.0, 3.0]), "n": torch.tensor([4, 5]), "gone": torch.zeros(1)}
    same = {"w": torch.tensor([1.0, 2.0, 3.0]), "n": torch.tensor([4, 5]), "gone": torch.zeros(1)}
    assert compare_state_dicts(cached, same) == {"tensors": 3, "differing": [], "only_cached": [],
                                                 "only_retrained": [], "max_abs_difference": 0.0, "identical": True}
    other = {"w": torch.tensor([1.0, 2.5, 3.0]), "n": torch.tensor([4, 7]), "new": torch.ones(2)}
    result = compare_state_dicts(cached, other)
    assert result["differing"] == ["n", "w"] and result["tensors"] == 2
    assert result["only_cached"] == ["gone"] and result["only_retrained"] == ["new"]
    assert result["max_abs_difference"] == 2.0 and result["identical"] is False
    # a change of dtype or shape is a difference, even where the values would compare equal
    assert compare_state_dicts({"w": torch.ones(2)}, {"w": torch.ones(2, dtype=torch.float64)})["differing"] == ["w"]
    assert compare_state_dicts({"w": torch.ones(2)}, {"w": torch.ones(1, 2)})["differing"] == ["w"]
    # one ulp is a difference
    nudged = torch.nextafter(torch.tensor([1.0]), torch.tensor([2.0]))
    assert not compare_state_dicts({"w": torch.tensor([1.0])}, {"w": nudged})["identical"]


@pytest.mark.slow
def test_a_cached_stage_retrains_to_the_same_weights_and_a_changed_one_does_not(tmp_path, capsys):
    data = {"description": "one memory fine-tuning to retrain", "input_size": [64, 48],
            "splits": {"train": {"style": "train", "scenes": 1, "episodes": 2, "frames": 2, "seed": 1},
                       "test": {"style": "test", "scenes": 1, "episodes": 1, "frames": 2, "seed": 2}},
            "base": {"config": BASE, "split": "train", "iterations": 2, "seed": 0, "opts": SHORT},
            "finetune": {"split": "train", "iterations": 2, "base_lr": 0.0001}, "seeds": [0],
            "arms": [{"model": "implicit_object", "config": MEMORY, "precompute": True,
                      "opts": SHORT + ["MODEL.MEMORY.SCORE_THRESH", "0.0", "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0",
                                       "MODEL.CENTERNET.INFERENCE_TH", "0.0"]}],
            "evaluations": [{"splits": ["test"], "protocol": "scene"}]}
    (tmp_path / "one.yaml").write_text(yaml.safe_dump(data))
    datasets = str(tmp_path / "datasets")
    run_experiment(load_experiment(str(tmp_path / "one.yaml")), results_dir=str(tmp_path / "results"),
                   output_root=str(tmp_path / "out"), datasets_root=datasets, progress=False, say=lambda *a: None)
    stage = tmp_path / "out" / "one" / "implicit_object" / "seed0"
    with open(stage / "config.yaml") as f:
        assert yaml.safe_load(f)["MODEL"]["MEMORY"]["PRECOMPUTED_PATH"]  # the retraining reads the cached memory
    tool = load_tool("reproduce_stage")
    argv = [str(stage), "--datasets", datasets, "--output", str(tmp_path / "again")]
    assert tool.main(argv) == 0
    out = capsys.readouterr().out
    assert "bit for bit: yes" in out
    assert os.path.isfile(tmp_path / "again" / "model_final.pth")

    # a cached stage whose weights are not what its config trains: one tensor of W_m changed by 0.25
    checkpoint = torch.load(stage / "model_final.pth", map_location="cpu", weights_only=False)
    name = next(k for k in checkpoint["model"] if "memory" in k and k.endswith("weight"))
    checkpoint["model"][name] = checkpoint["model"][name].clone()
    checkpoint["model"][name].view(-1)[0] += 0.25
    torch.save(checkpoint, stage / "model_final.pth")
    assert tool.main([str(stage), "--datasets", datasets, "--output", str(tmp_path / "third")]) == 1
    out = capsys.readouterr().out
    assert f"differs: {name}" in out and "bit for bit: NO (1 of" in out and "largest difference 0.25" in out

    # a config.yaml that is not the one the stamp finished with (a later training started in the folder)
    config = (stage / "config.yaml").read_text()
    assert "\nSEED: 0\n" in config
    (stage / "config.yaml").write_text(config.replace("SEED: 0", "SEED: 1"))
    assert tool.main([str(stage), "--datasets", datasets, "--output", str(tmp_path / "other")]) == 2
    assert f"{stage / 'config.yaml'}: not the config" in capsys.readouterr().err
    (stage / "config.yaml").write_text(config)

    # the starting weights modified since the stage trained from them: it cannot be retrained as it was
    base = tmp_path / "out" / "one" / "base" / "model_final.pth"
    os.utime(base, (1.0e9, 1.0e9))
    assert tool.main([str(stage), "--datasets", datasets, "--output", str(tmp_path / "fourth")]) == 2
    assert f"{base}: modified since" in capsys.readouterr().err
    os.remove(stage / "stamp.json")
    assert tool.main([str(stage), "--datasets", datasets]) == 2
    assert f"{stage / 'stamp.json'}: missing" in capsys.readouterr().err
