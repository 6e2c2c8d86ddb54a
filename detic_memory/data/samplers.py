"""Episode-ordered sampling: training batches of whole episodes, test walks of scenes' episodes in order.

Training: :class:`EpisodeBatchSampler` yields lists of dataset indices, each list ``episodes_per_batch``
episodes x ``frames_per_episode`` consecutive frames in frame order (the paper: 2 x 20); an infinite stream,
like Detectron2's ``TrainingSampler``.  :class:`EpisodeTrainingSampler` yields the same indices one by one,
for Detectron2's ``build_detection_train_loader(..., sampler=..., aspect_ratio_grouping=False,
total_batch_size=episodes x frames x world size)``.

Test: :class:`SceneStreamSampler` walks each scene's episodes in order, frames in order, under a memory
protocol: ``episode`` (memory reset every episode), ``scene`` (memory persists across a scene's episodes) or
``scene_x2`` (each scene walked twice, e.g. 100 episodes).  :func:`stream_plan` also says, per step, the pass
and whether memory starts afresh there.

Distributed: every worker (rank) gets whole scenes, never part of one (:func:`shard_scenes`).
"""
import logging
from collections import OrderedDict
from dataclasses import dataclass
from typing import Dict, Iterator, List, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import Sampler

from ..config import MEMORY_PROTOCOLS
from .register import episode_sort_key

__all__ = [
    "group_episodes", "shard_scenes", "dist_info", "EpisodeBatchSampler", "EpisodeTrainingSampler", "StreamStep",
    "stream_plan", "SceneStreamSampler",
]

logger = logging.getLogger(__name__)


def group_episodes(dataset_dicts: Sequence[Dict]) -> "OrderedDict[str, OrderedDict[object, List[int]]]":
    """scene id -> episode id -> dataset indices sorted by frame_index (scenes by id, episodes numerically)."""
    tmp: Dict[str, Dict[object, List]] = {}
    for i, d in enumerate(dataset_dicts):
        tmp.setdefault(str(d["scene_id"]), {}).setdefault(d["episode_id"], []).append((d["frame_index"], i))
    out: "OrderedDict[str, OrderedDict]" = OrderedDict()
    for sid in sorted(tmp):
        eps = tmp[sid]
        out[sid] = OrderedDict((e, [i for _, i in sorted(eps[e])]) for e in sorted(eps, key=episode_sort_key))
    return out


def dist_info(num_replicas: Optional[int] = None, rank: Optional[int] = None):
    if num_replicas is None or rank is None:
        try:
            from detectron2.utils import comm

            world, r = comm.get_world_size(), comm.get_rank()
        except ImportError:  # pragma: no cover
            ok = torch.distributed.is_available() and torch.distributed.is_initialized()
            world, r = (torch.distributed.get_world_size(), torch.distributed.get_rank()) if ok else (1, 0)
        num_replicas = world if num_replicas is None else num_replicas
        rank = r if rank is None else rank
    if not 0 <= rank < num_replicas:
        raise ValueError(f"rank {rank} outside [0, {num_replicas})")
    return num_replicas, rank


def shard_scenes(scene_sizes: "OrderedDict[str, int]", num_replicas: int, rank: int) -> List[str]:
    """Scenes of worker ``rank``: whole scenes, balanced by frame count (largest first, to the least loaded
    worker; deterministic).  Raises if there are fewer scenes than workers."""
    if len(scene_sizes) < num_replicas:
        raise ValueError(f"{len(scene_sizes)} scenes cannot be shared by {num_replicas} workers without splitting "
                         "a scene; use fewer workers or more scenes")
    load = [0] * num_replicas
    owner = {}
    for sid in sorted(scene_sizes, key=lambda s: (-scene_sizes[s], s)):
        r = min(range(num_replicas), key=lambda k: (load[k], k))
        owner[sid] = r
        load[r] += scene_sizes[sid]
    return [s for s in scene_sizes if owner[s] == rank]


