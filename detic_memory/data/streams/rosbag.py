"""A ROS recording as an RGB-D stream (:func:`open_bag`; :func:`~detic_memory.data.streams.open_stream` calls it):
a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` with sqlite3 or MCAP storage), or a single ROS 2
storage file without its ``metadata.yaml`` (a standalone ``.mcap``, as Foxglove or ``ros2 bag record -s mcap``
writes, or a ``.db3``), read with `rosbags <https://pypi.org/project/rosbags/>`_ (pure Python; no ROS install).

Topics, chosen automatically where the bag has one candidate of each (else name them):

- colour: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``) or ``sensor_msgs/CompressedImage``
  (JPEG or PNG). Among several candidates, an RGB/BGR topic is preferred to a ``mono8`` one (an infrared camera) and
  a raw topic to its ``.../compressed`` twin;
- depth: ``sensor_msgs/Image`` ``16UC1`` / ``mono16`` (units of 1 / ``depth_scale`` metres, default millimetres) or
  ``32FC1`` (metres). 0 and NaN are no return (kept as they are: the predictor treats 0, NaN, negative and inf as
  no return). A topic with ``aligned_depth_to_color`` in its name (RealSense's depth registered to the colour
  camera) is preferred. Depth must be registered to the colour image: the same ``header.frame_id`` and size;
- intrinsics: ``sensor_msgs/CameraInfo`` (its ``K``; its width and height must be the colour image's). Among several,
  the one in the colour topic's namespace (``/camera/color/camera_info`` for ``/camera/color/image_raw``).

Colour and depth are paired by ``header.stamp`` (nearest, within ``pair_tolerance`` seconds; default half the colour
frame period, the median of the colour stamps' steps). Poses are the camera-to-world transforms of the colour images'
``header.frame_id`` (the optical frame, REP 103: x right, y down, z forward, the plugin's OpenCV camera) at their
stamps:

- from TF (default): ``/tf`` and ``/tf_static`` composed from ``world_frame`` (default ``map`` when the tree has it,
  else ``odom``, else the root of the optical frame's tree) to the optical frame, each time-stamped link interpolated
  between its two transforms nearest the stamp and held at most ``max_time_diff`` seconds beyond its first or last
  transform (:mod:`~detic_memory.data.streams.tf_tree`);
- from ``pose_topic``: ``geometry_msgs/PoseStamped``, ``geometry_msgs/PoseWithCovarianceStamped`` or
  ``nav_msgs/Odometry``, the pose of a body frame (Odometry's ``child_frame_id``; ``pose_frame`` for the others) in
  its ``header.frame_id``. It replaces the body frame's link in the TF tree, so it is composed with the static
  transforms down to the optical frame, and with TF up to ``world_frame`` when one is given (default: the pose
  topic's header frame).

The world must be gravity-aligned with the model's ``MODEL.MEMORY.UP_AXIS`` (``up_axis``). The rule: a camera's
image "down" (its optical y axis) points, on average over the stream, against the world's up. When the mean optical
y axis of all frames has a component of at least 0.5 along one signed world axis ``-a`` and ``a`` is not
``up_axis``, the world is ``a``-up and opening the stream is an error naming the key to set. (REP 103 worlds,
``map`` and ``odom``, are z-up: the default.) A mean too short to tell (a camera looking straight down, rolled) is
accepted.

Frames without a depth partner or without a pose are skipped and counted (``stream.skipped``); nothing is guessed.
A frame whose message cannot be decoded raises :class:`~detic_memory.data.streams.frames.BadFrame` when loaded
(``unreadable_image`` / ``unreadable_depth``), for the run to skip or stop on.

Ground truth, when the bag has it in the project's format (:func:`ground_truth_file`: ``annotations.json`` inside a
bag folder, ``<name>.annotations.json`` beside a bag file; ``tools/make_synthetic.py --format rosbag`` writes one),
is matched to the frames by each image's ``stamp_ns`` (the colour image's ``header.stamp`` in nanoseconds).

The bag is read in two passes and never held in memory: opening reads the small messages (TF, the first
CameraInfo, the pose topic) and the header of every image message (deserialised by rosbags, the pixels a view of
the message's bytes, not decoded), to build the frame index; iterating the stream reads the images in bag order,
holding only the messages of frames not yet yielded, and each frame decodes its pixels when loaded. ``stream.frames[k].load()``
also works outside an iteration (a seek through the bag's index: for a few frames).
"""
import dataclasses
import os
from dataclasses import dataclass, field, replace
from io import BytesIO
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ...geometry import parse_up_axis
from ..classes import PAPER_15_CLASSES
from ..format import load_json
from ..register import load_embodied_json
from .frames import BadFrame, RecordedStream, StreamFrame, category_names, records_ground_truth
from .tf_tree import TFError, TransformTree, frame_name, stamp_ns

