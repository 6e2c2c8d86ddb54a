"""MAMBA inside the embodied detector: from the config, inference (banks filled, the base's detections while the
output projections are zero) and a training step through the trainer, on the tiny datasets (conftest.py)."""
import os

import pytest
import torch

from detic_memory.engine import EmbodiedTrainer, memory_parameter_names

from helpers import REPO, SYNTHETIC_BASE, tiny_cfg

MAMBA = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_Mamba.yaml")
MAMBA_PIXEL = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_MambaPixel.yaml")
SMALL = ["MODEL.WEIGHTS", "", "MODEL.MEMORY.MAMBA.CAPACITY", "500", "MODEL.MEMORY.MAMBA.READ_KEYS", "50",
         "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0"]


def frame(seed=0, H=48, W=64):
    from detic_memory.geometry import intrinsics_from_fov, pose_from_xyz_theta

    g = torch.Generator().manual_seed(seed)
    return {"image": torch.rand(3, H, W, generator=g) * 255, "height": H, "width": W,
            "depth": torch.full((H, W), 2.0), "intrinsics": intrinsics_from_fov(90.0, W, H),
            "pose": pose_from_xyz_theta(0.0, 0.0, 1.25, 0.0), "stream_id": "room", "episode_id": 0}


def test_mamba_from_the_config_fills_its_banks_and_starts_as_the_base(tiny_datasets, tmp_path):
    cfg = tiny_cfg(MAMBA, tmp_path, *SMALL)
    torch.manual_seed(0)
    model = EmbodiedTrainer.build_model(cfg).eval()
    base_cfg = tiny_cfg(SYNTHETIC_BASE, tmp_path,
                        *[v for v in SMALL if not v.startswith("MODEL.MEMORY") and v not in ("500", "50")])
    base = EmbodiedTrainer.build_model(base_cfg).eval()
    missing, unexpected = base.load_state_dict({k.replace("backbone.base.", "backbone."): v
                                               for k, v in model.state_dict().items()
                                               if not k.startswith("backbone.memory.")}, strict=False)
    assert not missing and not unexpected
    assert memory_parameter_names(model) and all(n.startswith("backbone.memory.") for n in memory_parameter_names(model))
    with torch.no_grad():
        first = model([frame(0)])[0]["instances"]
        state = model.memory_store.get("room")
        assert all(len(state.banks[f]) > 0 for f in model.backbone.in_features)  # detections above 0.2 wrote pixels
        assert 0 < len(state.banks["instance"]) <= 75
        second = model([frame(1)])[0]["instances"]  # reads the banks: with zero output projections, no change
        plain = base([frame(1)])[0]["instances"]
    torch.testing.assert_close(second.pred_boxes.tensor, plain.pred_boxes.tensor)
    torch.testing.assert_close(second.scores, plain.scores)
    assert len(first) > 0


@pytest.mark.slow
def test_a_mamba_training_step_through_the_trainer_learns_the_output_projections(tiny_datasets, tmp_path):
    cfg = tiny_cfg(MAMBA, tmp_path, *SMALL, "SOLVER.MAX_ITER", "3", "TEST.EVAL_PERIOD", "0",
                   "SOLVER.WEIGHT_DECAY", "0.0", "SOLVER.WEIGHT_DECAY_NORM", "0.0")
    trainer = EmbodiedTrainer(cfg)
    trainer.resume_or_load(resume=False)
    outs = {n: p.detach().clone() for n, p in trainer.model.named_parameters() if ".out." in n}
    assert outs and all(torch.all(v == 0) for v in outs.values())
    trainer.train()
    after = dict(trainer.model.named_parameters())
    assert any(not torch.equal(outs[n], after[n]) for n in outs)  # the banks filled and the attention learned
    store = trainer.model.memory_store
    assert len(store) >= 1 and all(len(store.get(s)) > 0 for s in store.stream_ids)
    results = trainer.test(cfg, trainer.model)
    assert results  # the embodied evaluation ran with MAMBA's banks


def test_mamba_pixel_has_no_instance_bank_and_refusals(tiny_datasets, tmp_path):
    model = EmbodiedTrainer.build_model(tiny_cfg(MAMBA_PIXEL, tmp_path, *SMALL)).eval()
    assert model.memory.kind == "mamba_pixel" and "instance" not in model.memory.init_state().banks
    with torch.no_grad():
        model([frame(0)])
    with pytest.raises(ValueError, match="reads no MODEL.MEMORY.PRECOMPUTED_PATH"):
        EmbodiedTrainer.build_model(tiny_cfg(MAMBA, tmp_path, *SMALL, "MODEL.MEMORY.PRECOMPUTED_PATH", "x.pth"))
    with pytest.raises(ValueError, match="MAMBA.READ_KEYS=0 must be an integer >= 1"):
        EmbodiedTrainer.build_model(tiny_cfg(MAMBA, tmp_path, *SMALL, "MODEL.MEMORY.MAMBA.READ_KEYS", "0"))
