"""``EmbodiedPredictor``: Detectron2's ``DefaultPredictor`` for a robot's stream of RGB-D frames.

    predictor = EmbodiedPredictor(cfg)              # cfg.MODEL.MEMORY.ENABLED True, cfg.MODEL.WEIGHTS
    for rgb, depth, K, pose in robot_stream():
        instances = predictor(rgb, depth, K, pose, stream_id="kitchen")
    predictor.save_memory("kitchen.pth")            # the memory of the place, for the next visit
    predictor.load_memory("kitchen.pth")
    predictor.set_vocabulary(["mug", "laptop"], clip_weights="ViT-B-32.pt")   # detect other classes from now on

    outputs = predictor.batch([dict(rgb=rgb, depth=depth, intrinsics=K, pose=pose, stream_id=name)
                               for name, (rgb, depth, K, pose) in cameras.items()])   # one forward pass

A predictor may be called from several threads (a ROS node's callbacks): its calls (``batch`` included) are serialised
by a lock, one call at a time through the model, and each stream's memory is what the same calls made one after
another give.

``TEST.AMP.ENABLED True`` runs the detector under ``torch.autocast`` (``TEST.AMP.DTYPE``; the memories read and write
in float32, see :mod:`detic_memory.modeling.precision`); the returned detections are float32.

Each call resizes the frame as ``cfg.INPUT`` says (depth with nearest-neighbour sampling, the
intrinsics rescaled to match), reads and writes the stream's memory, and returns the detections in the
input frame's resolution, with ``pred_embeddings``.
"""
import contextlib
import functools
import os
import threading
from typing import Optional

import numpy as np
import torch
from detectron2.checkpoint import DetectionCheckpointer
from detectron2.data import transforms as T
from detectron2.structures import Boxes, Instances

from ..config import use_available_device
from ..data.transforms import transform_depth, transform_intrinsics
from ..geometry import metric_depth
from ..modeling import build_model, memory_enabled
from ..modeling.precision import autocast_dtype, inference_autocast
from ..vocabulary import DETIC_PROMPT, Vocabulary, encode_vocabulary, set_model_vocabulary, vocabulary_from_file

__all__ = ["EmbodiedPredictor", "BasePredictor", "DEMO_CONFIG", "DEMO_WEIGHTS", "construction_seed"]


def _serialised(method):
    """Run ``method`` holding the predictor's lock: the model keeps per-call state (the scored box features, the
    memory states it reads and writes), so one call at a time goes through it."""

    @functools.wraps(method)
    def locked(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)

    return locked


class _VocabularyMixin:
    """``set_vocabulary`` and ``class_names`` of both predictors."""

    vocabulary: Optional[Vocabulary] = None

    @property
    def class_names(self) -> Optional[list]:
        """The names of the run-time vocabulary (None: the config's classes, unnamed here)."""
        return None if self.vocabulary is None else list(self.vocabulary.names)

    @_serialised
    def set_vocabulary(self, names=None, embeddings=None, clip_weights: Optional[str] = None,
                       prompt: str = DETIC_PROMPT, cache_dir: Optional[str] = None) -> Vocabulary:
        """Detect ``names`` from the next frame on; returns the :class:`~detic_memory.vocabulary.Vocabulary`.

        ``names``: class names (a list) or a :class:`Vocabulary`. Their text embeddings: ``embeddings`` (C x D, an
        array or a ``.npy`` path) when given, else CLIP's text encoder from ``clip_weights`` (default
        ``$DETIC_MEMORY_CLIP_WEIGHTS``) applied to ``prompt`` (Detic's ``"a {}"``), cached on disk in ``cache_dir``.
        The memories are kept: what they hold is read over the new vocabulary."""
        if isinstance(names, Vocabulary):
            vocabulary = names
        elif names is None:
            raise ValueError("set_vocabulary needs the class names")
        elif isinstance(embeddings, str):
            vocabulary = vocabulary_from_file(list(names), embeddings)
        elif embeddings is not None:
            vocabulary = Vocabulary(list(names), torch.as_tensor(np.asarray(embeddings, dtype=np.float32)),
                                    source="embeddings")
        else:
            vocabulary = encode_vocabulary(list(names), clip_weights, prompt, cache_dir,
                                           device=self.cfg.MODEL.DEVICE)
        set_model_vocabulary(self.model, vocabulary.embeddings)
        self.vocabulary = vocabulary
        frozen = self.cfg.is_frozen()
        self.cfg.defrost()
        self.cfg.MODEL.ROI_HEADS.NUM_CLASSES = len(vocabulary)
        if frozen:
            self.cfg.freeze()
        return vocabulary