__all__ = ["BagError", "BagOptions", "BagStream", "BAG_DEPTH_SCALE", "is_bag", "open_bag", "ground_truth_file", "image_header",
           "decode_color", "decode_depth", "check_world_up", "pair_by_stamp", "open_reader"]

BAG_DEPTH_SCALE = 1000.0  # 16UC1 depth: millimetres (REP 118)
DEFAULT_MAX_TIME_DIFF = 0.1

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_TYPES = (POSE_STAMPED, POSE_COV_STAMPED, ODOMETRY)

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4"}
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


class BagError(ValueError):
    """A bag this reader cannot turn into a stream; the message names the file, topic or frame."""


def is_bag(path: str) -> bool:
    """Whether ``path`` is a ROS bag: a ``.bag``, ``.mcap`` or ``.db3`` file, or a folder with a ``metadata.yaml``."""
    if os.path.isfile(path):
        return path.endswith((".bag", ".mcap", ".db3"))
    return os.path.isdir(path) and os.path.isfile(os.path.join(path, "metadata.yaml"))


def ground_truth_file(path: str) -> str:
    """Where the ground truth of the bag ``path`` is, when it has one: ``<path>/annotations.json`` for a bag folder,
    ``<path without its extension>.annotations.json`` for a bag file."""
    root, ext = os.path.splitext(os.fspath(path))
    if ext in (".bag", ".mcap", ".db3"):
        return root + ".annotations.json"
    return os.path.join(os.fspath(path), "annotations.json")


def _ground_truth_by_stamp(json_file: str):
    """(class names, {stamp_ns: (boxes M x 4 XYXY, classes M)}) of a ground-truth file in the project's format whose
    images carry ``stamp_ns``."""
    stamps = {}
    for im in load_json(json_file).get("images", []):
        if not isinstance(im.get("stamp_ns"), int):
            raise BagError(f"{json_file}: image {im.get('file_name')!r} has no integer 'stamp_ns' (the colour image's "
                           "header stamp in nanoseconds), which matches the ground truth to the bag's frames")
        stamps[im["id"]] = im["stamp_ns"]
    records = load_embodied_json(json_file)
    truth = records_ground_truth(records)
    return category_names(json_file), {stamps[r["image_id"]]: truth[os.path.normpath(r["file_name"])]
                                        for r in records}


# ---------------------------------------------------------------------------------------------------------------
# images: their header, and their pixels decoded


@dataclass
class ImageHeader:
    stamp: int  # header.stamp, ns
    frame_id: str
    height: int = 0  # 0: a compressed image (its size is known once decoded)
    width: int = 0
    encoding: str = ""  # Image's encoding, or CompressedImage's format


def image_header(msg, compressed: bool) -> ImageHeader:
    """The header and the size fields of a deserialised ``sensor_msgs/Image`` or ``CompressedImage``."""
    stamp, frame_id = stamp_ns(msg.header.stamp), frame_name(msg.header.frame_id)
    if compressed:
        return ImageHeader(stamp, frame_id, encoding=msg.format)
    return ImageHeader(stamp, frame_id, int(msg.height), int(msg.width), msg.encoding)


def _rows(data, dtype, height: int, width: int, channels: int, step: int, what: str) -> np.ndarray:
    item = np.dtype(dtype).itemsize
    data = np.asarray(data, dtype=np.uint8).reshape(-1)
    if step < width * channels * item or len(data) < step * height:
        raise BagError(f"{what}: {len(data)} bytes with step {step} do not hold {height} x {width} x {channels} "
                       f"of {np.dtype(dtype).name}")
    rows = data[: step * height].reshape(height, step)
    return rows[:, : width * channels * item].view(dtype).reshape(height, width, channels)


def decode_color(msg, compressed: bool, what: str = "colour image") -> np.ndarray:
    """H x W x 3 uint8 RGB of a deserialised colour ``Image`` or ``CompressedImage`` (JPEG / PNG)."""
    if compressed:
        from PIL import Image

        fmt = msg.format
        try:
            picture = Image.open(BytesIO(np.asarray(msg.data, dtype=np.uint8).tobytes()))
            picture.load()
        except Exception as err:
            raise BagError(f"{what}: cannot decode the compressed image (format {fmt!r}): {err}") from None
        return np.asarray(picture.convert("RGB"))
    enc = msg.encoding
    if enc not in _CHANNELS:
        raise BagError(f"{what}: unknown colour encoding {enc!r} (expected one of {list(COLOR_ENCODINGS)})")
    pixels = _rows(msg.data, np.uint8, int(msg.height), int(msg.width), _CHANNELS[enc], int(msg.step), what)
    # a copy in every case: the frame owns its pixels (the message's bytes are not kept)
    if enc == "rgb8":
        return np.array(pixels)
    if enc == "rgba8":
        return np.array(pixels[..., :3])
    if enc == "bgr8":
        return np.array(pixels[..., ::-1])
    if enc == "bgra8":
        return np.array(pixels[..., 2::-1])
    return np.repeat(pixels, 3, axis=2)  # mono8


