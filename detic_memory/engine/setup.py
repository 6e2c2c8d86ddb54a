"""The config of a run: Detectron2's defaults, the plugin's keys, a config file and ``KEY VALUE`` overrides."""
import logging
from typing import Callable, Sequence

import torch
from detectron2.config import CfgNode, get_cfg
from detectron2.engine import default_setup

from ..config import add_detic_memory_config

__all__ = ["new_config", "load_config", "setup"]


def _add_detic_keys(cfg):
    """Detic's (and CenterNet2's) config keys, when Detic is installed; False otherwise."""
    try:
        from centernet.config import add_centernet_config
        from detic.config import add_detic_config
    except ImportError:
        return False
    if "CENTERNET" not in cfg.MODEL:
        add_centernet_config(cfg)
    add_detic_config(cfg)
    return True


def _unknown_keys(cfg, data: dict, prefix: str = ""):
    """Dotted keys of the YAML mapping ``data`` that ``cfg`` does not have."""
    unknown = []
    for key, value in data.items():
        if key == "_BASE_":
            continue
        if key not in cfg:
            unknown.append(prefix + key)
        elif isinstance(value, dict) and isinstance(cfg[key], CfgNode):
            unknown += _unknown_keys(cfg[key], value, prefix + key + ".")
    return unknown


def new_config(config_file: str = "", add_keys: Sequence[Callable] = ()):
    """Detectron2's defaults and the plugin's keys (:func:`add_detic_memory_config`), then each ``add_keys``
    function's (another package's ``add_*_config``), for ``config_file``.

    A Detic config (one that uses keys Detic adds, e.g. ``MODEL.TIMM`` or ``WITH_IMAGE_LABELS``) gets Detic's keys and
    defaults first, as Detic's own ``train_net.py`` gives them, when Detic is installed; other configs keep the
    plugin's defaults whether Detic is installed or not."""
    cfg = get_cfg()
    if config_file:
        probe = get_cfg()
        add_detic_memory_config(probe)
        for add in add_keys:
            add(probe)
        if _unknown_keys(probe, CfgNode.load_yaml_with_base(config_file, allow_unsafe=True)):
            _add_detic_keys(cfg)  # without Detic the merge below names the unknown key
    add_detic_memory_config(cfg)
    for add in add_keys:
        add(cfg)
    return cfg


def load_config(config_file: str = "", opts: Sequence[str] = (), freeze: bool = True,
                add_keys: Sequence[Callable] = ()):
    """:func:`new_config` (with ``add_keys``) + ``config_file`` + ``opts`` (a flat KEY VALUE list).

    A CUDA device on a machine without CUDA falls back to the CPU (with a warning), so every config runs
    anywhere."""
    cfg = new_config(config_file, add_keys)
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
    (logger, environment, config.yaml saved under OUTPUT_DIR, seeds); the plugin's own log goes to the console and
    to OUTPUT_DIR/log.txt beside Detectron2's."""
    from detectron2.utils import comm
    from detectron2.utils.logger import setup_logger

    cfg = load_config(args.config_file, args.opts)
    default_setup(cfg, args)
    setup_logger(cfg.OUTPUT_DIR, distributed_rank=comm.get_rank(), name="detic_memory")
    return cfg
