"""Data loaders for embodied training and testing (whole episodes in order; scenes walked in order)."""
from typing import Dict, List, Optional, Sequence

import torch
from detectron2.data import DatasetCatalog, get_detection_dataset_dicts
from detectron2.data.build import trivial_batch_collator, worker_init_reset_seed

from .mapper import build_dataset_mapper
from .samplers import EpisodeBatchSampler, dist_info, shard_scenes, stream_plan

__all__ = ["MappedList", "build_embodied_train_loader", "build_embodied_test_loader", "stream_dataset"]


class MappedList(torch.utils.data.Dataset):
    """``mapper(items[i])``; unlike Detectron2's MapDataset it never substitutes another sample on failure,
    so episode order is kept."""

    def __init__(self, items: Sequence[Dict], mapper):
        self.items, self.mapper = items, mapper

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return self.mapper(self.items[i])


def build_embodied_train_loader(cfg, mapper=None, dataset: Optional[List[Dict]] = None, seed: Optional[int] = None):
    """Infinite loader of batches of ``cfg.DATALOADER.EPISODES_PER_BATCH`` whole episodes (all workers
    together) of ``cfg.DATALOADER.FRAMES_PER_EPISODE`` frames each, in frame order; a batch is a list of
    mapped dicts.  Frames without annotations are kept (an episode must stay whole)."""
    if dataset is None:
        dataset = get_detection_dataset_dicts(cfg.DATASETS.TRAIN, filter_empty=False)
    mapper = mapper if mapper is not None else build_dataset_mapper(cfg, True)
    world, rank = dist_info()
    episodes = int(cfg.DATALOADER.EPISODES_PER_BATCH)
    if episodes % world:
        raise ValueError(f"DATALOADER.EPISODES_PER_BATCH ({episodes}) must be divisible by the number of workers "
                         f"({world})")
    sampler = EpisodeBatchSampler(dataset, episodes // world, int(cfg.DATALOADER.FRAMES_PER_EPISODE), True, seed,
                                  world, rank, cfg.DATALOADER.EPISODE_CLIP)
    return torch.utils.data.DataLoader(MappedList(dataset, mapper), batch_sampler=sampler,
                                       num_workers=cfg.DATALOADER.NUM_WORKERS, collate_fn=trivial_batch_collator,
                                       worker_init_fn=worker_init_reset_seed)


def stream_dataset(dataset_dicts: Sequence[Dict], protocol: str = "scene", num_replicas: Optional[int] = None,
                   rank: Optional[int] = None) -> List[Dict]:
    """The dicts of this worker's test walk, in order, each with ``pass_index``, ``memory_reset`` and
    ``stream_step`` added (shallow copies; a frame appears twice under ``scene_x2``)."""
    world, rank = dist_info(num_replicas, rank)
    plan = stream_plan(dataset_dicts, protocol)
    sizes: Dict[str, int] = {}
    for s in plan:
        sizes[s.scene_id] = sizes.get(s.scene_id, 0) + 1
    mine = set(shard_scenes(dict(sizes), world, rank)) if sizes else set()
    return [dict(dataset_dicts[s.index], pass_index=s.pass_index, memory_reset=s.memory_reset,
                 stream_step=s.stream_step) for s in plan if s.scene_id in mine]


class _InOrder(torch.utils.data.Sampler):
    def __init__(self, n):
        self.n = n

    def __iter__(self):
        return iter(range(self.n))

    def __len__(self):
        return self.n


def build_embodied_test_loader(cfg, dataset_name, mapper=None, protocol: Optional[str] = None):
    """Loader (batch size 1) of this worker's whole scenes, episodes and frames in order, under
    ``protocol`` (default ``cfg.TEST.MEMORY_PROTOCOL``)."""
    names = [dataset_name] if isinstance(dataset_name, str) else list(dataset_name)
    dicts = [d for n in names for d in DatasetCatalog.get(n)]
    protocol = protocol or cfg.TEST.MEMORY_PROTOCOL
    items = stream_dataset(dicts, protocol)
    mapper = mapper if mapper is not None else build_dataset_mapper(cfg, False)
    batch = torch.utils.data.BatchSampler(_InOrder(len(items)), 1, drop_last=False)
    return torch.utils.data.DataLoader(MappedList(items, mapper), batch_sampler=batch,
                                       num_workers=cfg.DATALOADER.NUM_WORKERS, collate_fn=trivial_batch_collator)