def decode_depth(msg, depth_scale: float = BAG_DEPTH_SCALE, what: str = "depth image") -> np.ndarray:
    """H x W float32 metres of a deserialised depth ``Image``: 16UC1 / mono16 divided by ``depth_scale`` (units per
    metre), 32FC1 as it is (metres). No return stays 0 or NaN."""
    kind = DEPTH_ENCODINGS.get(msg.encoding)
    if kind is None:
        raise BagError(f"{what}: unknown depth encoding {msg.encoding!r} (expected one of "
                       f"{sorted(DEPTH_ENCODINGS)})")
    values = _rows(msg.data, (">" if msg.is_bigendian else "<") + kind, int(msg.height), int(msg.width), 1,
                   int(msg.step), what)[..., 0]
    if kind == "u2":
        return (values.astype(np.float32) / np.float32(depth_scale)).astype(np.float32)
    return values.astype(np.float32)


# ---------------------------------------------------------------------------------------------------------------
# the up axis


def check_world_up(poses: np.ndarray, up_axis: str, world_frame: str, source: str) -> Optional[str]:
    """Raise when the cameras of ``poses`` (N x 4 x 4 camera-to-world, OpenCV axes) say the world's up is another
    signed axis than ``up_axis`` (the rule in the module's documentation); return the up axis they show, or None
    when their mean "down" is too short to tell."""
    if len(poses) == 0:
        return None
    down = np.asarray(poses)[:, :3, 1].mean(axis=0)
    k = int(np.argmax(np.abs(down)))
    if abs(down[k]) < 0.5:
        return None
    shown = ("-" if down[k] > 0 else "") + "xyz"[k]
    up, sign, _ = parse_up_axis(up_axis)
    if (up, sign) != parse_up_axis(shown)[:2]:
        raise BagError(
            f"{source}: the world frame {world_frame!r} is {shown}-up (the cameras' down axis, optical y, points "
            f"along {'+' if down[k] > 0 else '-'}{'xyz'[k]} of the world on average: {np.round(down, 3).tolist()} "
            f"over {len(poses)} frames), but MODEL.MEMORY.UP_AXIS is {up_axis!r}: set MODEL.MEMORY.UP_AXIS {shown} "
            "(or choose a gravity-aligned --world-frame; REP 103's map and odom are z-up)")
    return shown


# ---------------------------------------------------------------------------------------------------------------
# the stream


@dataclass
class _Frame:
    """Where one frame's two messages are in the bag: (bag time ns, header stamp ns) of each."""
    color: Tuple[int, int]
    depth: Tuple[int, int]


@dataclass
class BagStream(RecordedStream):
    """A ROS bag as a stream: ``frames`` is the index (each :class:`StreamFrame`'s ``load`` seeks its messages);
    iterating the stream reads the bag once, in order, and is the way to read many frames.

    Beside :class:`RecordedStream`'s fields: ``skipped`` (frames left out, by reason: ``no_depth_partner``,
    ``no_pose``), ``topics`` (the topics read: color, depth, info, and pose when given), ``world_frame``,
    ``camera_frame`` (the optical frame), ``depth_scale``, ``pair_tolerance`` (seconds), ``up_axis``."""
    skipped: Dict[str, int] = field(default_factory=dict)
    topics: Dict[str, str] = field(default_factory=dict)
    world_frame: str = ""
    camera_frame: str = ""
    depth_scale: float = BAG_DEPTH_SCALE
    pair_tolerance: float = 0.0
    up_axis: str = "z"
    _index: List[_Frame] = field(default_factory=list, repr=False)
    _compressed: bool = field(default=False, repr=False)

    def _reader(self):
        return open_reader(self.source)

    def _decoder(self, color_msg, depth_msg, name: str):
        compressed, scale = self._compressed, self.depth_scale
        color_what = f"{self.source}: {self.topics['color']} at {name}"
        depth_what = f"{self.source}: {self.topics['depth']} at {name}"

        def load():
            try:
                color = decode_color(color_msg, compressed, color_what)
            except Exception as e:  # a corrupt message: whatever the decoder raises
                raise BadFrame("unreadable_image", str(e) if isinstance(e, BagError) else
                               f"{color_what}: {type(e).__name__}: {e}") from e
            try:
                depth = decode_depth(depth_msg, scale, depth_what)
            except Exception as e:
                raise BadFrame("unreadable_depth", str(e) if isinstance(e, BagError) else
                               f"{depth_what}: {type(e).__name__}: {e}") from e
            return color, depth

        return load

    def _seeker(self, k: int):
        def load():
            entry, name = self._index[k], self.frames[k].name
            with self._reader() as reader:
                msgs = []
                for key, (bag_time, stamp) in (("color", entry.color), ("depth", entry.depth)):
                    conns = [c for c in reader.connections if c.topic == self.topics[key]]
                    found = (reader.deserialize(d, c.msgtype) for c, _, d in
                             reader.messages(conns, start=bag_time, stop=bag_time + 1))
                    msg = next((m for m in found if stamp_ns(m.header.stamp) == stamp), None)
                    if msg is None:
                        raise BagError(f"{self.source}: the message of {self.topics[key]} at {name} is gone")
                    msgs.append(msg)
            return self._decoder(msgs[0], msgs[1], name)()

        return load

    def __iter__(self):
        """The frames in order, reading the bag once: each yielded frame holds its two serialised messages and
        decodes them when loaded; messages of frames still to come are held until their frame is yielded."""
        if not self._index:
            return
        wanted: Dict[Tuple[str, int, int], int] = {}
        for entry in self._index:
            for key in (("color",) + entry.color, ("depth",) + entry.depth):
                wanted[key] = wanted.get(key, 0) + 1
        first = min(min(e.color[0], e.depth[0]) for e in self._index)
        last = max(max(e.color[0], e.depth[0]) for e in self._index)
        held: Dict[Tuple[str, int, int], object] = {}
        k = 0
        with self._reader() as reader:
            role = {self.topics["color"]: "color", self.topics["depth"]: "depth"}
            conns = [c for c in reader.connections if c.topic in role]
            for conn, bag_time, raw in reader.messages(conns, start=first, stop=last + 1):
                msg = reader.deserialize(raw, conn.msgtype)
                key = (role[conn.topic], bag_time, stamp_ns(msg.header.stamp))
                if key not in wanted or key in held:
                    continue
                held[key] = msg
                while k < len(self._index):
                    entry = self._index[k]
                    ckey, dkey = ("color",) + entry.color, ("depth",) + entry.depth
                    if ckey not in held or dkey not in held:
                        break
                    frame = self.frames[k]
                    yield replace(frame, loader=self._decoder(held[ckey], held[dkey], frame.name))
                    for used in (ckey, dkey):
                        wanted[used] -= 1
                        if not wanted[used]:
                            del held[used], wanted[used]
                    k += 1
        if k < len(self._index):
            raise BagError(f"{self.source}: the bag ended before the messages of frame {self.frames[k].name} "
                           f"({self.topics['color']}, {self.topics['depth']})")


