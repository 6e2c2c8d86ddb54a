"""The robot's runtime: what runs a trained model on a robot's frames, apart from training.

* :class:`EmbodiedPredictor` (:mod:`.predictor`) -- one frame (or a batch) at a time, memory kept per stream;
* :func:`run_stream` (:mod:`.stream_runner`) -- a recorded stream through the predictor, with its outputs, autosaves
  and exact resume (:mod:`.run_checkpoint`) and its video (:mod:`.video`).
"""
from .predictor import BasePredictor, EmbodiedPredictor
from .run_checkpoint import RunStopped, checkpoint_folder, read_checkpoint
from .stream_runner import ON_BAD_FRAME, run_stream
from .video import VideoWriter

__all__ = ["EmbodiedPredictor", "BasePredictor", "run_stream", "ON_BAD_FRAME", "RunStopped", "checkpoint_folder",
           "read_checkpoint", "VideoWriter"]