# What `make demo` trains (embodied_bench/demo.py), relative to the repository: the detector with implicit object
# memory, its config as trained and its weights.
DEMO_CONFIG = "output/demo/implicit_object/config.yaml"
DEMO_WEIGHTS = "output/demo/implicit_object/model_final.pth"


def construction_seed(cfg) -> int:
    """The seed a predictor's model is initialised from: ``SEED``, or 0 where it is negative (Detectron2's default,
    -1). With ``MODEL.WEIGHTS ""`` the model is this initialisation, the same in every process; with weights, the
    parameters the checkpoint lacks are (e.g. a base checkpoint's missing W_m)."""
    return int(cfg.SEED) if int(cfg.SEED) >= 0 else 0


def check_weights_file(cfg) -> None:
    """``MODEL.WEIGHTS`` names a file that exists (or a URL, or nothing): else a ``FileNotFoundError`` that says
    what to do."""
    weights = cfg.MODEL.WEIGHTS
    if weights and "://" not in weights and not os.path.isfile(weights):
        raise FileNotFoundError(f"MODEL.WEIGHTS {weights}: no such file (`make demo` writes {DEMO_WEIGHTS}, "
                                f"to run with its config {DEMO_CONFIG}; MODEL.WEIGHTS '' runs an untrained model, "
                                "initialised from SEED)")


@contextlib.contextmanager
def seeded_construction(cfg):
    """Where a predictor builds its model: ``MODEL.WEIGHTS`` checked first (:func:`check_weights_file`), then the CPU
    generator, where models are built, seeded with :func:`construction_seed`; the global random state is restored
    after."""
    check_weights_file(cfg)
    with torch.random.fork_rng(devices=[]):
        torch.default_generator.manual_seed(construction_seed(cfg))
        yield


