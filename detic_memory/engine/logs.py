"""Log records of a long run to a file, so that the terminal shows only progress bars and results."""
import logging
import os

__all__ = ["log_to_file"]

LOGGERS = ("detectron2", "d2", "fvcore", "detic_memory", "centernet")


def log_to_file(path: str) -> None:
    """Detectron2's, fvcore's, CenterNet2's and our log records (INFO and up) go to ``path`` only."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("[%(asctime)s %(name)s %(levelname)s] %(message)s"))
    for name in LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(logging.INFO)
        logger.propagate = False
