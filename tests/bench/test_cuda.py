"""CUDA against CPU: the memories' write and read, the geometry, and an EmbodiedPredictor's frames give on CUDA what
they give on CPU, within the tolerances stated by each test.

Every test here is marked ``cuda`` and takes the device it compares with CPU as a parameter (``DEVICES``). Where
``torch.cuda.is_available()`` is False, conftest.py deselects them (``make test`` reports them as deselected);
``tools/check_device.sh`` runs them on a machine with CUDA.

TF32 is off in these tests (cuDNN convolutions use it by default on Ampere and later GPUs), so both devices compute
in float32 and the tolerances are float32 rounding: summation order and fused multiply-adds differ between the
devices' kernels. The scenes put every point 0.025 cells (5 mm) or more from a cell boundary, so that rounding cannot
move a point to another cell: the cells written and their view counts are compared exactly.
"""
import copy
import math

import numpy as np
import pytest
import torch

from detic_memory.geometry import backproject_depth, pose_from_xyz_theta
from detic_memory.memory import ExplicitObjectMemory, ImplicitObjectMemory, ImplicitPixelMemory, ObjectObservations
from detic_memory.memory.grid import GroundGrid, cell_keys

from helpers import SYNTHETIC_IMPLICIT_OBJECT

pytestmark = pytest.mark.cuda

# The devices compared with CPU.
DEVICES = ["cuda"]

# float32 results of the same arithmetic in another order
FEATURES = dict(rtol=1e-5, atol=1e-6)  # memory features: sums and means of a few float32 values
POINTS = dict(rtol=1e-5, atol=1e-5)  # back-projected points, in metres (a 3 x 3 inverse on each device)
GRU = dict(rtol=1e-4, atol=1e-5)  # the pixel memory's GRU (matrix products)
BOX_PX = 0.05  # predictor boxes, in pixels of a 48 x 64 frame, after a CenterNet2 R18-FPN
SCORE = 1e-3  # predictor scores


@pytest.fixture(autouse=True)
def float32_on_cuda():
    saved = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = saved


# The scene: an 8 x 4 camera, fx = fy = 10, looking along +x at 1 m height; at depth 2.1 m (rows 0-1) and 1.7 m (rows
# 2-3) column u sees y = -(u - 3.5) d / 10: with 0.2 m cells every point is 0.025 cells or more from a boundary, at the
# image's resolution and at half of it.
H, W = 4, 8
K = torch.tensor([[10.0, 0.0, 3.5], [0.0, 10.0, 1.5], [0.0, 0.0, 1.0]])
DEPTH = torch.tensor([2.1, 2.1, 1.7, 1.7])[:, None].expand(H, W).contiguous()
POSES = [pose_from_xyz_theta(0.0, 0.0, 1.0, 0.0), pose_from_xyz_theta(0.4, 0.2, 1.0, 0.0),
         pose_from_xyz_theta(0.0, 0.0, 1.0, math.pi / 2), pose_from_xyz_theta(-0.6, 1.0, 1.2, math.pi)]