class EmbodiedPredictor(_VocabularyMixin):
    """See the module's docstring. ``cfg``: a config with memory; its ``MODEL.DEVICE`` a CUDA device on a machine
    without CUDA runs on the CPU (one warning). ``MODEL.WEIGHTS ""``: an untrained model initialised from ``SEED``
    (:func:`construction_seed`), the same in every process."""

    def __init__(self, cfg):
        if not memory_enabled(cfg):
            raise ValueError("EmbodiedPredictor needs memory: MODEL.MEMORY.ENABLED True or MODEL.META_ARCHITECTURE "
                             "EmbodiedDetector")
        self.cfg = cfg.clone()
        use_available_device(self.cfg)
        with seeded_construction(self.cfg):
            self.model = build_model(self.cfg)
        self.model.eval()
        if self.cfg.MODEL.WEIGHTS:
            DetectionCheckpointer(self.model).load(self.cfg.MODEL.WEIGHTS)
        self.resize = T.ResizeShortestEdge([cfg.INPUT.MIN_SIZE_TEST] * 2, cfg.INPUT.MAX_SIZE_TEST)
        self.input_format = cfg.INPUT.FORMAT
        if self.input_format not in ("RGB", "BGR"):
            raise ValueError(f"INPUT.FORMAT={self.input_format!r}: EmbodiedPredictor supports RGB or BGR")
        self.autocast_dtype = autocast_dtype(self.cfg)  # TEST.AMP: None, or the dtype inference autocasts to
        self._frame_index = {}
        self._lock = threading.RLock()

    @property
    def memory_store(self):
        return self.model.memory_store

    @_serialised
    def reset(self, stream_id=None):
        """Forget the memory of one stream, or of all streams."""
        self.model.reset_memory(stream_id)
        if stream_id is None:
            self._frame_index.clear()
        else:
            self._frame_index.pop(stream_id, None)

    @_serialised
    def save_memory(self, path: str, stream_ids=None):
        self.model.save_memory(path, stream_ids)

    @_serialised
    def load_memory(self, path: str, decay: Optional[float] = None):
        """Load the memory saved by :meth:`save_memory` (an earlier visit); its streams are then decayed by
        ``decay`` (default ``MODEL.MEMORY.DECAY``; 1 keeps everything). Returns the loaded stream ids."""
        loaded = self.model.load_memory(path)
        factor = float(self.cfg.MODEL.MEMORY.DECAY if decay is None else decay)
        if factor != 1:
            self.model.memory_store.decay(factor, loaded)
        return loaded

    def _generators(self):
        """The model's random generators by attribute path (the sensor noise's, MAMBA's banks'): later frames depend
        on their states."""
        found = {}
        for name, module in self.model.named_modules():
            for attr, value in vars(module).items():
                if isinstance(value, torch.Generator):
                    found[f"{name}.{attr}" if name else attr] = value
        return found

    @_serialised
    def run_state(self) -> dict:
        """What the next frames depend on beside the weights and the config: every stream's memory (with its
        episode), the per-stream frame counters and the states of the model's random generators. Plain tensors,
        numbers and strings (``torch.save`` it; ``torch.load(..., weights_only=True)`` reads it back);
        :meth:`load_run_state` restores it, and the frames after give what they would have given."""
        return {"memory": self.model.memory_store.state_dict(), "frame_index": dict(self._frame_index),
                "generators": {name: g.get_state() for name, g in self._generators().items()}}

    @_serialised
    def load_run_state(self, data: dict, source: str = "run state") -> list:
        """Restore :meth:`run_state` (as saved, no decay: the same run goes on); returns the memory's stream ids."""
        generators = self._generators()
        if set(data["generators"]) != set(generators):
            raise ValueError(f"{source}: random generators {sorted(data['generators'])}, this model has "
                             f"{sorted(generators)}: not the same model")
        loaded = self.model.memory_store.load_state_dict(data["memory"], source=source, device=self.model.device)
        for name, state in data["generators"].items():
            generators[name].set_state(state)
        self._frame_index = dict(data["frame_index"])
        return loaded

    @_serialised
    @torch.no_grad()
    def __call__(self, rgb, depth, intrinsics, pose, stream_id="default", episode_id: Optional[int] = 0,
                 depth_scale: Optional[float] = None):
        """Detect objects in one frame.

        Args:
            rgb: H x W x 3 uint8 image in RGB order.
            depth: H x W depth, float metres (invalid: 0, negative, NaN, inf); integer depth (a RealSense's uint16
                millimetres) only with its ``depth_scale``, else an error.
            intrinsics: 3 x 3 camera matrix for the H x W image.
            pose: 4 x 4 camera-to-world matrix (OpenCV camera axes).
            stream_id: the place being explored; its memory is read and updated.
            episode_id: with ``MODEL.MEMORY.PERSIST episode`` a new id starts from an empty memory.
            depth_scale: ``depth``'s units per metre (1000: millimetres); depth is divided by it. None: depth is
                float metres.

        Returns:
            ``Instances`` at the input resolution: pred_boxes, scores, pred_classes, pred_embeddings.
        """
        inputs = self._model_input(rgb, depth, intrinsics, pose, stream_id, episode_id, depth_scale)
        return self._run([inputs])[0]

    @_serialised
    @torch.no_grad()
    def batch(self, frames) -> list:
        """Detect objects in several frames (a fleet's streams, a robot's cameras) in one forward pass of the model.

        ``frames``: a list of dicts, each with the arguments of a call by name: ``rgb``, ``depth``, ``intrinsics``,
        ``pose``, and optionally ``stream_id`` (default ``"default"``), ``episode_id`` (default 0) and ``depth_scale``. Returns one
        ``Instances`` per frame, in order, as a call gives. Every frame is checked before any runs: a frame at fault
        raises the call's error, prefixed with ``frames[i]``, and no memory changes.

        Frames of different streams give what calls one frame at a time in the same order give, up to the rounding of
        batched kernels: each frame writes its stream's memory exactly as its detections written alone would, and the
        detections match single calls' to float32 rounding (on CPU oneDNN's convolutions, PyTorch's default, sum in an
        order set by the batch size; with ``torch.backends.mkldnn.flags(enabled=False)`` a batch of frames of one
        size is bit for bit the single calls, but for the last bit of a score). Frames of different sizes are padded
        to the largest, which changes the features near the smaller frames' bottom and right edges. Frames of one
        stream in one batch are simultaneous views (a robot's cameras): all of them read the stream's memory as it
        was before the batch, then they write it in list order. For strict frame order, give a stream's frames in
        successive batches.
        """
        if isinstance(frames, dict):
            raise TypeError("batch takes a list of frames (dicts); for one frame call the predictor")
        inputs = []
        for i, frame in enumerate(frames):
            if not isinstance(frame, dict):
                raise TypeError(f"frames[{i}] is a {type(frame).__name__}; each frame is a dict of a call's arguments")
            unknown = sorted(set(frame) - set(self._FRAME_KEYS))
            missing = [k for k in self._FRAME_KEYS[:4] if k not in frame]
            if unknown or missing:
                raise KeyError(f"frames[{i}]: " + (f"unknown keys {unknown} " if unknown else "")
                               + (f"missing {missing} " if missing else "") + f"(a frame's keys: {self._FRAME_KEYS})")
            try:
                inputs.append(self._model_input(**frame, count=False))
            except (ValueError, KeyError, TypeError) as e:
                raise type(e)(f"frames[{i}]: {e}") from e
        if not inputs:
            return []
        for item in inputs:  # the frames are all valid: number them per stream, in order
            item["frame_index"] = self._next_frame_index(item["stream_id"])
        return self._run(inputs)

    _FRAME_KEYS = ("rgb", "depth", "intrinsics", "pose", "stream_id", "episode_id", "depth_scale")

    def _next_frame_index(self, stream_id) -> int:
        index = self._frame_index.get(stream_id, 0)
        self._frame_index[stream_id] = index + 1
        return index

    def _model_input(self, rgb, depth, intrinsics, pose, stream_id="default", episode_id: Optional[int] = 0,
                     depth_scale: Optional[float] = None, count: bool = True) -> dict:
        """The model's input dict of one frame, checked (``count``: number the frame in its stream now)."""
        rgb = np.asarray(rgb)
        depth = metric_depth(depth.cpu().numpy() if torch.is_tensor(depth) else depth, depth_scale)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be H x W x 3, got shape {rgb.shape}")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth has shape {depth.shape} but rgb is {rgb.shape[:2]}; they must be aligned")
        height, width = rgb.shape[:2]
        image = rgb if self.input_format == "RGB" else rgb[:, :, ::-1]
        transform = self.resize.get_transform(image)
        if min(getattr(transform, "new_h", height), getattr(transform, "new_w", width)) < 1:
            raise ValueError(
                f"rgb of {height}x{width} pixels would be resized to {transform.new_h}x{transform.new_w} "
                f"(INPUT.MIN_SIZE_TEST {self.resize.short_edge_length[0]}, INPUT.MAX_SIZE_TEST {self.resize.max_size}): "
                "too elongated for the model's input size")
        image = transform.apply_image(np.ascontiguousarray(image))
        intrinsics = np.asarray(intrinsics, dtype=np.float64)
        if intrinsics.shape != (3, 3):
            raise ValueError(f"intrinsics must be 3 x 3, got shape {tuple(intrinsics.shape)}")
        # the very functions the dataset mapper applies: deployment sees the depth and K that training saw
        depth_t = torch.from_numpy(transform_depth(depth, transform))
        intrinsics_t = torch.as_tensor(transform_intrinsics(intrinsics, transform), dtype=torch.float32)
        inputs = {
            "image": torch.as_tensor(image.astype("float32").transpose(2, 0, 1)),
            "height": height,
            "width": width,
            "depth": depth_t,
            "intrinsics": intrinsics_t,
            "pose": torch.as_tensor(np.asarray(pose, dtype=np.float32)),
            "stream_id": stream_id,
            "episode_id": episode_id,
        }
        if count:
            inputs["frame_index"] = self._next_frame_index(stream_id)
        return inputs

    def _run(self, inputs: list) -> list:
        """The model on ``inputs`` (under ``TEST.AMP``'s autocast when it is on): one ``Instances`` per input, its
        floating-point fields in float32."""
        with inference_autocast(self.cfg.MODEL.DEVICE, self.autocast_dtype):
            outputs = self.model(inputs)
        instances = [out["instances"] for out in outputs]
        if self.autocast_dtype is not None:
            instances = [_in_float32(inst) for inst in instances]
        return instances


