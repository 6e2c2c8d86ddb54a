"""The live ROS 2 node: an embodied detector on a robot's camera topics, serving the memory it builds (``python -m
detic_memory.ros2``; the README's "Live on a robot" and ``docs/robots.md``).

Callbacks only store what arrives (decoded, in each camera's :class:`~detic_memory.runtime.live.FrameAssembler`); a
worker thread takes the complete frames (colour and depth paired by stamp, the pose interpolated at the colour stamp:
the bag reader's code), runs :class:`~detic_memory.EmbodiedPredictor` on them (``EmbodiedPredictor.batch`` when
several cameras have a frame), and publishes. The executor is never blocked by the model.

Inputs, relative names (remap with ``-r``), under each of ``cameras``' namespaces when it is given:
``color/image`` (``sensor_msgs/Image`` rgb8 / bgr8 / rgba8 / bgra8 / mono8) or ``color/image/compressed``
(``color_transport compressed``), ``depth/image`` (16UC1 in units of 1 / ``depth_scale`` m, or 32FC1 metres,
registered to the colour image), ``color/camera_info``, ``pose`` (``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``
or ``PoseWithCovarianceStamped`` by ``pose_type``: the pose of a body frame in ``world_frame``; ``camera_mount`` is the
optical frame in that body frame).

Outputs: ``~/detections`` (``std_msgs/String``, a JSON message per frame processed; where ``vision_msgs`` is importable,
also ``vision_msgs/Detection2DArray`` on ``~/detections_2d``), ``~/markers``
(``visualization_msgs/MarkerArray``, the memory's objects), ``~/map`` (``nav_msgs/OccupancyGrid``, reliable and
transient local, every ``map_period`` s), ``~/semantic_map`` (``sensor_msgs/Image``), ``~/overlay`` (the frame with its
detections, with ``publish_overlay``), ``~/query_result`` (``std_msgs/String``, the answer to ``~/query``),
``/diagnostics``. Services: ``~/save_memory`` and ``~/reset`` (``std_srvs/Trigger``).
"""
from __future__ import annotations

import collections
import json
import os
import statistics
import threading
import time
from types import SimpleNamespace
from typing import Deque, Dict, List, Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_policy_name_from_kind,
    qos_profile_sensor_data,
    qos_profile_system_default,
)
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..config import load_config
from ..maps.memory_maps import answer_query, has_semantic_map, memory_semantic_map, stream_cell_classes
from ..modeling import memory_enabled
from ..runtime.live import DROP_POLICIES, DROP_REASONS, FrameAssembler
from ..runtime.predictor import BasePredictor, EmbodiedPredictor
from ..runtime.stream_runner import class_names, detection_records
from ..visualization import draw_instances, map_picture
from ..vocabulary import config_vocabulary, vocabulary_from_args
from .messages import (
    POSE_TYPES,
    camera_info_matrix,
    decode_color,
    decode_depth,
    detection_2d_array,
    detections_json,
    image_message,
    object_markers,
    occupancy_grid,
    pose_of,
    stamp_ns,
    time_of,
)

__all__ = ["DeticMemoryNode", "PARAMETERS", "INPUT_QOS"]

INPUT_QOS = {"SENSOR_DATA": qos_profile_sensor_data, "DEFAULT": QoSProfile(depth=10),
             "SYSTEM_DEFAULT": qos_profile_system_default}
POSE_MESSAGES = {"odometry": Odometry, "pose": PoseStamped, "pose_with_covariance": PoseWithCovarianceStamped}
MAP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