def open_reader(path: str):
    """An opened-on-enter rosbags ``AnyReader`` of ``path``; types from the bag's own definitions (ROS 2 Humble's
    where a ROS 2 bag stores none)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return _Reader(AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)), path)


class _Reader:
    """AnyReader opened as a context, its errors said with the bag's path."""

    def __init__(self, reader, path):
        self.reader, self.path = reader, path

    def __enter__(self):
        try:
            self.reader.open()
        except Exception as err:
            raise BagError(f"{self.path}: cannot open as a ROS bag: {type(err).__name__}: {err}") from None
        return self.reader

    def __exit__(self, *exc):
        self.reader.close()
        return False


def _bag_kind(path: str) -> str:
    if path.endswith(".bag"):
        return "rosbag1"
    if path.endswith(".mcap"):
        return "mcap"
    if path.endswith(".db3"):
        return "sqlite3"
    return "rosbag2"


def _namespace(topic: str) -> str:
    for suffix in ("/compressed", "/compressedDepth"):
        if topic.endswith(suffix):
            topic = topic[: -len(suffix)]
    return topic.rsplit("/", 1)[0]


def _first_message(reader, topic: str):
    """The first message of ``topic``, deserialised (None when it has none)."""
    conns = [c for c in reader.connections if c.topic == topic]
    return next((reader.deserialize(d, c.msgtype) for c, _, d in reader.messages(conns)), None)


def _choose(kind: str, given: Optional[str], candidates: List[str], preferred: List[str], topics: Dict[str, str],
            flag: str, path: str, expected: str, firsts: Dict[str, "ImageHeader"]) -> str:
    """The topic of ``kind``: ``given`` (checked), the only candidate, or the only preferred one."""
    if given:
        if given not in topics:
            raise BagError(f"{path}: {flag} {given}: no such topic; the bag's {kind} candidates are "
                           f"{candidates or 'none'}"
                           f" (all topics: {sorted(topics)})")
        if given not in candidates:
            raise BagError(f"{path}: {flag} {given} is a {topics[given]} topic, not {expected}; the bag's {kind} "
                           f"candidates are {candidates or 'none'}")
        return given
    if len(candidates) == 1:
        return candidates[0]
    if len(preferred) == 1:
        return preferred[0]
    if not candidates:
        raise BagError(f"{path}: no {kind} topic ({expected}); the bag has {_describe_topics(topics, firsts)}")
    raise BagError(f"{path}: several {kind} topics: {sorted(candidates)}; choose one with {flag}")


def _describe_topics(topics: Dict[str, str], firsts: Dict[str, "ImageHeader"]) -> str:
    """Each topic with its type, and an image topic's encoding."""
    return ", ".join(f"{t} ({m}{', ' + repr(firsts[t].encoding) if t in firsts else ''})"
                     for t, m in sorted(topics.items())) or "no topics"


