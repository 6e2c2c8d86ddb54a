"""MAMBA, the paper's video-detection baseline, in plain PyTorch (no Detectron2 import).

Sun et al., "MAMBA: Multi-level Aggregation via Memory Bank for Video Object Detection", AAAI 2021, with the
settings of the paper's experiments:

- a **pixel memory bank** per enhanced feature level: after each frame, for each detection scoring at least
  ``write_score`` (0.2), up to ``pixels_per_box`` (100) random feature pixels inside its box (at that level's own
  stride, the box clipped to the map) are appended;
- an **instance memory bank**: the box-head features of the top ``top_proposals`` (75) proposals of each frame;
- each bank holds at most ``capacity`` (20 000) entries (beyond it, random old entries are replaced), and each read
  samples ``read_keys`` (2 000) of them at random;
- **enhancement** (:class:`MemoryAttention`): multi-head attention (16 heads) of the features (queries, through a
  learned projection) over the sampled entries (keys, through a learned projection; values: the raw entries), then
  a grouped 1 x 1 output projection (one group per head), added residually. The output projection starts at zero, so
  a wrapped detector starts as its base. Pixels are enhanced before the proposal generator, ROI features after the
  box head (once per cascade stage).

``MambaMemory(instance_dim=0)`` is the pixel-only variant (``mamba_pixel``). Randomness (which pixels are written,
which entries replaced and read) comes from the memory's own generator, seeded at construction
(:meth:`MambaMemory.manual_seed`), so a run is reproducible.
"""
from typing import Dict, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["FeatureBank", "MambaState", "MemoryAttention", "MambaMemory"]

_STATE_VERSION = 1


class FeatureBank:
    """The entries (n, C) of one bank of one stream: at most ``capacity``; :meth:`append` replaces random old
    entries once full."""

    def __init__(self, dim: int, capacity: int = 20_000, device=None, dtype: torch.dtype = torch.float32):
        if capacity < 1:
            raise ValueError(f"bank capacity must be >= 1, got {capacity}")
        self.dim, self.capacity = int(dim), int(capacity)
        self.entries = torch.zeros(0, self.dim, device=device, dtype=dtype)

    def __len__(self) -> int:
        return int(self.entries.shape[0])

    @property
    def device(self) -> torch.device:
        return self.entries.device

    def append(self, features: Tensor, generator: torch.Generator) -> None:
        """Add ``features`` (m, C): into the free room first; the rest replaces distinct random entries among those
        held before this call (a frame never overwrites its own entries). More new entries than the capacity: a
        random ``capacity`` of them are kept."""
        if features.dim() != 2 or features.shape[1] != self.dim:
            raise ValueError(f"bank entries must be (m, {self.dim}), got {tuple(features.shape)}")
        features = features.detach().to(device=self.device, dtype=self.entries.dtype)
        m, n = features.shape[0], len(self)
        if m == 0:
            return
        if m > self.capacity:
            features = features[_randperm(m, generator, self.device)[: self.capacity]]
            m = self.capacity
        room = self.capacity - n
        if m <= room:
            self.entries = torch.cat([self.entries, features])
            return
        old = n
        self.entries = torch.cat([self.entries, features[:room]])
        replaced = _randperm(old, generator, self.device)[: m - room]
        self.entries[replaced] = features[room:]

    def sample(self, k: int, generator: torch.Generator) -> Tensor:
        """``k`` distinct random entries (all of them when the bank holds at most ``k``)."""
        if len(self) <= k:
            return self.entries
        return self.entries[_randperm(len(self), generator, self.device)[:k]]


def _randperm(n: int, generator: torch.Generator, device) -> Tensor:
    return torch.randperm(n, generator=generator).to(device)


