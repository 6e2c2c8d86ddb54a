"""The config of a run: Detectron2's defaults, the plugin's keys, a config file and ``KEY VALUE`` overrides."""
import logging
from typing import Sequence

import torch
from detectron2.config import get_cfg
from detectron2.engine import default_setup

from ..config import add_detic_memory_config

__all__ = ["load_config", "setup"]


def load_config(config_file: str = "", opts: Sequence[str] = (), freeze: bool = True):
    """``get_cfg()`` + :func:`add_detic_memory_config` + ``config_file`` + ``opts`` (a flat KEY VALUE list).

    A CUDA device on a machine without CUDA falls back to the CPU (with a warning), so every config runs
    anywhere."""
    cfg = get_cfg()
    add_detic_memory_config(cfg)
    if config_file:
        cfg.merge_from_file(config_file)
    cfg.merge_from_list(list(opts))
    if str(cfg.MODEL.DEVICE).startswith("cuda") and not torch.cuda.is_available():
        logging.getLogger(__name__).warning("MODEL.DEVICE=%s but CUDA is not available: running on cpu",
                                            cfg.MODEL.DEVICE)
        cfg.MODEL.DEVICE = "cpu"
    if freeze:
        cfg.freeze()
    return cfg


def setup(args):
    """The config of ``args`` (``--config-file`` and trailing opts), with Detectron2's ``default_setup``
    (logger, environment, config.yaml saved under OUTPUT_DIR, seeds)."""
    cfg = load_config(args.config_file, args.opts)
    default_setup(cfg, args)
    return cfg
