"""Config keys of the embodied data pipeline, added by :func:`detic_memory.add_detic_memory_config` (through
``add_data_keys``; keys that exist are kept).

``INPUT.DATASET_MAPPER_NAME``  mapper from ``detic_memory.data.mapper.MAPPER_REGISTRY``
                               ("EmbodiedDatasetMapper", or Detectron2's "DatasetMapper")
``DATALOADER.EPISODES_PER_BATCH``  whole episodes per training iteration, all workers together (paper: 2)
``DATALOADER.FRAMES_PER_EPISODE``  frames of each episode in a batch, in order (paper: 20)
``DATALOADER.EPISODE_CLIP``    "random" or "start": which window of a longer episode a batch takes
``TEST.MEMORY_PROTOCOL``       "scene" (memory persists over a scene's episodes, the paper's default),
                               "episode" (reset every episode), "scene_x2" (two passes: 100 episodes)
``TEST.AP50_STAGES``           episode ranges [first, last] (1-based, inclusive) of the per-stage AP50 of
                               long-term runs (default 1-10, 11-25, 26-50, 51-100)
"""
from ..evaluation.embodied_ap50 import DEFAULT_STAGES

__all__ = ["add_data_keys", "MEMORY_PROTOCOLS"]

MEMORY_PROTOCOLS = ("scene", "episode", "scene_x2")


def add_data_keys(cfg):
    i, d, t = cfg.INPUT, cfg.DATALOADER, cfg.TEST
    defaults = [
        (i, "DATASET_MAPPER_NAME", "EmbodiedDatasetMapper"),
        (d, "EPISODES_PER_BATCH", 2),
        (d, "FRAMES_PER_EPISODE", 20),
        (d, "EPISODE_CLIP", "random"),
        (t, "MEMORY_PROTOCOL", "scene"),
        (t, "AP50_STAGES", [list(stage) for stage in DEFAULT_STAGES]),
    ]
    for node, key, value in defaults:
        if key not in node:
            setattr(node, key, value)
    return cfg

