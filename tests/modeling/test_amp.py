"""Mixed precision with every memory type, on CPU with bfloat16 autocast: inference (TEST.AMP) gives detections and
memories close to float32's, the states stay float32 and finite; a training step under autocast gives finite losses
and gradients into the memory layers. Detectron2 0.6's AMPTrainer needs CUDA (its run_step asserts it), so the
training step is the model's losses and backward under ``torch.autocast("cpu", dtype=torch.bfloat16)``, as
AMPTrainer runs them on a GPU with float16.

Tolerances: bfloat16 keeps 8 significant bits (a relative rounding of 2^-9 = 0.2 % per operation), and a random
ResNet-18 FPN with cascade heads compounds that over some 30 layers: z_o (and so the memory's M / V, their average)
come out within about 2 % of float32's. Random weights score every detection within a few hundredths of the others,
so that error may swap the last of the top 10: at least 8 of float32's 10 detections must have a bfloat16 one of the
same class with IoU > 0.99, whose score is within 0.02, box within 0.01 pixel and z_o within 3 % (relative L2);
measured here: 9-10 matched, scores 0.015, boxes 0.001 pixel, z_o 1.7 %. The memory sees the same cells with the
same view counts (which cells a frame sees comes from its depth and pose, in float32 under autocast too), and its
M / V is within 5 % (measured: 1.5 %); MAMBA's banks are float32 and finite.
"""
import os

import numpy as np
import pytest
import torch
from detectron2.structures import Boxes, Instances, pairwise_iou
from detectron2.utils.events import EventStorage

from detic_memory import build_model
from detic_memory.config import load_config
from detic_memory.modeling.precision import autocast_enabled, full_precision

from helpers import REPO
from helpers import SYNTHETIC_CONFIGS as CONFIGS
from helpers import random_frame as frame
from helpers import synthetic_predictor as predictor

TYPES = list(CONFIGS)
BF16 = ("TEST.AMP.ENABLED", "True", "TEST.AMP.DTYPE", "bfloat16")


def spatial(memory_type):
    return memory_type not in ("mamba", "mamba_pixel")


@pytest.mark.parametrize("memory_type", TYPES)
def test_inference_under_bfloat16_autocast_is_close_to_float32(memory_type):
    full, half = predictor(memory_type), predictor(memory_type, *BF16)
    assert full.autocast_dtype is None and half.autocast_dtype == torch.bfloat16
    for k in range(3):
        f = frame(0, k)
        want, got = full(**f), half(**f)
        assert len(got) == len(want) > 0
        for name in ("scores", "pred_embeddings"):
            assert getattr(got, name).dtype == torch.float32
        assert got.pred_boxes.tensor.dtype == torch.float32
        iou = pairwise_iou(want.pred_boxes, got.pred_boxes)
        iou[want.pred_classes[:, None] != got.pred_classes[None, :]] = 0  # a box may be detected as several classes
        best, match = iou.max(dim=1)
        ok = best > 0.99
        assert int(ok.sum()) >= 8, best
        assert (got.scores[match[ok]] - want.scores[ok]).abs().max() <= 0.02
        assert (got.pred_boxes.tensor[match[ok]] - want.pred_boxes.tensor[ok]).abs().max() <= 0.01
        z, z_want = got.pred_embeddings[match[ok]], want.pred_embeddings[ok]
        assert (z - z_want).norm() <= 0.03 * z_want.norm()
    a, b = full.memory_store.get("robot0"), half.memory_store.get("robot0")
    if spatial(memory_type):
        assert b.features.dtype == torch.float32 and b.num_cells == a.num_cells > 0
        assert torch.equal(a.keys[: a.num_cells], b.keys[: b.num_cells])
        assert torch.equal(a.counts[: a.num_cells], b.counts[: b.num_cells])
        m, m_want = b.cell_values(), a.cell_values()
        assert torch.isfinite(m).all() and (m - m_want).norm() <= 0.05 * m_want.norm()
    else:
        for name, bank in b.banks.items():
            assert bank.entries.dtype == torch.float32 and torch.isfinite(bank.entries).all()
            assert len(bank) > 0


def test_float16_storage_under_autocast_stays_float16_and_finite():
    half = predictor("implicit_object", "MODEL.MEMORY.STORAGE_DTYPE", "float16", *BF16)
    for k in range(3):
        half(**frame(0, k))
    state = half.memory_store.get("robot0")
    assert state.features.dtype == torch.float16 and torch.isfinite(state.features).all()


def test_memory_reads_and_writes_run_without_autocast():
    seen = []
    p = predictor("implicit_object", *BF16)
    memory = p.model.memory
    for method in ("read_projected", "write"):
        original = getattr(memory, method)

        def spy(*args, _original=original, _method=method, **kwargs):
            seen.append((_method, autocast_enabled("cpu")))
            return _original(*args, **kwargs)

        setattr(memory, method, spy)
    p(**frame(0, 0))
    assert seen == [("read_projected", False), ("write", False)]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert autocast_enabled("cpu")
        with full_precision("cpu"):
            assert not autocast_enabled("cpu")
        assert autocast_enabled("cpu")