def pair_by_stamp(color_stamps, depth_stamps, tolerance: float) -> Tuple[np.ndarray, np.ndarray]:
    """For each colour stamp (ns), the index of the nearest of the sorted ``depth_stamps`` (ns) and whether it is
    within ``tolerance`` seconds."""
    color_stamps, depth_stamps = np.asarray(color_stamps, np.int64), np.asarray(depth_stamps, np.int64)
    j = np.searchsorted(depth_stamps, color_stamps)
    below, above = np.clip(j - 1, 0, len(depth_stamps) - 1), np.clip(j, 0, len(depth_stamps) - 1)
    nearest = np.where(np.abs(color_stamps - depth_stamps[below]) <= np.abs(depth_stamps[above] - color_stamps),
                       below, above)
    return nearest, np.abs(depth_stamps[nearest] - color_stamps) <= int(round(tolerance * 1e9))


def _add_tf(tree: TransformTree, msg, static: bool, topic: str, path: str) -> None:
    try:
        tree.add_tf_message(msg, static, topic)
    except TFError as err:
        raise BagError(f"{path}: {err}") from None


def _pose_samples(msgs, msgtype: str, pose_frame: str, topic: str, path: str):
    """(parent frame, body frame, stamps, positions, quaternions) of a pose topic's messages."""
    parents, bodies, stamps, positions, quats = set(), set(), [], [], []
    for msg in msgs:
        pose = msg.pose if msgtype == POSE_STAMPED else msg.pose.pose
        body = frame_name(msg.child_frame_id) if msgtype == ODOMETRY else ""
        parents.add(frame_name(msg.header.frame_id))
        bodies.add(body or frame_name(pose_frame))
        stamps.append(stamp_ns(msg.header.stamp))
        positions.append((pose.position.x, pose.position.y, pose.position.z))
        quats.append((pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w))
    if not stamps:
        raise BagError(f"{path}: the pose topic {topic} has no messages")
    for what, names in (("header.frame_id", parents), ("body frame (child_frame_id / --pose-frame)", bodies)):
        if len(names) != 1 or "" in names:
            raise BagError(f"{path}: the pose topic {topic} has the {what} {sorted(names)}; one non-empty frame needed")
    return parents.pop(), bodies.pop(), stamps, positions, quats


def _choose_topics(reader, path: str, color_topic, depth_topic, info_topic, pose_topic):
    """(topic -> type, image topic -> its first header, (colour, depth, CameraInfo topics)): the given topics checked,
    the others chosen (see the module's documentation)."""
    topics = {name: info.msgtype for name, info in reader.topics.items()}
    counts = {name: info.msgcount for name, info in reader.topics.items()}
    # what each image topic holds: its first message's header
    firsts: Dict[str, ImageHeader] = {}
    for topic, msgtype in topics.items():
        if msgtype in (IMAGE, COMPRESSED) and not topic.endswith("/compressedDepth"):
            msg = _first_message(reader, topic)
            if msg is not None:
                firsts[topic] = image_header(msg, msgtype == COMPRESSED)
    color_candidates = [t for t, h in firsts.items() if
                        (topics[t] == COMPRESSED and "compresseddepth" not in h.encoding.lower())
                        or h.encoding in COLOR_ENCODINGS]
    if color_topic and color_topic in firsts and color_topic not in color_candidates:
        raise BagError(f"{path}: {color_topic}: unknown colour encoding {firsts[color_topic].encoding!r} "
                       f"(expected one of {list(COLOR_ENCODINGS)}, or a JPEG / PNG CompressedImage)")
    raw_rgb = [t for t in color_candidates if topics[t] == IMAGE and firsts[t].encoding != "mono8"]
    prefer = raw_rgb or [t for t in color_candidates if topics[t] == IMAGE] or color_candidates
    prefer = [t for t in prefer if not (t.endswith("/compressed") and t[: -len("/compressed")] in prefer)]
    color_topic = _choose("colour", color_topic, color_candidates, prefer, topics, "--color-topic", path,
                          "a sensor_msgs/Image in " + "/".join(COLOR_ENCODINGS) + " or a CompressedImage", firsts)
    depth_candidates = [t for t, h in firsts.items() if topics[t] == IMAGE and h.encoding in DEPTH_ENCODINGS]
    if depth_topic and depth_topic in firsts and depth_topic not in depth_candidates:
        raise BagError(f"{path}: {depth_topic}: unknown depth encoding {firsts[depth_topic].encoding!r} "
                       f"(expected one of {sorted(DEPTH_ENCODINGS)})")
    depth_topic = _choose("depth", depth_topic, depth_candidates,
                          [t for t in depth_candidates if "aligned_depth_to_color" in t], topics,
                          "--depth-topic", path, "a sensor_msgs/Image in " + "/".join(sorted(DEPTH_ENCODINGS)),
                          firsts)
    info_candidates = [t for t, m in topics.items() if m == CAMERA_INFO and counts[t]]
    info_topic = _choose("CameraInfo", info_topic, info_candidates,
                         [t for t in info_candidates if _namespace(t) == _namespace(color_topic)], topics,
                         "--info-topic", path, "a sensor_msgs/CameraInfo", firsts)
    if pose_topic:
        if pose_topic not in topics:
            raise BagError(f"{path}: --pose-topic {pose_topic}: no such topic; the bag's pose topics are "
                           f"{[t for t, m in topics.items() if m in POSE_TYPES] or 'none'}")
        if topics[pose_topic] not in POSE_TYPES:
            raise BagError(f"{path}: --pose-topic {pose_topic} is a {topics[pose_topic]}, not one of "
                           f"{list(POSE_TYPES)}")
    return topics, firsts, (color_topic, depth_topic, info_topic)


