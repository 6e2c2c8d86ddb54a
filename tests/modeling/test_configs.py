"""Every shipped config loads and builds, with the memory type, lambda and thresholds the paper gives."""
import glob
import os

import pytest
from detectron2.modeling import build_model as detectron2_build_model

from detic_memory.config import load_config
from detic_memory.modeling import MemoryBackbone, build_model, memory_enabled

from helpers import REPO

# Detectron2 configs; configs/experiments/ holds experiment files (tests/bench/test_experiments.py loads them),
# configs/ros2/ the live node's parameter files (tests/ros2/test_node.py)
CONFIGS = sorted(p for p in glob.glob(os.path.join(REPO, "configs", "**", "*.yaml"), recursive=True)
                 if os.sep + "experiments" + os.sep not in p and os.sep + "ros2" + os.sep not in p)
# The paper's settings (Section V.A) per memory type: (lambda, tau_s).
PAPER = {"implicit_object": (5.0, 0.3), "explicit_object": (100.0, 0.3), "implicit_pixel": (20.0, None),
         "mamba": (1.0, None), "mamba_pixel": (1.0, None)}


def expected_type(path):
    name = os.path.basename(path)
    for key, kind in (("ImplicitObject", "implicit_object"), ("ExplicitObject", "explicit_object"),
                      ("ImplicitPixel", "implicit_pixel"), ("MambaPixel", "mamba_pixel"), ("Mamba", "mamba")):
        if key in name:
            return kind
    return None


@pytest.mark.slow
@pytest.mark.parametrize("path", CONFIGS, ids=[os.path.relpath(p, REPO) for p in CONFIGS])
def test_config_builds_as_documented(path):
    cfg = load_config(path, ["MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.DEVICE", "cpu"])
    kind = expected_type(path)
    # memory configs switch memory on one way, by naming the embodied meta-architecture: the config alone gives
    # memory, whoever builds it (MODEL.MEMORY.ENABLED is the tools' shorthand, left off)
    assert cfg.MODEL.MEMORY.ENABLED is False
    assert (cfg.MODEL.META_ARCHITECTURE == "EmbodiedDetector") == (kind is not None) == memory_enabled(cfg)
    if "Detic" in os.path.basename(path):
        assert cfg.MODEL.ROI_HEADS.NUM_CLASSES == 15 and cfg.MODEL.ROI_BOX_HEAD.NORM_TEMP == 50.0
    if kind is None:
        return
    model = build_model(cfg)
    assert isinstance(model.backbone, MemoryBackbone) and model.memory.kind == kind
    assert type(detectron2_build_model(cfg)) is type(model)  # Detectron2's own build_model builds the same
    weight, score_thresh = PAPER[kind]
    assert model.backbone.weight == weight
    if score_thresh is not None:
        assert model.memory.score_thresh == score_thresh
    if kind == "explicit_object":
        assert model.memory.occupancy_thresh == 0.4
    if kind == "implicit_pixel":
        assert cfg.MODEL.MEMORY.PIXEL_HIDDEN_DIM == 256
    if kind.startswith("mamba"):  # the paper's MAMBA settings
        b = cfg.MODEL.MEMORY.MAMBA
        assert (b.HEADS, b.CAPACITY, b.READ_KEYS, b.PIXELS_PER_BOX, b.WRITE_SCORE, b.TOP_PROPOSALS) == (
            16, 20000, 2000, 100, 0.2, 75)
        assert ("instance" in model.memory.init_state().banks) == (kind == "mamba")
    if "synthetic" not in path:  # the paper's recipe: SGD, base 1e-5, memory 1e-4, 10000 iterations
        assert (cfg.SOLVER.OPTIMIZER, cfg.SOLVER.BASE_LR, cfg.SOLVER.MEMORY_LR_FACTOR) == ("SGD", 1e-5, 10.0)
        assert (cfg.SOLVER.MAX_ITER, cfg.SOLVER.CHECKPOINT_PERIOD, cfg.DATALOADER.EPISODES_PER_BATCH,
                cfg.DATALOADER.FRAMES_PER_EPISODE) == (10000, 1000, 2, 20)


@pytest.mark.parametrize("memory_type, value, message", [
    # (the write region itself is checked by hand in test_detic_models.py)
    ("implicit_object", "mask", r"WRITE_REGION='mask': expected one of \('auto', 'box'\)"),
    ("implicit_pixel", "box", r"WRITE_REGION='box' chooses the pixels the object memories write; "
                              r"MODEL.MEMORY.TYPE='implicit_pixel' writes none per detection"),
])
def test_the_write_region_refuses_what_the_memory_cannot_do(memory_type, value, message):
    config = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
    cfg = load_config(config, ["MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "", "MODEL.MEMORY.TYPE",
                               memory_type, "MODEL.MEMORY.WRITE_REGION", value])
    with pytest.raises(ValueError, match=message):
        build_model(cfg)


def _documented_memory_keys():
    """{key: default as written} of docs/config.md's MODEL.MEMORY table (rows naming one key)."""
    rows = {}
    for line in open(os.path.join(REPO, "docs", "config.md")):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].startswith("`") and cells[0].endswith("`") and cells[0].count("`") == 2:
            rows[cells[0].strip("`")] = cells[1]
    return rows


def _same_default(written: str, value) -> bool:
    text = written.strip("`").replace("\u2212", "-").replace(" ", "")
    if isinstance(value, bool):
        return text == str(value)
    if isinstance(value, (int, float)):
        return float(text) == float(value)
    if isinstance(value, str):
        return text == (value or '""')
    return text == str(value).replace(" ", "")


def test_docs_config_table_names_every_memory_key_with_its_default():
    from detic_memory.config import new_config

    memory = new_config().MODEL.MEMORY
    documented = _documented_memory_keys()
    leaves = [k for k, v in memory.items() if not isinstance(v, type(memory))]  # MAMBA.*, NOISE.*: rows of their own
    assert [k for k in leaves if k not in documented] == []
    wrong = {k: (documented[k], memory[k]) for k in leaves if not _same_default(documented[k], memory[k])}
    assert wrong == {}
    assert not _same_default("0.3", 0.2) and not _same_default("`scene`", "episode")  # the comparison can fail