def training_batch(stream, k, scale=3):
    """Frame k of the stream at ``scale`` times the predictor tests' 64 x 48 (intrinsics and box scaled with it), so
    that every FPN level, P7 (stride 128) included, is at least 2 x 2: on CPUs with AVX512-BF16, oneDNN's bfloat16
    weight gradient of a 3 x 3, stride-2 convolution over a 1 x 1 map (P7 of a 64 x 48 image) holds garbage, often
    non-finite (measured with torch 2.14.1; a 1 x 2 map and larger ones are right)."""
    f = frame(stream, k, size=(48 * scale, 64 * scale))
    h, w = f["depth"].shape
    intrinsics = np.array(f["intrinsics"], dtype=np.float64)
    intrinsics[:2, :2] *= scale
    intrinsics[:2, 2] = (intrinsics[:2, 2] + 0.5) * scale - 0.5  # the same rays through the pixels' centres
    inst = Instances((h, w))
    inst.gt_boxes = Boxes(torch.tensor([[8.0, 6.0, 40.0, 30.0]]) * scale)
    inst.gt_classes = torch.tensor([1])
    return {"image": torch.as_tensor(f["rgb"].transpose(2, 0, 1).astype(np.float32)), "height": h, "width": w,
            "depth": torch.as_tensor(f["depth"]), "intrinsics": torch.as_tensor(intrinsics, dtype=torch.float32),
            "pose": torch.as_tensor(f["pose"], dtype=torch.float32), "stream_id": f["stream_id"], "episode_id": 0,
            "frame_index": k, "instances": inst}


@pytest.mark.parametrize("memory_type", TYPES)
def test_a_training_step_under_bfloat16_autocast(memory_type):
    """Two steps of two frames (streams robot0 and robot1): losses under autocast, backward and SGD outside it, as
    AMPTrainer does. The object memories read a memory written at inference first (training does not write them);
    the pixel memory and MAMBA write in training and read it at the second step."""
    cfg = load_config(os.path.join(REPO, "configs",
                                   "synthetic", CONFIGS[memory_type]),
                      ["MODEL.WEIGHTS", "", "MODEL.MEMORY.PROJ_INIT", "xavier", "MODEL.MEMORY.SCORE_THRESH", "0.0",
                       "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0"])
    torch.manual_seed(0)
    model = build_model(cfg)
    if memory_type in ("implicit_object", "explicit_object"):
        model.eval()
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            for k in range(2):  # the views the training steps then read
                model([training_batch(0, k), training_batch(1, k)])
    model.train()
    optimizer = torch.optim.SGD(model.parameters(), lr=1e-6)
    memory_params = {n: p for n, p in model.named_parameters() if n.startswith("backbone.memory")}
    assert memory_params
    for step in range(2):
        with EventStorage(step):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                losses = model([training_batch(0, step), training_batch(1, step)])
                total = sum(losses.values())
        assert all(torch.isfinite(v) for v in losses.values()), losses
        optimizer.zero_grad()
        total.backward()
        for n, p in model.named_parameters():
            assert p.grad is None or torch.isfinite(p.grad).all(), n
        optimizer.step()
    grads = [p.grad for n, p in memory_params.items() if "instance" not in n and "gru.bias_hh" not in n]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    for sid in ("robot0", "robot1"):
        state = model.memory_store.get(sid)
        tensors = [b.entries for b in state.banks.values()] if not spatial(memory_type) else [state.features]
        assert all(t.dtype == torch.float32 and torch.isfinite(t).all() for t in tensors)
        assert any(t.numel() for t in tensors)


def test_embodied_trainer_takes_detectron2s_amp_trainer(tiny_datasets, tmp_path):
    from detectron2.engine import AMPTrainer

    from detic_memory.engine import EmbodiedTrainer

    from helpers import SYNTHETIC_IMPLICIT_OBJECT, tiny_cfg

    cfg = tiny_cfg(SYNTHETIC_IMPLICIT_OBJECT, tmp_path, "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
                   "SOLVER.AMP.ENABLED", "True")
    trainer = EmbodiedTrainer(cfg)
    assert isinstance(trainer._trainer, AMPTrainer)
    if not torch.cuda.is_available():  # Detectron2 0.6's AMPTrainer.run_step: "CUDA is required for AMP training!"
        with pytest.raises(AssertionError, match="CUDA is required"):
            trainer._trainer.run_step()


def test_test_amp_dtype_is_checked():
    with pytest.raises(ValueError, match="TEST.AMP.DTYPE='half'"):
        predictor("implicit_object", "TEST.AMP.ENABLED", "True", "TEST.AMP.DTYPE", "half")
    p = predictor("implicit_object", "TEST.AMP.ENABLED", "True")  # "": the device's default, bfloat16 on CPU
    assert p.autocast_dtype == torch.bfloat16