def _option(help: str, kind=str):
    return field(default=None, metadata={"help": help, "type": kind})


@dataclass(frozen=True)
class BagOptions:
    """How a ROS bag is read, each option None for the default (see the module's documentation): the one place the
    options are spelled; ``tools/run_stream.py``'s flags (:meth:`add_arguments`) and ``open_stream``'s keywords are
    their fields."""

    color_topic: Optional[str] = _option("colour topic: sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or "
                                         "CompressedImage (JPEG / PNG) (default: the bag's only one)")
    depth_topic: Optional[str] = _option("depth topic: sensor_msgs/Image 16UC1 or 32FC1, registered to the colour "
                                         "image (default: the bag's only one; RealSense's aligned_depth_to_color "
                                         "preferred)")
    info_topic: Optional[str] = _option("sensor_msgs/CameraInfo of the colour camera (default: the bag's only one, "
                                        "or the one in the colour topic's namespace)")
    pose_topic: Optional[str] = _option("poses from this geometry_msgs/PoseStamped, PoseWithCovarianceStamped or "
                                        "nav_msgs/Odometry topic (composed with /tf_static down to the camera) "
                                        "instead of TF")
    pose_frame: Optional[str] = _option("the body frame a PoseStamped / PoseWithCovarianceStamped topic gives the "
                                        "pose of (default base_link; an Odometry's is its child_frame_id)")
    world_frame: Optional[str] = _option("the fixed frame of the poses (default: map if the TF tree has it, else "
                                         "odom, else its root; with a pose topic: its header frame). Its up axis "
                                         "must be MODEL.MEMORY.UP_AXIS")
    max_time_diff: Optional[float] = _option("seconds a transform may be held beyond its first or last one at an "
                                             "image's stamp (no extrapolation beyond; default 0.1): frames outside "
                                             "are skipped (no pose)", float)
    pair_tolerance: Optional[float] = _option("seconds between the colour and depth stamps of a pair (default half "
                                              "the frame period)", float)
    start: Optional[float] = _option("seconds from the bag's start to begin at (default 0)", float)
    duration: Optional[float] = _option("seconds to read from the start (default: to the end)", float)

    @classmethod
    def names(cls) -> List[str]:
        return [f.name for f in dataclasses.fields(cls)]

    def given(self) -> List[str]:
        """The options set (not None)."""
        return [name for name in self.names() if getattr(self, name) is not None]

    @classmethod
    def add_arguments(cls, parser) -> None:
        """One ``--color-topic``-style flag per option, on ``parser`` (an argparse parser or group)."""
        for f in dataclasses.fields(cls):
            parser.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=f.metadata["type"], default=None,
                                help=f.metadata["help"])

    @classmethod
    def from_args(cls, args) -> "BagOptions":
        """The options of parsed flags (:meth:`add_arguments`)."""
        return cls(**{name: getattr(args, name) for name in cls.names()})