class MambaState:
    """The banks of one stream: one per enhanced level (its name) and ``"instance"``."""

    def __init__(self, dims: Dict[str, int], capacity: int = 20_000, device=None, dtype: torch.dtype = torch.float32,
                 kind: str = "mamba"):
        self.dims, self.capacity, self.kind = dict(dims), int(capacity), str(kind)
        self.dtype = dtype
        self.banks = {name: FeatureBank(d, capacity, device, dtype) for name, d in self.dims.items()}

    @property
    def device(self) -> torch.device:
        return next(iter(self.banks.values())).device if self.banks else torch.device("cpu")

    def __len__(self) -> int:
        return sum(len(b) for b in self.banks.values())

    def __repr__(self) -> str:
        sizes = ", ".join(f"{k}={len(b)}" for k, b in self.banks.items())
        return f"MambaState(kind={self.kind!r}, capacity={self.capacity}, {sizes})"

    def reset(self) -> "MambaState":
        for bank in self.banks.values():
            bank.entries = bank.entries[:0]
        return self

    def to(self, device=None, dtype: Optional[torch.dtype] = None) -> "MambaState":
        out = MambaState(self.dims, self.capacity, device, dtype or self.dtype, self.kind)
        for name, bank in self.banks.items():
            out.banks[name].entries = bank.entries.to(device=device, dtype=dtype or self.dtype)
        return out

    def clone(self) -> "MambaState":
        out = self.to(self.device)
        for name, bank in self.banks.items():
            out.banks[name].entries = bank.entries.clone()
        return out

    def detach_(self) -> "MambaState":
        for bank in self.banks.values():
            bank.entries = bank.entries.detach()
        return self

    def nbytes(self) -> int:
        return int(sum(b.entries.numel() * b.entries.element_size() for b in self.banks.values()))

    def state_dict(self) -> dict:
        return {"version": _STATE_VERSION, "kind": self.kind, "capacity": self.capacity, "dims": dict(self.dims),
                "dtype": str(self.dtype).replace("torch.", ""),
                **{"bank." + k: b.entries.detach().cpu().clone() for k, b in self.banks.items()}}

    def load_state_dict(self, sd: dict) -> "MambaState":
        if sd.get("version") != _STATE_VERSION:
            raise ValueError(f"MAMBA state version {sd.get('version')!r}, expected {_STATE_VERSION}")
        if sd.get("kind") != self.kind:
            raise ValueError(f"a {sd.get('kind')!r} state cannot be loaded into a {self.kind!r} memory")
        if dict(sd.get("dims", {})) != self.dims:
            raise ValueError(f"MAMBA banks {sd.get('dims')} differ from this memory's {self.dims}")
        for name, bank in self.banks.items():
            entries = sd.get("bank." + name)
            if not torch.is_tensor(entries) or entries.dim() != 2 or entries.shape[1] != bank.dim:
                raise ValueError(f"MAMBA bank {name!r}: expected a (n, {bank.dim}) tensor")
            if entries.shape[0] > bank.capacity:
                raise ValueError(f"MAMBA bank {name!r} holds {entries.shape[0]} entries, above its capacity "
                                 f"{bank.capacity}")
            bank.entries = entries.to(device=bank.device, dtype=bank.entries.dtype)
        return self


class MemoryAttention(nn.Module):
    """``x + W_o(attention(W_q x, W_k m, m))``: ``heads``-head scaled dot-product attention of ``x`` (N, C) over
    memory entries ``m`` (M, C), values the raw entries, ``W_o`` a grouped 1 x 1 projection (one group per head,
    zero at initialisation)."""

    def __init__(self, dim: int, heads: int = 16):
        super().__init__()
        if dim % heads:
            raise ValueError(f"MAMBA attention: {dim} channels do not split into {heads} heads")
        self.dim, self.heads = int(dim), int(heads)
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.out = nn.Conv1d(dim, dim, kernel_size=1, groups=heads)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor, memory: Tensor) -> Tensor:
        if memory.shape[0] == 0 or x.shape[0] == 0:
            return x
        n, m, h = x.shape[0], memory.shape[0], self.heads
        memory = memory.to(x.dtype)
        q = self.query(x).view(n, h, -1).transpose(0, 1)  # (h, N, d)
        k = self.key(memory).view(m, h, -1).transpose(0, 1)  # (h, M, d)
        v = memory.view(m, h, -1).transpose(0, 1)  # the raw entries
        a = F.scaled_dot_product_attention(q, k, v)  # softmax(q k^T / sqrt(d)) v, (h, N, d)
        a = a.transpose(0, 1).reshape(n, self.dim)
        return x + self.out(a.t()[None])[0].t()