def _in_float32(instances: Instances) -> Instances:
    """``instances`` with every floating-point field (and the boxes) in float32."""
    out = Instances(instances.image_size)
    for name, value in instances.get_fields().items():
        if isinstance(value, Boxes):
            value = Boxes(value.tensor.float())
        elif torch.is_tensor(value) and value.is_floating_point():
            value = value.float()
        out.set(name, value)
    return out


class BasePredictor(_VocabularyMixin):
    """A detector without memory behind :class:`EmbodiedPredictor`'s call (Detectron2's ``DefaultPredictor``; the
    frame's depth and pose are not used): the base of a comparison on the same stream (``tools/run_stream.py`` with
    a config without memory)."""

    def __init__(self, cfg):
        from detectron2.engine import DefaultPredictor

        if memory_enabled(cfg):
            raise ValueError("BasePredictor runs a detector without memory; use EmbodiedPredictor for this config")
        self.cfg = cfg.clone()
        use_available_device(self.cfg)
        with seeded_construction(self.cfg):  # DefaultPredictor builds the model and loads MODEL.WEIGHTS
            self._predictor = DefaultPredictor(self.cfg)
        self.model = self._predictor.model
        self._lock = threading.RLock()

    @_serialised
    @torch.no_grad()
    def __call__(self, rgb, depth=None, intrinsics=None, pose=None, stream_id="default",
                 episode_id: Optional[int] = 0):
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be H x W x 3, got shape {rgb.shape}")
        return self._predictor(np.ascontiguousarray(rgb[:, :, ::-1]))["instances"]  # DefaultPredictor takes BGR
