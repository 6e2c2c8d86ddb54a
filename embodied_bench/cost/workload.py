"""The cost benchmark's workload: the paper's detector at 640x480 with random GroupNorm weights (with and without
memory, the same weights), a synthetic indoor walk, and memories prefilled along it (:mod:`embodied_bench.cost`)."""
from __future__ import annotations

import copy
import math
import os

import torch
from detectron2.config import get_cfg
from detectron2.engine import DefaultPredictor

from detic_memory import add_detic_memory_config
from detic_memory.geometry import pose_from_xyz_theta, scale_intrinsics
from detic_memory.memory import ObjectObservations
from detic_memory.paths import PROJECT_ROOT
from detic_memory.runtime.predictor import EmbodiedPredictor

H, W = 480, 640
CAMERA_HEIGHT = 1.0
STEP = 0.25  # metres between frames along the path
DETECTIONS = 30
CONFIGS = {
    None: "Detic-C2_R50_FPN_MP3D15.yaml",
    "implicit_object": "Detic-C2_R50_FPN_MP3D15_ImplicitObjectMemory.yaml",
    "explicit_object": "Detic-C2_R50_FPN_MP3D15_ExplicitObjectMemory.yaml",
    "implicit_pixel": "Detic-C2_R50_FPN_MP3D15_ImplicitPixelMemory.yaml",
    "mamba": "Detic-C2_R50_FPN_MP3D15_Mamba.yaml",
    "mamba_pixel": "Detic-C2_R50_FPN_MP3D15_MambaPixel.yaml",
}
MAMBA = ("mamba", "mamba_pixel")


def simulate_path(length_m, gen):
    """A smoothly wandering robot path: (x, y, theta) every STEP metres."""
    n = int(round(length_m / STEP)) + 1
    x = y = theta = 0.0
    out = []
    for k in range(n):
        out.append((x, y, theta))
        theta += float(torch.randn((), generator=gen)) * 0.08
        if k % 20 == 19:  # a turn every 5 m
            theta += float(torch.empty(()).uniform_(-1.2, 1.2, generator=gen))
        x += STEP * math.cos(theta)
        y += STEP * math.sin(theta)
    return out


def indoor_depth(h, w, K, gen):
    """Depth of a camera 1 m above a floor looking horizontally at walls 2.5-7 m away."""
    fy, cy = float(K[1, 1]), float(K[1, 2])
    v = torch.arange(h, dtype=torch.float32)[:, None]
    u = torch.arange(w, dtype=torch.float32)[None, :]
    floor = torch.where(v > cy, CAMERA_HEIGHT * fy / (v - cy).clamp(min=1e-3), torch.full_like(v, float("inf")))
    phase = float(torch.rand((), generator=gen)) * 6.28
    wall = 4.75 + 2.25 * torch.sin(u / w * 3.0 + phase)
    return torch.minimum(floor, wall).expand(h, w).contiguous()


def make_frames(n, path_end, K, gen):
    """n frames continuing the path from ``path_end``: (rgb uint8 HxWx3, depth HxW, pose 4x4) as numpy."""
    x, y, theta = path_end
    frames = []
    for _ in range(n):
        x, y = x + STEP * math.cos(theta), y + STEP * math.sin(theta)
        theta += float(torch.randn((), generator=gen)) * 0.08
        depth = indoor_depth(H, W, K, gen)
        shade = (255 * (depth / 10.0).clamp(0, 1)).to(torch.uint8)
        noise = torch.randint(0, 64, (H, W, 3), generator=gen, dtype=torch.uint8)
        rgb = (shade[..., None] // 2 + noise).numpy()
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, theta).numpy()
        frames.append((rgb, depth.numpy(), pose))
    return frames


def prefill(memory, path, K, gen, checkpoints, device, feature_dim, dtype=torch.float32):
    """Write one 80x60 frame per path step; snapshot the state at the given path lengths (metres)."""
    h, w = 60, 80
    Ks = scale_intrinsics(K, (H, W), (h, w))
    state = memory.init_state(device=device, dtype=dtype)
    snaps = {}
    for k, (x, y, th) in enumerate(path):
        depth = indoor_depth(h, w, Ks, gen).to(device)
        pose = pose_from_xyz_theta(x, y, CAMERA_HEIGHT, th).to(device)
        with torch.no_grad():
            if memory.kind == "implicit_pixel":
                features = torch.randn(1, memory.pixel_dim, 15, 20, generator=gen).to(device)
                memory.write([state], depth[None], Ks[None].to(device), pose[None], features)
            else:
                boxes = torch.tensor([[5.0, 5.0, 25.0, 40.0], [30, 10, 45, 50], [50, 20, 60, 55], [62, 5, 78, 45]])
                obs = ObjectObservations(torch.randn(4, feature_dim, generator=gen).to(device),
                                         torch.full((4,), 0.9, device=device), boxes=boxes.to(device))
                memory.write([state], depth[None], Ks[None].to(device), pose[None], [obs])
        travelled = k * STEP
        for c in checkpoints:
            if c not in snaps and travelled >= c - 1e-9:
                snaps[c] = state.clone()
    return snaps


def paper_config(memory_type, device, mask=False, write_stride=None):
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    cfg.merge_from_file(os.path.join(PROJECT_ROOT, "configs", CONFIGS[memory_type]))
    cfg.MODEL.DEVICE = str(device)
    cfg.MODEL.WEIGHTS = ""
    cfg.MODEL.RESNETS.NORM = "GN"
    cfg.MODEL.FPN.NORM = "GN"
    cfg.MODEL.MASK_ON = bool(mask)
    cfg.INPUT.MIN_SIZE_TEST = H
    cfg.INPUT.MAX_SIZE_TEST = W
    cfg.MODEL.ROI_HEADS.SCORE_THRESH_TEST = 0.0
    cfg.TEST.DETECTIONS_PER_IMAGE = DETECTIONS
    if memory_type is not None:
        cfg.MODEL.MEMORY.SCORE_THRESH = 0.0
        cfg.MODEL.MEMORY.PRECOMPUTED_PATH = ""
        if write_stride is not None:
            cfg.MODEL.MEMORY.WRITE_STRIDE = int(write_stride)
    cfg.freeze()
    return cfg


def base_weights(device, mask):
    torch.manual_seed(0)
    predictor = DefaultPredictor(paper_config(None, device, mask))
    return predictor, {k: v.clone() for k, v in predictor.model.state_dict().items()}


def memory_predictor(memory_type, device, weights, mask=False, write_stride=None):
    predictor = EmbodiedPredictor(paper_config(memory_type, device, mask, write_stride))
    missing, unexpected = predictor.model.load_state_dict(copy.deepcopy(weights), strict=False)
    own = ("backbone.memory_proj.", "backbone.memory.")
    if unexpected or any(not k.startswith(own) for k in missing):
        raise RuntimeError(f"weights do not map onto the memory model: missing {missing}, unexpected {unexpected}")
    return predictor


def full_banks(memory, device, gen):
    """A MAMBA state whose banks are at capacity (random entries): every read samples its full READ_KEYS, as after
    a long walk."""
    state = memory.init_state(device=device)
    for name, bank in state.banks.items():
        bank.entries = torch.randn(memory.capacity, bank.dim, generator=gen).to(device)
    return state


def stored_bytes(state):
    """Bytes of a memory state as saved (its state_dict's tensors: no spare capacity)."""
    return sum(v.numel() * v.element_size() for v in state.state_dict().values() if torch.is_tensor(v))