class MambaMemory(nn.Module):
    """MAMBA's banks and enhancement for one detector (see the module's documentation).

    Args:
        pixel_dims: channels of each enhanced level, by name (e.g. ``{"p3": 256, ...}``).
        instance_dim: channels of the box head's output; 0 = the pixel-only variant.
        instance_stages: box stages enhanced (a cascade's stages; 1 for a single box head).
    """

    def __init__(self, pixel_dims: Dict[str, int], instance_dim: int = 0, instance_stages: int = 1, heads: int = 16,
                 capacity: int = 20_000, read_keys: int = 2_000, pixels_per_box: int = 100, write_score: float = 0.2,
                 top_proposals: int = 75, seed: int = 0):
        super().__init__()
        if not pixel_dims:
            raise ValueError("MAMBA needs at least one enhanced level")
        self.kind = "mamba" if instance_dim > 0 else "mamba_pixel"
        self.pixel_dims = dict(pixel_dims)
        self.instance_dim = int(instance_dim)
        self.capacity, self.read_keys = int(capacity), int(read_keys)
        self.pixels_per_box, self.write_score, self.top_proposals = int(pixels_per_box), float(write_score), int(
            top_proposals)
        self.pixel_attention = nn.ModuleDict({name: MemoryAttention(d, heads) for name, d in self.pixel_dims.items()})
        self.instance_attention = nn.ModuleList(
            [MemoryAttention(self.instance_dim, heads) for _ in range(instance_stages if instance_dim > 0 else 0)])
        self.generator = torch.Generator()
        self.manual_seed(seed)

    def manual_seed(self, seed: int) -> "MambaMemory":
        self.generator.manual_seed(int(seed))
        return self

    def extra_repr(self) -> str:
        return (f"kind={self.kind!r}, capacity={self.capacity}, read_keys={self.read_keys}, "
                f"pixels_per_box={self.pixels_per_box}, write_score={self.write_score}, "
                f"top_proposals={self.top_proposals}")

    def init_state(self, device=None, dtype: torch.dtype = torch.float32) -> MambaState:
        dims = dict(self.pixel_dims)
        if self.instance_dim > 0:
            dims["instance"] = self.instance_dim
        return MambaState(dims, self.capacity, device, dtype, self.kind)

    def decay(self, state, factor: float):
        if factor != 1:
            raise ValueError("MODEL.MEMORY.DECAY scales the object memories' M and V; MAMBA's banks have neither")
        return state

    # ------------------------------------------------------------------------------------------- enhance
    def enhance_pixels(self, state: MambaState, name: str, features: Tensor) -> Tensor:
        """``features`` (C, h, w) of one image at level ``name``, enhanced by attention over its bank."""
        c, h, w = features.shape
        memory = state.banks[name].sample(self.read_keys, self.generator)
        x = features.reshape(c, h * w).t()
        return self.pixel_attention[name](x, memory).t().reshape(c, h, w)

    def enhance_instances(self, state: MambaState, stage: int, features: Tensor) -> Tensor:
        """Box-head features (R, D) of one image's proposals at box stage ``stage``, enhanced over the instance
        bank."""
        if self.instance_dim == 0:
            return features
        memory = state.banks["instance"].sample(self.read_keys, self.generator)
        return self.instance_attention[stage](features, memory)

    # ------------------------------------------------------------------------------------------- write
    @torch.no_grad()
    def box_pixels(self, boxes: Tensor, stride: int, size: Sequence[int]) -> tuple:
        """For XYXY image ``boxes`` (N, 4), the feature pixels written at a level of ``stride`` and ``size`` (h, w):
        (box index (Q,), flat pixel index (Q,)), distinct within a box. A feature pixel (v', u') is inside a box when
        [s u', s (u' + 1)) x [s v', s (v' + 1)) meets it (the box clipped to the map; every box has at least one
        pixel). A box of at most ``pixels_per_box`` pixels gives all of them; a larger one ``pixels_per_box`` draws
        (uniform, with replacement), repeats dropped: up to ``pixels_per_box`` distinct random pixels."""
        h, w = int(size[0]), int(size[1])
        dev = boxes.device
        n, k = int(boxes.shape[0]), self.pixels_per_box
        if n == 0:
            empty = torch.zeros(0, dtype=torch.int64, device=dev)
            return empty, empty
        b = boxes.detach().to(torch.float32)
        u0 = torch.floor(b[:, 0] / stride).clamp(0, w - 1).to(torch.int64)
        v0 = torch.floor(b[:, 1] / stride).clamp(0, h - 1).to(torch.int64)
        u1 = torch.maximum(torch.ceil(b[:, 2] / stride).clamp(max=w).to(torch.int64), u0 + 1)  # exclusive
        v1 = torch.maximum(torch.ceil(b[:, 3] / stride).clamp(max=h).to(torch.int64), v0 + 1)
        cols, rows = u1 - u0, v1 - v0
        area = cols * rows
        r = torch.rand(n, k, generator=self.generator).to(dev)
        drawn = torch.minimum((r * area[:, None]).to(torch.int64), (area - 1)[:, None])  # a random pixel of the box
        q = torch.arange(k, device=dev)[None, :].expand(n, -1)
        local = torch.where((area <= k)[:, None], q, drawn)  # small boxes: every pixel, in order
        keep = (local < area[:, None]).reshape(-1)
        u = u0[:, None] + local % cols[:, None]
        v = v0[:, None] + torch.div(local, cols[:, None], rounding_mode="floor")
        box = torch.arange(n, device=dev)[:, None].expand(-1, k).reshape(-1)[keep]
        pixel = (v * w + u).reshape(-1)[keep]
        unique = torch.unique(box * (h * w) + pixel)
        return torch.div(unique, h * w, rounding_mode="floor"), unique % (h * w)

    @torch.no_grad()
    def write_pixels(self, state: MambaState, name: str, features: Tensor, stride: int, boxes: Tensor,
                     scores: Tensor) -> None:
        """Append to bank ``name`` the pixels of ``features`` (C, h, w) inside each box (image coordinates) of a
        detection scoring at least ``write_score``."""
        keep = scores >= self.write_score
        box, pixel = self.box_pixels(boxes[keep], stride, features.shape[-2:])
        state.banks[name].append(features.reshape(features.shape[0], -1).t().index_select(0, pixel), self.generator)

    @torch.no_grad()
    def write_instances(self, state: MambaState, features: Tensor, scores: Tensor) -> None:
        """Append the box-head features (R, D) of the ``top_proposals`` highest-scoring proposals."""
        if self.instance_dim == 0 or features.shape[0] == 0:
            return
        top = torch.topk(scores, min(self.top_proposals, features.shape[0])).indices
        state.banks["instance"].append(features.index_select(0, top), self.generator)