def open_bag(path: str, options: BagOptions = BagOptions(), depth_scale: Optional[float] = None,
             up_axis: Optional[str] = None, frames_per_episode: int = 100) -> BagStream:
    """The bag at ``path`` as a :class:`BagStream` (see the module's documentation), read as ``options`` say
    (:class:`BagOptions`). Every error names the file and the topic, frame or link at fault, before any image is
    decoded.

    Args:
        options: the topics, the pose source and frames, the time limits and the part of the bag read.
        depth_scale: 16UC1 depth units per metre (default 1000: millimetres).
        up_axis: the model's MODEL.MEMORY.UP_AXIS, checked against the world (default ``z``).
        frames_per_episode: the stream is cut into episodes of this many frames.
    """
    color_topic, depth_topic, info_topic = options.color_topic, options.depth_topic, options.info_topic
    pose_topic, pose_frame, world_frame = options.pose_topic, options.pose_frame, options.world_frame
    max_time_diff, pair_tolerance = options.max_time_diff, options.pair_tolerance
    start, duration = options.start, options.duration
    path = os.fspath(path)
    if not is_bag(path):
        raise BagError(f"{path}: not a ROS bag (a .bag, .mcap or .db3 file, or a folder with a metadata.yaml)")
    pose_frame = pose_frame or "base_link"
    max_time_diff = DEFAULT_MAX_TIME_DIFF if max_time_diff is None else float(max_time_diff)
    depth_scale = BAG_DEPTH_SCALE if depth_scale is None else float(depth_scale)
    up_axis = up_axis or "z"
    if depth_scale <= 0 or max_time_diff < 0:
        raise BagError(f"{path}: depth_scale must be > 0 and max_time_diff >= 0 (got {depth_scale}, {max_time_diff})")
    kind = _bag_kind(path)
    with open_reader(path) as reader:
        topics, firsts, (color_topic, depth_topic, info_topic) = _choose_topics(
            reader, path, color_topic, depth_topic, info_topic, pose_topic)
        compressed = topics[color_topic] == COMPRESSED
        color_first, depth_first = firsts[color_topic], firsts[depth_topic]
        if compressed:  # its size: the first image decoded
            picture = decode_color(_first_message(reader, color_topic), True, f"{path}: {color_topic}")
            color_first.height, color_first.width = picture.shape[:2]
        camera_frame = color_first.frame_id
        if not camera_frame:
            raise BagError(f"{path}: the colour images of {color_topic} have an empty header.frame_id: their camera "
                           "frame in the TF tree is unknown")
        if depth_first.frame_id != camera_frame or (depth_first.height, depth_first.width) != (
                color_first.height, color_first.width):
            raise BagError(
                f"{path}: the depth {depth_topic} (frame {depth_first.frame_id!r}, {depth_first.width} x "
                f"{depth_first.height}) is not registered to the colour {color_topic} (frame {camera_frame!r}, "
                f"{color_first.width} x {color_first.height}); depth must be aligned to the colour image (e.g. a "
                "RealSense's aligned_depth_to_color topic, or depth_image_proc/register)")

        # the part read: bag times [lo, hi)
        bag_start = reader.start_time
        lo = bag_start + int(round(float(start or 0.0) * 1e9))
        hi = reader.end_time if duration is None else lo + int(round(float(duration) * 1e9))
        if (start or 0) < 0 or (duration is not None and duration <= 0):
            raise BagError(f"{path}: --start must be >= 0 and --duration > 0 (got {start}, {duration})")
        margin = int((2.0 + max_time_diff) * 1e9)  # transforms and partners recorded a little before / after
        windowed = start or duration is not None
        wanted = [color_topic, depth_topic, info_topic] + ([pose_topic] if pose_topic else []) + (
            ["/tf"] if "/tf" in topics else [])
        conns = [c for c in reader.connections if c.topic in wanted]
        tree = TransformTree()
        info_msg, pose_msgs = None, []
        color_rows, depth_rows = [], []  # (bag time, stamp)
        bad = None
        for conn, bag_time, raw in reader.messages(conns, start=lo - margin if windowed else None,
                                                   stop=hi + margin if windowed else None):
            topic = conn.topic
            if topic in (color_topic, depth_topic):
                h = image_header(reader.deserialize(raw, conn.msgtype), topic == color_topic and compressed)
                if topic == color_topic:
                    if lo <= bag_time < hi:
                        color_rows.append((bag_time, h.stamp))
                    first = color_first
                else:
                    depth_rows.append((bag_time, h.stamp))
                    first = depth_first
                if bad is None and (h.frame_id != first.frame_id or h.encoding != first.encoding or (
                        not (topic == color_topic and compressed) and (h.height, h.width) != (first.height,
                                                                                              first.width))):
                    bad = (topic, h, first)
            elif topic == info_topic:
                if info_msg is None:
                    info_msg = reader.deserialize(raw, conn.msgtype)
            elif topic == pose_topic:
                pose_msgs.append(reader.deserialize(raw, conn.msgtype))
            else:
                _add_tf(tree, reader.deserialize(raw, conn.msgtype), False, topic, path)
        if bad is not None:
            topic, h, first = bad
            raise BagError(f"{path}: {topic} changes its images at {h.stamp / 1e9:.9f} s: frame {h.frame_id!r}, "
                           f"{h.width} x {h.height}, {h.encoding!r} after {first.frame_id!r}, {first.width} x "
                           f"{first.height}, {first.encoding!r}")
        if "/tf_static" in topics:
            static = [c for c in reader.connections if c.topic == "/tf_static"]
            for conn, _, raw in reader.messages(static):
                _add_tf(tree, reader.deserialize(raw, conn.msgtype), True, "/tf_static", path)

    # intrinsics
    if info_msg is None:
        raise BagError(f"{path}: the CameraInfo topic {info_topic} has no message"
                       f"{' in the part read' if windowed else ''}")
    K = np.asarray(info_msg.k if hasattr(info_msg, "k") else info_msg.K, dtype=np.float64).reshape(3, 3)  # ROS 2 / 1
    if (info_msg.width, info_msg.height) != (color_first.width, color_first.height):
        raise BagError(f"{path}: the CameraInfo {info_topic} is for {info_msg.width} x {info_msg.height} images, the "
                       f"colour images of {color_topic} are {color_first.width} x {color_first.height}; use the "
                       "colour camera's CameraInfo (--info-topic)")
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.all(np.isfinite(K))):
        raise BagError(f"{path}: the CameraInfo {info_topic} has no calibration (K = {K.reshape(-1).tolist()})")

    # pairing by header stamp
    if not color_rows:
        raise BagError(f"{path}: no colour image on {color_topic}{' in the part read' if windowed else ''}")
    if not depth_rows:
        raise BagError(f"{path}: no depth image on {depth_topic}{' near the part read' if windowed else ''}")
    color_rows.sort()
    color = np.asarray(color_rows, dtype=np.int64).reshape(-1, 2)
    depth = np.asarray(sorted(depth_rows, key=lambda r: r[1]), dtype=np.int64).reshape(-1, 2)
    if pair_tolerance is None:  # half the colour frame period
        steps = np.diff(np.unique(color[:, 1]))
        pair_tolerance = 0.5 * float(np.median(steps)) * 1e-9 if len(steps) else 0.01
    nearest, paired = pair_by_stamp(color[:, 1], depth[:, 1], pair_tolerance)

    # poses
    if pose_topic:
        parent, body, stamps, positions, quats = _pose_samples(pose_msgs, topics[pose_topic], pose_frame,
                                                               pose_topic, path)
        try:
            tree.set_edge(parent, body, stamps, positions, quats, source=pose_topic)
        except TFError as err:
            raise BagError(f"{path}: {err}") from None
        world = frame_name(world_frame) if world_frame else parent
    else:
        if not tree.frames:
            raise BagError(f"{path}: no transforms (no /tf, /tf_static): the camera poses need TF, or a pose topic "
                           "(--pose-topic)")
        if world_frame:
            world = frame_name(world_frame)
        elif "map" in tree:
            world = "map"
        elif "odom" in tree:
            world = "odom"
        else:
            world = tree.root(camera_frame)
    if world not in tree:
        raise BagError(f"{path}: the world frame {world!r} is not in the TF tree; its frames are {tree.frames}")
    try:
        poses, has_pose, _ = tree.lookup_many(world, camera_frame, color[:, 1], max_time_diff)
    except TFError as err:
        raise BagError(f"{path}: {err}") from None
    keep = paired & has_pose
    skipped = {"no_depth_partner": int((~paired).sum()), "no_pose": int((paired & ~has_pose).sum())}
    if not keep.any():
        raise BagError(f"{path}: no frame has a depth partner and a pose: of {len(color)} colour images, "
                       f"{skipped['no_depth_partner']} have no depth image within {pair_tolerance:.4f} s on "
                       f"{depth_topic} and {skipped['no_pose']} no pose from {world!r} to {camera_frame!r} within "
                       f"{max_time_diff} s of the transforms ({pose_topic or '/tf'})")
    check_world_up(poses[keep], up_axis, world, path)

    base = os.path.basename(os.path.normpath(path))
    scene_id = os.path.splitext(base)[0] if os.path.isfile(path) else base
    stream = BagStream(kind=kind, source=path, frames=[], classes=list(PAPER_15_CLASSES), skipped=skipped,
                       topics={"color": color_topic, "depth": depth_topic, "info": info_topic,
                               **({"pose": pose_topic} if pose_topic else {})},
                       world_frame=world, camera_frame=camera_frame, depth_scale=depth_scale,
                       pair_tolerance=float(pair_tolerance), up_axis=up_axis, _compressed=compressed)
    for n, i in enumerate(np.flatnonzero(keep)):
        stamp = int(color[i, 1])
        stream._index.append(_Frame((int(color[i, 0]), stamp), (int(depth[nearest[i], 0]), int(depth[nearest[i], 1]))))
        stream.frames.append(StreamFrame(
            name=f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}", scene_id=scene_id,
            episode_id=n // frames_per_episode, frame_index=n % frames_per_episode, intrinsics=K,
            pose=poses[i], loader=stream._seeker(n), stamp=stamp / 1e9))
    truth_file = ground_truth_file(path)
    if os.path.isfile(truth_file):
        stream.classes, truth = _ground_truth_by_stamp(truth_file)
        for frame, entry in zip(stream.frames, stream._index):
            if entry.color[1] not in truth:
                raise BagError(f"{truth_file}: no image with stamp_ns {entry.color[1]} (frame {frame.name} of "
                               f"{path}); the ground truth must list every frame (an image without objects has no "
                               "annotations)")
            frame.gt_boxes, frame.gt_classes = truth[entry.color[1]]
    return stream