# name: (default, description); an empty list's type is given by the third entry
PARAMETERS = {
    "config_file": ("", "the detector's config (a detic_memory config with MODEL.MEMORY)"),
    "weights": ("", "MODEL.WEIGHTS: the trained model (empty: the config's; '' in opts runs untrained)"),
    "opts": ([], "config overrides, KEY VALUE pairs as run_stream's trailing options", Parameter.Type.STRING_ARRAY),
    "stream_id": ("robot", "the memory the frames read and write (a place; with stream_per_camera, a prefix)"),
    "memory_path": ("", "memory file: loaded at start when it exists, saved on shutdown, ~/save_memory, autosaves"),
    "autosave_every": (0, "save the memory every N frames processed (0: never)"),
    "vocabulary": ("", "what to detect: comma-separated names or a built-in vocabulary (empty: the config's); "
                       "changing it re-encodes and takes effect from the next frame"),
    "clip_weights": ("", "CLIP weights file for the vocabulary and text queries (never downloaded)"),
    "pose_type": ("odometry", f"the pose input: one of {POSE_TYPES}"),
    "world_frame": ("map", "the fixed frame of the poses and of the map, markers and detections' world"),
    "camera_mount": ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "x y z qx qy qz qw: the camera's optical frame in the "
                     "pose's body frame (identity: the pose is the optical frame's)"),
    "pair_tolerance": (0.02, "seconds between a colour and a depth stamp that pair"),
    "max_pose_age": (0.1, "seconds of stamp time a pose is held beyond the last one (never extrapolated)"),
    "input_timeout": (1.0, "seconds (wall time) a frame waits for its depth, pose or CameraInfo while that input is "
                           "quiet, before it is dropped"),
    "depth_scale": (1000.0, "16UC1 depth units per metre (1000: millimetres, RealSense's)"),
    "input_qos": ("SENSOR_DATA", f"the inputs' QoS: one of {tuple(INPUT_QOS)} (as the RealSense driver names them)"),
    "color_transport": ("raw", "raw (color/image) or compressed (color/image/compressed)"),
    "drop_policy": ("latest", f"one of {DROP_POLICIES}: the newest complete frame when the model is slower than the "
                              "camera, or every frame in stamp order (bounded by queue_size)"),
    "queue_size": (10, "colour images waiting at most, per camera"),
    "frames_per_episode": (100, "the stream is cut into episodes of this many frames (as a bag's)"),
    "map_period": (1.0, "seconds between two ~/map, ~/semantic_map and ~/markers"),
    "publish_overlay": (False, "publish ~/overlay, each frame with its detections"),
    "cameras": ([], "camera namespaces, e.g. [front, rear] (empty: one camera, no namespace)",
                Parameter.Type.STRING_ARRAY),
    "stream_per_camera": (False, "each camera writes its own memory (stream_id/<camera>) instead of the robot's one"),
}


def _vision_msgs():
    """``vision_msgs.msg`` where it is importable (a robot's ROS 2 install), else None (it is not on PyPI)."""
    try:
        import vision_msgs.msg
    except ImportError:
        return None
    return vision_msgs.msg


