"""Config keys of the embodied data pipeline (``add_embodied_data_config(cfg)``; no-op for keys that exist).

``INPUT.DATASET_MAPPER_NAME``  mapper from ``detic_memory.data.mapper.MAPPER_REGISTRY``
                               ("EmbodiedDatasetMapper", or Detectron2's "DatasetMapper")
``INPUT.DEPTH_NOISE``          sigma (metres) of Gaussian noise added to every valid depth pixel
``INPUT.POSE_NOISE_POSITION``  sigma (metres) of Gaussian noise on the camera's ground-plane position
``INPUT.POSE_NOISE_HEADING``   sigma (radians) of Gaussian noise on the camera's heading (about the up axis)
``INPUT.GEOMETRY_NOISE_FACTOR`` when > 0, replaces the three sigmas above by factor x the paper's base noise
                               (0.1 m depth, 0.1 m position, 0.01 rad heading; Section V, robustness study)
``INPUT.NOISE_SEED``           noise at test time is a function of (seed, image id): repeatable
``DATALOADER.EPISODES_PER_BATCH``  whole episodes per training iteration, all workers together (paper: 2)
``DATALOADER.FRAMES_PER_EPISODE``  frames of each episode in a batch, in order (paper: 20)
``DATALOADER.EPISODE_CLIP``    "random" or "start": which window of a longer episode a batch takes
``TEST.MEMORY_PROTOCOL``       "scene" (memory persists over a scene's episodes, the paper's default),
                               "episode" (reset every episode), "scene_x2" (two passes: 100 episodes)
``TEST.AP50_STAGES``           episode ranges [first, last] (1-based, inclusive) of the per-stage AP50 of
                               long-term runs (default 1-10, 11-25, 26-50, 51-100)
"""
__all__ = ["add_embodied_data_config", "PAPER_NOISE", "effective_noise", "MEMORY_PROTOCOLS"]

PAPER_NOISE = {"depth": 0.1, "position": 0.1, "heading": 0.01}
MEMORY_PROTOCOLS = ("scene", "episode", "scene_x2")


def add_embodied_data_config(cfg):
    i, d, t = cfg.INPUT, cfg.DATALOADER, cfg.TEST
    defaults = [
        (i, "DATASET_MAPPER_NAME", "EmbodiedDatasetMapper"),
        (i, "DEPTH_NOISE", 0.0),
        (i, "POSE_NOISE_POSITION", 0.0),
        (i, "POSE_NOISE_HEADING", 0.0),
        (i, "GEOMETRY_NOISE_FACTOR", 0.0),
        (i, "NOISE_SEED", 0),
        (d, "EPISODES_PER_BATCH", 2),
        (d, "FRAMES_PER_EPISODE", 20),
        (d, "EPISODE_CLIP", "random"),
        (t, "MEMORY_PROTOCOL", "scene"),
        (t, "AP50_STAGES", [[1, 10], [11, 25], [26, 50], [51, 100]]),
    ]
    for node, key, value in defaults:
        if key not in node:
            setattr(node, key, value)
    return cfg


def effective_noise(cfg):
    """(depth sigma, position sigma, heading sigma) the config asks for."""
    f = float(cfg.INPUT.GEOMETRY_NOISE_FACTOR)
    if f > 0:
        return f * PAPER_NOISE["depth"], f * PAPER_NOISE["position"], f * PAPER_NOISE["heading"]
    return float(cfg.INPUT.DEPTH_NOISE), float(cfg.INPUT.POSE_NOISE_POSITION), float(cfg.INPUT.POSE_NOISE_HEADING)