class EpisodeBatchSampler(Sampler):
    """Infinite stream of batches, each ``episodes_per_batch`` whole episodes in frame order.

    Args:
        dataset_dicts: the dataset (needs ``scene_id``, ``episode_id``, ``frame_index``).
        episodes_per_batch: episodes per batch of this worker.
        frames_per_episode: frames taken from each episode, consecutive and in order.  Episodes with more frames
            give a window (``clip`` "random" or "start"); episodes with fewer frames are left out (a warning).
        shuffle: random episode order (each pass over all episodes is a new permutation).
        seed: of the shuffle and of the windows.
        num_replicas / rank: distributed workers (default: from Detectron2's comm); each gets whole scenes.
    """

    def __init__(self, dataset_dicts: Sequence[Dict], episodes_per_batch: int = 2, frames_per_episode: int = 20,
                 shuffle: bool = True, seed: Optional[int] = None, num_replicas: Optional[int] = None,
                 rank: Optional[int] = None, clip: str = "random"):
        if episodes_per_batch < 1 or frames_per_episode < 1:
            raise ValueError("episodes_per_batch and frames_per_episode must be >= 1")
        if clip not in ("random", "start"):
            raise ValueError("clip must be 'random' or 'start'")
        self.num_replicas, self.rank = dist_info(num_replicas, rank)
        groups = group_episodes(dataset_dicts)
        mine = shard_scenes(OrderedDict((s, sum(len(v) for v in e.values())) for s, e in groups.items()),
                            self.num_replicas, self.rank)
        self.episodes: List[List[int]] = []
        short = 0
        for sid in mine:
            for frames in groups[sid].values():
                if len(frames) >= frames_per_episode:
                    self.episodes.append(frames)
                else:
                    short += 1
        if short:
            logger.warning("EpisodeBatchSampler: %d episodes have fewer than %d frames and are not used", short,
                           frames_per_episode)
        if not self.episodes:
            raise ValueError(f"no episode has {frames_per_episode} frames (DATALOADER.FRAMES_PER_EPISODE)")
        self.episodes_per_batch, self.frames_per_episode = episodes_per_batch, frames_per_episode
        self.shuffle, self.clip = shuffle, clip
        if seed is None:
            try:
                from detectron2.utils import comm

                seed = comm.shared_random_seed()
            except ImportError:  # pragma: no cover
                seed = 0
        self.seed = int(seed)

    @property
    def batch_size(self) -> int:
        return self.episodes_per_batch * self.frames_per_episode

    def skip_batches(self, count: int) -> None:
        """The next iteration over this sampler starts at its batch ``count`` (0-based): the batches before it are
        drawn and dropped, so the stream goes on exactly where a run that took them left it."""
        if count < 0:
            raise ValueError(f"skip_batches: count must be >= 0, got {count}")
        self._skip = int(count)

    def __iter__(self) -> Iterator[List[int]]:
        rng = np.random.default_rng([self.seed, self.rank])
        F = self.frames_per_episode
        order: List[int] = []
        skip, self._skip = getattr(self, "_skip", 0), 0
        while True:
            batch = []
            for _ in range(self.episodes_per_batch):
                if not order:
                    order = list(rng.permutation(len(self.episodes)) if self.shuffle else range(len(self.episodes)))
                ep = self.episodes[order.pop(0)]
                start = int(rng.integers(0, len(ep) - F + 1)) if self.clip == "random" else 0
                batch.extend(ep[start:start + F])
            if skip:
                skip -= 1
                continue
            yield batch


class EpisodeTrainingSampler(Sampler):
    """The indices of :class:`EpisodeBatchSampler`'s batches, one by one (same arguments)."""

    def __init__(self, *args, **kwargs):
        self.batches = EpisodeBatchSampler(*args, **kwargs)

    @property
    def batch_size(self) -> int:
        return self.batches.batch_size

    def __iter__(self) -> Iterator[int]:
        for b in self.batches:
            yield from b


@dataclass(frozen=True)
class StreamStep:
    index: int  # dataset index
    scene_id: str
    episode_id: object
    frame_index: int
    pass_index: int  # 0, or 1 in the second pass of scene_x2
    memory_reset: bool  # memory starts empty at this frame
    stream_step: int  # position of the episode in its memory's lifetime (0, 1, ... ; 50..99 in pass 2)


def stream_plan(dataset_dicts: Sequence[Dict], protocol: str = "scene") -> List[StreamStep]:
    """The test walk: every scene's episodes in order, each episode's frames in order."""
    if protocol not in MEMORY_PROTOCOLS:
        raise ValueError(f"TEST.MEMORY_PROTOCOL must be one of {MEMORY_PROTOCOLS}, got {protocol!r}")
    plan = []
    for sid, eps in group_episodes(dataset_dicts).items():
        passes = 2 if protocol == "scene_x2" else 1
        step = 0
        for p in range(passes):
            for e_i, (eid, frames) in enumerate(eps.items()):
                for f_i, idx in enumerate(frames):
                    reset = f_i == 0 and (protocol == "episode" or (p == 0 and e_i == 0))
                    plan.append(StreamStep(idx, sid, eid, dataset_dicts[idx]["frame_index"], p, reset,
                                           0 if protocol == "episode" else step))
                step += 1
    return plan


class SceneStreamSampler(Sampler):
    """Finite, ordered sampler of the test walk (:func:`stream_plan`) of this worker's whole scenes."""

    def __init__(self, dataset_dicts: Sequence[Dict], protocol: str = "scene", num_replicas: Optional[int] = None,
                 rank: Optional[int] = None):
        self.num_replicas, self.rank = dist_info(num_replicas, rank)
        plan = stream_plan(dataset_dicts, protocol)
        sizes: "OrderedDict[str, int]" = OrderedDict()
        for s in plan:
            sizes[s.scene_id] = sizes.get(s.scene_id, 0) + 1
        mine = set(shard_scenes(sizes, self.num_replicas, self.rank)) if sizes else set()
        self.plan = [s for s in plan if s.scene_id in mine]

    def __iter__(self) -> Iterator[int]:
        return iter([s.index for s in self.plan])

    def __len__(self) -> int:
        return len(self.plan)