class DeticMemoryNode(Node):
    """The node (see the module's documentation); ``shutdown()`` stops the worker and saves the memory."""

    def __init__(self, node_name: str = "detic_memory", **node_options):
        super().__init__(node_name, **node_options)
        for name, spec in PARAMETERS.items():
            default, description = spec[0], spec[1]
            descriptor = ParameterDescriptor(description=description)
            if len(spec) > 2:  # an empty list: its type named
                self.declare_parameter(name, spec[2], descriptor)
            else:
                self.declare_parameter(name, default, descriptor)
        p = self._params = {name: self._param(name) for name in PARAMETERS}
        self._check(p)
        self.get_logger().info(f"inputs with QoS {p['input_qos']}, poses from {p['pose_type']}, drop policy "
                               f"{p['drop_policy']}")
        opts = list(p["opts"]) + (["MODEL.WEIGHTS", p["weights"]] if p["weights"] else [])
        self.cfg = load_config(p["config_file"], opts)
        # every torch computation of the node (the model built, run, saved; the vocabulary encoded) happens in the
        # worker thread: torch's CPU threads form one OpenMP team per calling thread, and a second team (the
        # model built here, run there) made each frame about 40 % slower on 2 cores
        self._ready, self._initialised = threading.Event(), threading.Event()  # built; __init__ done
        self._build_error: Optional[BaseException] = None
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name="detic_memory worker", daemon=True)
        self._worker.start()
        self._ready.wait()
        if self._build_error is not None:
            self._worker.join()
            raise self._build_error
        self.names = class_names(self.predictor)
        self.cameras = list(p["cameras"]) or [""]
        self._lock = threading.Lock()  # the assemblers, between the callbacks and the worker
        self._wake = threading.Event()
        self.incompatible_publishers = 0  # publishers found on an input whose QoS cannot reach the node
        self.assemblers: Dict[str, FrameAssembler] = {}
        qos = INPUT_QOS[p["input_qos"]]
        for camera in self.cameras:
            self.assemblers[camera] = FrameAssembler(
                pair_tolerance=p["pair_tolerance"], max_pose_age=p["max_pose_age"],
                input_timeout=p["input_timeout"], drop_policy=p["drop_policy"],
                queue_size=p["queue_size"], camera_mount=tuple(p["camera_mount"]), camera=camera)
            prefix = f"{camera}/" if camera else ""
            compressed = p["color_transport"] == "compressed"
            color = prefix + ("color/image/compressed" if compressed else "color/image")
            self._subscribe(CompressedImage if compressed else Image, color,
                            lambda m, c=camera, z=compressed: self._on_color(c, m, z), qos)
            self._subscribe(Image, prefix + "depth/image", lambda m, c=camera: self._on_depth(c, m), qos)
            self._subscribe(CameraInfo, prefix + "color/camera_info", lambda m, c=camera: self._on_info(c, m), qos)
            self._subscribe(POSE_MESSAGES[p["pose_type"]], prefix + "pose", lambda m, c=camera: self._on_pose(c, m),
                            qos)
        self.pub_detections = self.create_publisher(String, "~/detections", 10)
        self.vision_msgs = _vision_msgs()
        self.pub_detections_2d = None
        if self.vision_msgs is not None:  # a ROS 2 install's vision_msgs: the standard message as well
            self.pub_detections_2d = self.create_publisher(self.vision_msgs.Detection2DArray, "~/detections_2d", 10)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", 10)
        self.pub_map = self.create_publisher(OccupancyGrid, "~/map", MAP_QOS)
        self.pub_semantic_map = self.create_publisher(Image, "~/semantic_map", MAP_QOS)
        self.pub_overlay = self.create_publisher(Image, "~/overlay", 10)
        self.pub_query = self.create_publisher(String, "~/query_result", 10)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # the services wait for the worker (at most the frame in progress and the save): under the single-threaded
        # executor of python -m detic_memory.ros2 the inputs queue meanwhile, in DDS; a group of their own, so that a
        # multi-threaded executor a user spins the node in runs the callbacks that store messages meanwhile
        services = MutuallyExclusiveCallbackGroup()
        self.create_service(Trigger, "~/save_memory", self._on_save, callback_group=services)
        self.create_service(Trigger, "~/reset", self._on_reset, callback_group=services)
        self.create_subscription(String, "~/query", self._on_query, 10)
        self.add_on_set_parameters_callback(self._on_parameters)
        self.processed = 0
        self.latencies: Deque[float] = collections.deque(maxlen=1000)  # a frame's stamp to its detections published
        self.model_seconds: Deque[float] = collections.deque(maxlen=1000)  # the predictor's call, a frame
        self._requests: List = []  # work for the worker: ("vocabulary", names), ("query", text), ("save"/"reset")
        self._highlight: List[int] = []
        self._last_map = 0.0
        self._last_diagnostics = 0.0
        self._saved_at_stop: Optional[str] = None
        self._initialised.set()

    # ------------------------------------------------------------------------------------------------ parameters
    def _param(self, name):
        value = self._value(name)
        default = PARAMETERS[name][0]
        return list(value) if isinstance(default, list) and value is not None else (default if value is None else value)

    def _value(self, name):
        from rclpy.exceptions import ParameterUninitializedException

        try:
            return self.get_parameter(name).value
        except ParameterUninitializedException:  # a typed parameter without a value: its default
            return None

    @staticmethod
    def _check(p) -> None:
        for name, choices in (("pose_type", POSE_TYPES), ("input_qos", tuple(INPUT_QOS)),
                              ("color_transport", ("raw", "compressed")), ("drop_policy", DROP_POLICIES)):
            if p[name] not in choices:
                raise ValueError(f"parameter {name} {p[name]!r}: expected one of {choices}")
        if p["pose_type"] == "tf":
            try:
                import tf2_ros  # noqa: F401
            except ImportError:
                raise ValueError("parameter pose_type 'tf' needs tf2_ros, which this ROS 2 Python has not: use "
                                 f"{[t for t in POSE_TYPES if t != 'tf']} (a pose topic), or run on a ROS 2 install "
                                 "with tf2_ros") from None
            raise ValueError("parameter pose_type 'tf' is not served by this node yet: publish the camera's pose on "
                             "a pose topic (e.g. a SLAM's odometry) and use pose_type odometry")
        if not p["config_file"]:
            raise ValueError("parameter config_file is empty: name the detector's config (a detic_memory config)")
        if len(p["opts"]) % 2:
            raise ValueError(f"parameter opts {p['opts']}: KEY VALUE pairs (an even number of strings)")
        if len(p["camera_mount"]) != 7:
            raise ValueError(f"parameter camera_mount {p['camera_mount']}: 7 numbers x y z qx qy qz qw")

    def _vocabulary(self, text: str):
        args = SimpleNamespace(vocabulary=text, vocabulary_file=None, vocabulary_embeddings=None,
                               clip_weights=self._params["clip_weights"] or None, prompt="a {}", embedding_cache=None)
        return vocabulary_from_args(self.cfg, args)

    def _on_parameters(self, parameters) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == "vocabulary":
                self._request(("vocabulary", parameter.value))
            elif parameter.name in PARAMETERS:
                return SetParametersResult(successful=False, reason=f"{parameter.name} is read at start only")
        return SetParametersResult(successful=True)

    def _request(self, request) -> None:
        with self._lock:
            self._requests.append(request)
        self._wake.set()

    # ------------------------------------------------------------------------------------------------ callbacks
    def _subscribe(self, message_type, topic: str, callback, qos) -> None:
        """An input subscription that warns when a publisher's QoS cannot reach it (DDS delivers nothing then)."""
        events = SubscriptionEventCallbacks(incompatible_qos=lambda event, t=topic: self._on_incompatible(t, event))
        self.create_subscription(message_type, topic, callback, qos, event_callbacks=events)

    def _on_incompatible(self, topic: str, event) -> None:
        with self._lock:
            self.incompatible_publishers += 1
        name = self.resolve_topic_name(topic)
        policy = qos_policy_name_from_kind(event.last_policy_kind)
        self.get_logger().warning(
            f"a publisher on {name} offers a QoS that input_qos {self._params['input_qos']} cannot receive "
            f"({policy}): nothing arrives from it. A best-effort camera driver needs input_qos SENSOR_DATA; a "
            "reliable one works with any", throttle_duration_sec=5.0)

    def _stored(self, camera: str, what: str, store) -> None:
        """Run ``store`` (decode and keep a message) under the lock; a message that cannot be used is counted and
        warned about (throttled), never raised into the executor."""
        with self._lock:
            try:
                store(self.assemblers[camera])
            except Exception as error:  # a bad message: an unknown encoding, a wrong size, a non-finite pose
                if what != "pose":  # add_pose counts its own
                    self.assemblers[camera].bad_message()
                self.get_logger().warning(f"{camera + ': ' if camera else ''}{what}: {error}", throttle_duration_sec=5.0)
        self._wake.set()

    def _on_color(self, camera: str, msg, compressed: bool) -> None:
        self._stored(camera, "colour image", lambda a: a.add_color(
            stamp_ns(msg.header.stamp), msg.header.frame_id, decode_color(msg, compressed, "colour image")))

    def _on_depth(self, camera: str, msg) -> None:
        scale = float(self._params["depth_scale"])
        self._stored(camera, "depth image", lambda a: a.add_depth(stamp_ns(msg.header.stamp),
                                                                  decode_depth(msg, scale, "depth image")))

    def _on_info(self, camera: str, msg) -> None:
        def store(a):
            K, width, height = camera_info_matrix(msg)
            a.set_camera_info(K, width, height)

        self._stored(camera, "camera info", store)

    def _on_pose(self, camera: str, msg) -> None:
        stamp, _, position, quaternion = pose_of(msg, self._params["pose_type"])
        self._stored(camera, "pose", lambda a: a.add_pose(stamp, position, quaternion))

    def _on_query(self, msg) -> None:
        self._request(("query", msg.data))

    def _on_save(self, request, response):
        done = threading.Event()
        self._request(("save", done))
        response.success = done.wait(60.0)
        response.message = (f"saved {self._params['memory_path']}" if response.success else "the save timed out") \
            if self._params["memory_path"] else "no memory_path parameter: nothing saved"
        response.success = response.success and bool(self._params["memory_path"])
        return response

    def _on_reset(self, request, response):
        done = threading.Event()
        self._request(("reset", done))
        response.success = done.wait(60.0)
        response.message = "memory reset" if response.success else "the reset timed out"
        return response

    # ------------------------------------------------------------------------------------------------ worker
    def _build(self) -> None:
        """The detector (and the vocabulary, the memory of an earlier visit): in the worker thread."""
        p = self._params
        self.vocabulary = self._vocabulary(p["vocabulary"]) if p["vocabulary"] else None
        self.predictor = EmbodiedPredictor(self.cfg) if memory_enabled(self.cfg) else BasePredictor(self.cfg)
        if self.vocabulary is not None:
            self.predictor.set_vocabulary(self.vocabulary)
        self.has_memory = isinstance(self.predictor, EmbodiedPredictor)
        if self.has_memory and p["memory_path"] and os.path.isfile(p["memory_path"]):
            loaded = self.predictor.load_memory(p["memory_path"])
            self.get_logger().info(f"memory of {loaded} loaded from {p['memory_path']}")

    def _work(self) -> None:
        try:
            self._build()
        except BaseException as error:  # raised again by __init__, in the thread that made the node
            self._build_error = error
            return
        finally:
            self._ready.set()
        self._initialised.wait()
        while not self._stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            try:
                self._serve_requests()
                with self._lock:
                    frames = [f for a in self.assemblers.values() for f in a.take()]
                    problems = [(a.camera, a.problems.popleft()) for a in self.assemblers.values()
                                for _ in range(len(a.problems))]
                for camera, problem in problems:
                    self.get_logger().warning(f"{camera + ': ' if camera else ''}{problem}", throttle_duration_sec=5.0)
                if frames:
                    self._process(frames)
                now = time.monotonic()
                if self.has_memory and now - self._last_map >= float(self._params["map_period"]):
                    self._last_map = now
                    self.publish_map()
                if now - self._last_diagnostics >= 1.0:
                    self._last_diagnostics = now
                    self.publish_diagnostics()
            except Exception as error:  # the node keeps running: the error is logged, the frame lost
                self.get_logger().error(f"worker: {type(error).__name__}: {error}")
        self._saved_at_stop = self.save_memory()  # in this thread too

    def _stream_of(self, camera: str) -> str:
        sid = self._params["stream_id"]
        return f"{sid}/{camera}" if self._params["stream_per_camera"] and camera else sid

    def _process(self, frames) -> None:
        """The frames through the model: one camera's frames one after another, in stamp order (each reads what the
        one before wrote); the cameras' frames of one round in one batch (simultaneous views)."""
        by_camera: Dict[str, list] = {}
        for frame in frames:
            by_camera.setdefault(frame.camera, []).append(frame)
        rounds = max(len(v) for v in by_camera.values())
        for k in range(rounds):
            self._run([v[k] for v in by_camera.values() if k < len(v)])

    def _run(self, frames) -> None:
        n = int(self._params["frames_per_episode"])
        calls = [dict(rgb=f.rgb, depth=f.depth, intrinsics=f.intrinsics, pose=f.pose, stream_id=self._stream_of(f.camera),
                      episode_id=f.index // n) for f in frames]
        start = time.perf_counter()
        outputs = [self.predictor(**calls[0])] if len(calls) == 1 else self.predictor.batch(calls)
        self.model_seconds.append((time.perf_counter() - start) / len(calls))
        for frame, instances in zip(frames, outputs):
            instances = instances.to("cpu")
            _, _, _, records = detection_records(instances, {})
            header = Header(stamp=time_of(frame.stamp), frame_id=frame.frame_id)
            self.pub_detections.publish(String(data=detections_json(frame.stamp, frame.frame_id, records, self.names)))
            if self.pub_detections_2d is not None:
                self.pub_detections_2d.publish(detection_2d_array(records, self.names, header, self.vision_msgs))
            self.processed += 1
            self.latencies.append(time.time() - frame.stamp / 1e9)
            if self._params["publish_overlay"]:
                picture = draw_instances(frame.rgb, instances, self.names, min_score=self._min_score())
                self.pub_overlay.publish(image_message(picture, header))
            every = int(self._params["autosave_every"])
            if every and self.processed % every == 0:
                self.save_memory()

    def _min_score(self) -> float:
        return float(self.cfg.MODEL.MEMORY.SCORE_THRESH) if self.has_memory else 0.3

    def _serve_requests(self) -> None:
        with self._lock:
            requests, self._requests = self._requests, []
        for kind, value in requests:
            if kind == "vocabulary":
                try:
                    vocabulary = self._vocabulary(value) if value else None
                except Exception as error:
                    self.get_logger().error(f"vocabulary {value!r}: {error}")
                    continue
                if vocabulary is not None:
                    self.predictor.set_vocabulary(vocabulary)
                    self.vocabulary = vocabulary
                    self.names = class_names(self.predictor)
                    self.get_logger().info(f"vocabulary of {len(vocabulary)} classes from the next frame")
            elif kind == "query":
                self.pub_query.publish(String(data=self._answer(value)))
            elif kind == "save":
                if self._params["memory_path"]:
                    self.save_memory()
                value.set()
            elif kind == "reset":
                if self.has_memory:
                    self.predictor.reset()
                value.set()

    def _answer(self, text: str) -> str:
        """The JSON answer to a query (``tools/query_memory.py --json``'s): over the run-time vocabulary, else the
        config's, as that tool reads it."""
        try:
            if not self.has_memory or not has_semantic_map(self.predictor):
                raise ValueError("the model has no object memory to ask")
            streams = list(self.predictor.memory_store.stream_ids)
            vocabulary = self.vocabulary if self.vocabulary is not None else config_vocabulary(self.cfg)
            name = text[len("class:"):].strip() if text.startswith("class:") else None
            answer = answer_query(self.predictor, streams, vocabulary, text=None if name is not None else text,
                                  class_name=name, clip_weights=self._params["clip_weights"] or None)
            self._highlight = [o["id"] for result in answer["streams"].values() for o in result["objects"][:1]]
            return json.dumps(answer)
        except Exception as error:
            return json.dumps({"query": text, "error": str(error)})

    # ------------------------------------------------------------------------------------------------ outputs
    def publish_map(self) -> None:
        sid = self._params["stream_id"]
        if not has_semantic_map(self.predictor) or sid not in self.predictor.memory_store:
            return
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=self._params["world_frame"])
        smap = memory_semantic_map(self.predictor, sid, self.vocabulary)
        if len(smap.cells) == 0:
            return
        self.pub_map.publish(occupancy_grid(smap, header))
        drawn = stream_cell_classes(self.predictor, sid)
        if drawn is not None:
            picture = map_picture(*drawn, self.names, float(self.predictor.cfg.MODEL.MEMORY.CELL_SIZE))
            self.pub_semantic_map.publish(image_message(picture, header))
        self.pub_markers.publish(object_markers(smap, header, 2.0 * float(self._params["map_period"]),
                                                self._highlight))

    def counts(self) -> Dict[str, int]:
        """Frames received, processed and dropped (by reason), over every camera."""
        with self._lock:
            out = {"received": sum(a.received["color"] for a in self.assemblers.values()),
                   "processed": self.processed,
                   "pending": sum(a.pending for a in self.assemblers.values()),
                   "incompatible_publishers": self.incompatible_publishers}
            for reason in DROP_REASONS:
                out[f"dropped_{reason}"] = sum(a.dropped[reason] for a in self.assemblers.values())
        return out

    def publish_diagnostics(self) -> None:
        values = self.counts()
        if self.latencies:
            values["latency_p50_ms"] = round(1e3 * statistics.median(self.latencies), 1)
            values["latency_p95_ms"] = round(1e3 * float(np.percentile(self.latencies, 95)), 1)
            values["model_p50_ms"] = round(1e3 * statistics.median(self.model_seconds), 1)
        if self.has_memory:
            values["memory_cells"] = sum(self.predictor.memory_store.get(s).num_cells
                                         for s in self.predictor.memory_store.stream_ids)
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=f"{self.get_name()}: embodied detector",
                                  message="running", hardware_id=self.get_name(),
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.pub_diagnostics.publish(array)

    def save_memory(self) -> Optional[str]:
        """The memory to ``memory_path``, atomically (the predictor's save); its path, or None without one."""
        path = self._params["memory_path"]
        if not (self.has_memory and path):
            return None
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.predictor.save_memory(path)
        return path

    def drain(self, timeout: float = 30.0) -> None:
        """Wait until no frame waits and every frame taken is processed (tests and players: the last frames
        decided)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                taken = sum(a.taken for a in self.assemblers.values())
                waiting = sum(a.pending for a in self.assemblers.values()) or self._requests
            if not waiting and self.processed == taken:
                return
            self._wake.set()
            time.sleep(0.05)

    def shutdown(self) -> None:
        """Stop the worker after the frame in progress and save the memory (``memory_path``)."""
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=60.0)
        saved = self._saved_at_stop if not self._worker.is_alive() else self.save_memory()
        if saved:
            self.get_logger().info(f"memory saved to {saved}")