SIZES = [(H, W), (H // 2, W // 2)]
D2 = 16


def observations(frame, boxes):
    """Frame ``frame``'s three objects (one below tau_s = 0.3): masks, or with ``boxes`` integer boxes (so that no
    pixel centre lies on a box edge)."""
    g = torch.Generator().manual_seed(frame)
    features = torch.randn(3, D2, generator=g)
    scores = torch.tensor([0.9, 0.6, 0.2])
    if boxes:
        b = torch.tensor([[0, 0, 3, 4], [2, 1, 8, 3], [5, 0, 8, 4]], dtype=torch.float32)
        return ObjectObservations(features, scores, boxes=torch.roll(b, frame, 0))
    return ObjectObservations(features, scores, masks=torch.rand(3, H, W, generator=g) > 0.5)


def on(obs, device):
    move = (lambda t: None if t is None else t.to(device))
    return ObjectObservations(move(obs.features), move(obs.scores), masks=move(obs.masks), boxes=move(obs.boxes))


def walk(memory, device, write):
    """Every pose's frame written with ``write(memory, state, depth, K, pose, frame)``, then read at SIZES: the state
    and the reads (on CPU)."""
    memory = copy.deepcopy(memory).to(device)
    state = memory.init_state(device=device)
    with torch.no_grad():
        for f, pose in enumerate(POSES):
            write(memory, state, DEPTH[None].to(device), K[None].to(device), pose[None].to(device), f)
        reads = memory.read([state], DEPTH[None].to(device), K[None].to(device), POSES[0][None].to(device), SIZES)
    assert state.keys.device.type == torch.device(device).type
    return state, [r.cpu() for r in reads]


def assert_same_memory(cpu, other, tol=FEATURES):
    """The same cells with the same view counts, and features within ``tol``."""
    n = cpu.num_cells
    assert other.num_cells == n > 0
    rows = other.lookup(cpu.keys[:n].to(other.keys.device)).cpu()
    assert bool((rows >= 0).all())
    assert torch.equal(other.counts[: other.num_cells].cpu()[rows], cpu.counts[:n])
    assert torch.equal(other.feature_index[: other.num_cells].cpu()[rows] >= 0, cpu.feature_index[:n] >= 0)
    torch.testing.assert_close(other.cell_values(normalise=False).cpu()[rows], cpu.cell_values(normalise=False), **tol)


def object_write(memory, state, depth, K, pose, frame, boxes):
    memory.write([state], depth, K, pose, [on(observations(frame, boxes), depth.device)])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("boxes", [False, True], ids=["masks", "boxes"])
def test_implicit_object_memory_write_and_read(device, boxes):
    memory = ImplicitObjectMemory(feature_dim=D2, score_thresh=0.3)
    write = (lambda m, s, d, k, p, f: object_write(m, s, d, k, p, f, boxes))
    (cpu, cpu_reads), (other, reads) = walk(memory, "cpu", write), walk(memory, device, write)
    assert_same_memory(cpu, other)
    assert cpu_reads[0].abs().sum() > 0  # the read sees written objects
    for a, b in zip(cpu_reads, reads):
        torch.testing.assert_close(b, a, **FEATURES)


@pytest.mark.parametrize("device", DEVICES)
def test_explicit_object_memory_write_and_read(device):
    classes = torch.randn(5, D2, generator=torch.Generator().manual_seed(1))
    memory = ExplicitObjectMemory(classes, occupancy_thresh=0.4, feature_dim=D2, score_thresh=0.3)
    write = (lambda m, s, d, k, p, f: object_write(m, s, d, k, p, f, False))
    (cpu, cpu_reads), (other, reads) = walk(memory, "cpu", write), walk(memory, device, write)
    assert_same_memory(cpu, other)
    rows = other.lookup(cpu.keys[: cpu.num_cells].to(device)).cpu()
    labels = memory.cell_labels(cpu)
    assert torch.equal(copy.deepcopy(memory).to(device).cell_labels(other).cpu()[rows], labels)
    assert bool((labels >= 0).any())  # some cells are read as a class
    assert cpu_reads[0].abs().sum() > 0
    for a, b in zip(cpu_reads, reads):
        torch.testing.assert_close(b, a, **FEATURES)


@pytest.mark.parametrize("device", DEVICES)
def test_implicit_pixel_memory_write_and_read(device):
    torch.manual_seed(0)
    memory = ImplicitPixelMemory(pixel_dim=6, hidden_dim=8)

    def write(m, state, depth, K, pose, frame):
        g = torch.Generator().manual_seed(frame)
        size = SIZES[frame % 2]  # the image's resolution and half of it
        m.write([state], depth, K, pose, torch.randn(1, 6, *size, generator=g).to(depth.device))

    (cpu, cpu_reads), (other, reads) = walk(memory, "cpu", write), walk(memory, device, write)
    assert_same_memory(cpu, other, GRU)
    for a, b in zip(cpu_reads, reads):
        torch.testing.assert_close(b, a, **GRU)


@pytest.mark.parametrize("device", DEVICES)
def test_backprojection_and_cells(device):
    g = torch.Generator().manual_seed(0)
    depth = 0.5 + 6 * torch.rand(2, 12, 16, generator=g)
    Ks = torch.tensor([[[12.0, 0.0, 7.5], [0.0, 12.0, 5.5], [0.0, 0.0, 1.0]],
                       [[9.0, 0.0, 8.0], [0.0, 11.0, 6.0], [0.0, 0.0, 1.0]]])
    poses = torch.stack([pose_from_xyz_theta(1.3, -2.2, 1.1, 0.7), pose_from_xyz_theta(-4.0, 0.5, 0.9, -2.5)])
    points = backproject_depth(depth, Ks, poses)
    torch.testing.assert_close(backproject_depth(depth.to(device), Ks.to(device), poses.to(device)).cpu(), points,
                               **POINTS)

    grid = GroundGrid(cell_size=0.2)
    exact = backproject_depth(depth.double(), Ks.double(), poses.double())
    g64 = grid.ground_coords(exact) / grid.cell_size
    far = ((g64 - g64.floor()).clamp(1e-3, 1 - 1e-3) == (g64 - g64.floor())).all(-1)  # > 1e-3 cells from an edge
    assert far.float().mean() > 0.95
    cells, ok = grid.cells_of(points)
    cells_d, ok_d = grid.cells_of(points.to(device))
    assert torch.equal(ok_d.cpu(), ok) and bool(ok.all())
    assert torch.equal(cells_d.cpu()[far], cells[far])
    assert torch.equal(cell_keys(cells_d).cpu()[far], cell_keys(cells)[far])

    # the memories' path: every pixel's cell key, computed on its own (float64 rays, float32 points)
    keys, valid = grid.pixel_cells(depth, Ks, poses, max_depth=5.0)
    keys_d, valid_d = grid.pixel_cells(depth.to(device), Ks.to(device), poses.to(device), max_depth=5.0)
    assert torch.equal(valid_d.cpu(), valid) and 0 < int(valid.sum()) < valid.numel()
    assert torch.equal(keys_d.cpu()[valid & far], keys[valid & far])
    assert torch.equal(keys[valid & far], cell_keys(cells)[valid & far])  # the points' own cells


def assert_same_detections(cpu, other):
    """The same detections: as many, the same scores (sorted, within SCORE), and at least 95 % of the CPU detections
    found on the device (same class, box within BOX_PX pixels, score within SCORE). Random weights give many boxes of
    nearly equal scores: where two overlapping ones tie within rounding, NMS may keep either (the same score, another
    box)."""
    boxes, scores, classes = (t.cpu() for t in (cpu.pred_boxes.tensor, cpu.scores, cpu.pred_classes))
    boxes_d, scores_d, classes_d = (t.cpu() for t in (other.pred_boxes.tensor, other.scores, other.pred_classes))
    assert len(scores_d) == len(scores) > 0
    torch.testing.assert_close(scores_d.sort().values, scores.sort().values, rtol=0, atol=SCORE)
    free, found = torch.ones(len(scores_d), dtype=torch.bool), 0
    for i in torch.argsort(scores, descending=True).tolist():
        close = free & (classes_d == classes[i]) & ((boxes_d - boxes[i]).abs().amax(1) <= BOX_PX) & \
            ((scores_d - scores[i]).abs() <= SCORE)
        if bool(close.any()):
            free[int(torch.nonzero(close)[0])] = False
            found += 1
    assert found >= 0.95 * len(scores), f"{found} of {len(scores)} CPU detections found on the device"


def assert_same_views(cpu, other, tol):
    """The same cells with the same view counts; features within ``tol`` in at least 95 % of the cells that hold any
    (a box edge within rounding of a pixel centre may take that pixel in on one device and not on the other)."""
    n = cpu.num_cells
    assert other.num_cells == n > 0
    rows = other.lookup(cpu.keys[:n].to(other.keys.device)).cpu()
    assert bool((rows >= 0).all())
    assert torch.equal(other.counts[: other.num_cells].cpu()[rows], cpu.counts[:n])
    a, b = cpu.cell_values(normalise=False), other.cell_values(normalise=False).cpu()[rows]
    held = (a != 0).any(1) | (b != 0).any(1)
    close = (b - a).abs() <= tol["atol"] + tol["rtol"] * a.abs()
    assert int(held.sum()) > 0 and float(close.all(1)[held].float().mean()) >= 0.95


def predictor(device):
    from detic_memory import EmbodiedPredictor
    from detic_memory.config import load_config

    opts = ["MODEL.DEVICE", device, "MODEL.WEIGHTS", "", "MODEL.MEMORY.PRECOMPUTED_PATH", "",
            "INPUT.MIN_SIZE_TEST", "48", "INPUT.MAX_SIZE_TEST", "64",  # the frames' own size: no resize
            "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.CENTERNET.INFERENCE_TH", "0.0",
            "MODEL.MEMORY.SCORE_THRESH", "0.0",  # random weights: keep and write every detection
            # no top-k cut among near-equal scores: more proposals than the 48 x 64 frame's 66 locations, more
            # detections than its proposals' boxes
            "MODEL.CENTERNET.POST_NMS_TOPK_TEST", "128", "TEST.DETECTIONS_PER_IMAGE", "4000",
            "MODEL.MEMORY.PROJ_INIT", "xavier"]  # W_m not zero: the read changes the features
    torch.manual_seed(0)
    return EmbodiedPredictor(load_config(SYNTHETIC_IMPLICIT_OBJECT, opts))


@pytest.mark.parametrize("device", DEVICES)
def test_embodied_predictor_frames(device):
    """Two frames of one stream on the synthetic config (CenterNet2 R18-FPN, random weights): the same detections and
    views on both devices. The second frame reads the first frame's memory as CPU wrote it (copied to the device), so
    that both read the same memory."""
    cpu = predictor("cpu")
    other = predictor(device)
    other.model.load_state_dict(cpu.model.state_dict())
    assert next(other.model.parameters()).device.type == torch.device(device).type
    # 48 x 64 frames, fx = fy = 21 and cx = 31.5 at 2.1 m: 0.1 m a column; the camera 0.025 m off the grid, so that
    # at every FPN level's resolution the columns' cells are an eighth of a cell or more from a boundary
    rng = np.random.default_rng(0)
    K48 = np.array([[21.0, 0.0, 31.5], [0.0, 21.0, 23.5], [0.0, 0.0, 1.0]], dtype=np.float32)
    depth = np.full((48, 64), 2.1, dtype=np.float32)
    for x in (0.0, 0.4):
        if x:
            other.memory_store.set("room", cpu.memory_store.get("room").clone().to(device))
            assert cpu.memory_store.get("room").cell_values().abs().sum() > 0  # the second frame reads objects
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        pose = pose_from_xyz_theta(x, 0.025, 1.0, 0.0).numpy()
        outputs = [p(rgb, depth, K48, pose, stream_id="room") for p in (cpu, other)]
        assert_same_detections(*outputs)
        assert other.memory_store.get("room").keys.device.type == torch.device(device).type
        assert_same_views(cpu.memory_store.get("room"), other.memory_store.get("room"), dict(rtol=1e-3, atol=1e-4))
