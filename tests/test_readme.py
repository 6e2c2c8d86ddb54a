"""The README's Python snippet, as written, on this machine (CPU only): the config, weights and recording it names
are made where `make demo` makes them (a smaller model, untrained, in the same formats), then the code runs."""
import os
import re

import torch

from detic_memory.config import load_config
from detic_memory.modeling import build_model

import helpers
from helpers import NARROW, REPO, SYNTHETIC_IMPLICIT_OBJECT


def readme_snippet() -> str:
    text = open(os.path.join(REPO, "README.md")).read()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "EmbodiedPredictor(cfg)" in b]
    assert len(blocks) == 1, "the README has one snippet that builds an EmbodiedPredictor"
    return blocks[0]


def test_the_readmes_snippet_runs_as_written(tmp_path, monkeypatch):
    snippet = readme_snippet()
    names = dict(re.findall(r'(merge_from_file|WEIGHTS =|open_stream)\(?\s*"([^"]+)"', snippet))
    config, weights, recording = names["merge_from_file"], names["WEIGHTS ="], names["open_stream"]
    # `make demo`'s outputs, at the paths the snippet names (relative to the repository, as the demo writes them)
    assert config == "output/demo/implicit_object/config.yaml" and weights == "output/demo/implicit_object/model_final.pth"
    assert recording == "datasets/synthetic/demo_test"
    os.makedirs(tmp_path / os.path.dirname(config))
    cfg = load_config(SYNTHETIC_IMPLICIT_OBJECT, NARROW + ["MODEL.WEIGHTS", "", "INPUT.MIN_SIZE_TEST", "48",
                                                           "INPUT.MAX_SIZE_TEST", "64"])
    (tmp_path / config).write_text(cfg.dump())  # as the demo's training writes its config.yaml
    torch.save({"model": build_model(cfg).state_dict()}, tmp_path / weights)  # Detectron2's checkpoint format
    helpers.write_synthetic_recording(tmp_path / recording, "dataset", 1, 3)
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(compile(snippet, "README.md", "exec"), namespace)
    predictor = namespace["predictor"]
    assert predictor.cfg.MODEL.DEVICE == "cpu" and predictor.cfg.MODEL.WEIGHTS == weights
    saved = torch.load(tmp_path / "kitchen.pth", weights_only=True)
    assert list(saved["streams"]) == ["kitchen"]
    assert len(saved["streams"]["kitchen"]["state"]["keys"]) > 0  # the three frames wrote the memory
