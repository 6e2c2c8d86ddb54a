"""What a new user hands EmbodiedPredictor first: integer depth (refused unless its scale is given), no weights
(a model initialised from SEED, the same in every process), a CUDA config on a machine without CUDA."""
import logging

import numpy as np
import pytest
import torch

from detic_memory import EmbodiedPredictor
from detic_memory.geometry import metric_depth
from detic_memory.runtime.predictor import BasePredictor

from helpers import predictor_cfg

H, W = 36, 48
K = np.array([[40.0, 0, (W - 1) / 2], [0, 40.0, (H - 1) / 2], [0, 0, 1]])
POSE = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.2], [0, 0, 0, 1]], dtype=np.float64)  # looking along +y


def frame(seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (H, W, 3), dtype=np.uint8)


def memory_of(predictor, stream):
    state = predictor.memory_store.get(stream)
    return state.num_cells, state.cells(), state.cell_values()


def test_integer_depth_is_refused_with_its_dtype_and_the_fix_unless_its_scale_is_given():
    predictor = EmbodiedPredictor(predictor_cfg())
    millimetres = np.full((H, W), 2500, dtype=np.uint16)  # a RealSense's 16UC1: 2.5 m
    with pytest.raises(ValueError, match=r"depth is uint16 .*float metres; pass depth_scale=1000"):
        predictor(frame(), millimetres, K, POSE, stream_id="mm")
    with pytest.raises(KeyError):
        predictor.memory_store.get("mm")  # refused before the model: no memory made
    with pytest.raises(ValueError, match=r"frames\[0\]: depth is int32"):
        predictor.batch([dict(rgb=frame(), depth=millimetres.astype(np.int32), intrinsics=K, pose=POSE)])
    scaled = predictor(frame(), millimetres, K, POSE, stream_id="mm", depth_scale=1000)
    metres = predictor(frame(), np.full((H, W), 2.5, dtype=np.float32), K, POSE, stream_id="m")
    assert torch.equal(scaled.scores, metres.scores) and torch.equal(scaled.pred_boxes.tensor, metres.pred_boxes.tensor)
    n_mm, cells_mm, values_mm = memory_of(predictor, "mm")
    n_m, cells_m, values_m = memory_of(predictor, "m")
    assert n_mm == n_m > 0 and torch.equal(cells_mm, cells_m) and torch.equal(values_mm, values_m)
    with pytest.raises(ValueError, match="depth_scale -1 must be a positive number"):
        predictor(frame(), millimetres, K, POSE, depth_scale=-1)


def test_the_one_depth_rule_on_arrays_tensors_and_the_models_inputs():
    assert metric_depth(np.array([[2500]], np.uint16), 1000).tolist() == [[2.5]]
    assert metric_depth(torch.tensor([[5000]], dtype=torch.int32), 5000.0).dtype == torch.float32
    assert metric_depth(np.array([[1.5]], np.float64)).dtype == np.float32
    with pytest.raises(ValueError, match=r"batched_inputs\[0\]: 'depth' is torch.int64"):
        predictor = EmbodiedPredictor(predictor_cfg())
        predictor.model([{"image": torch.zeros(3, H, W), "height": H, "width": W,
                          "depth": torch.full((H, W), 2500), "intrinsics": torch.tensor(K, dtype=torch.float32),
                          "pose": torch.tensor(POSE, dtype=torch.float32), "stream_id": "s"}])


def test_untrained_predictors_are_the_same_in_every_process_and_leave_the_global_random_state_alone():
    cfg = predictor_cfg()
    assert cfg.MODEL.WEIGHTS == "" and cfg.SEED < 0
    torch.manual_seed(123)
    a = EmbodiedPredictor(cfg)
    after_a = torch.rand(1)
    torch.manual_seed(456)  # another global state: the model is the same
    b = EmbodiedPredictor(cfg)
    torch.manual_seed(123)
    assert torch.equal(torch.rand(1), after_a)  # building a model drew nothing from the global generator
    for (name, pa), (_, pb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert torch.equal(pa, pb), name
    depth = np.full((H, W), 2.0, dtype=np.float32)
    out_a, out_b = (p(frame(1), depth, K, POSE, stream_id="s") for p in (a, b))
    assert len(out_a) > 0 and torch.equal(out_a.scores, out_b.scores)
    assert torch.equal(memory_of(a, "s")[2], memory_of(b, "s")[2])
    seeded = cfg.clone()
    seeded.SEED = 7
    c = EmbodiedPredictor(seeded)
    assert any(not torch.equal(pa, pc) for pa, pc in zip(a.model.state_dict().values(), c.model.state_dict().values()))
    base_cfg = cfg.clone()
    base_cfg.MODEL.META_ARCHITECTURE, base_cfg.MODEL.MEMORY.ENABLED = "GeneralizedRCNN", False
    base = [BasePredictor(base_cfg)(frame(1)) for _ in range(2)]
    assert torch.equal(base[0].scores, base[1].scores)


@pytest.mark.skipif(torch.cuda.is_available(), reason="the fallback of a machine without CUDA")
def test_a_cuda_config_runs_on_the_cpu_with_one_warning(caplog):
    cfg = predictor_cfg()
    cfg.MODEL.DEVICE = "cuda"
    cfg.freeze()
    with caplog.at_level(logging.WARNING, logger="detic_memory.config"):
        predictor = EmbodiedPredictor(cfg)
    warnings = [r.getMessage() for r in caplog.records if r.name == "detic_memory.config"]
    assert len(warnings) == 1 and "CUDA is not available: running on cpu" in warnings[0]
    assert predictor.cfg.MODEL.DEVICE == "cpu" and cfg.MODEL.DEVICE == "cuda"  # the caller's config as it was
    assert next(predictor.model.parameters()).device.type == "cpu"
    assert len(predictor(frame(), np.full((H, W), 2.0, np.float32), K, POSE)) > 0
