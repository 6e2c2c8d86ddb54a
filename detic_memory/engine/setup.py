"""Detectron2's ``default_setup`` for a training run of the config of ``args``."""

from detectron2.engine import default_setup

from ..config import load_config

__all__ = ["setup"]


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
