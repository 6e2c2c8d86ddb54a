"""Export the walk of one scene of a synthetic split as a robot's recording: a ROS 1 bag, or a ROS 2 bag (sqlite3
or MCAP storage), with the topics and TF tree of a RealSense camera on a mobile base.

Formats (``fmt``) and what ``output`` is:

``rosbag``   a ROS 1 ``.bag`` file (ROS 1 Noetic message types);
``rosbag2``  a ROS 2 bag folder (``metadata.yaml`` and ``<name>.db3``; ROS 2 Humble message types);
``mcap``     a ROS 2 bag folder with MCAP storage (``metadata.yaml`` and ``<name>.mcap``), or, where ``output`` ends
             with ``.mcap``, that standalone MCAP file. The ``.mcap`` inside a folder is a standalone MCAP file too:
             copied out, ``rosbags`` (``AnyReader([Path("walk.mcap")])``) and the MCAP tools read it as it is.

Topics (the RealSense driver's names; colour and depth of a frame carry the same stamp, plus ``depth_offset``)::

    /camera/color/image_raw                   sensor_msgs/Image rgb8            (color="raw")
    /camera/color/image_raw/compressed        sensor_msgs/CompressedImage       (color="jpeg": "rgb8; jpeg compressed
                                                                                bgr8", color="png": "rgb8; png
                                                                                compressed bgr8")
    /camera/aligned_depth_to_color/image_raw  sensor_msgs/Image 16UC1 millimetres (no return 0) or 32FC1 metres
                                              (no return NaN)
    /camera/color/camera_info                 sensor_msgs/CameraInfo: K, P = [K | 0], plumb_bob, D = 0, R = I
    /tf_static                                base_link -> camera_link (CAMERA_MOUNT), camera_link ->
                                              camera_color_optical_frame (REP 103's optical rotation); once, latched
    /tf                                       map -> odom (MAP_TO_ODOM, constant) at 1 Hz; odom -> base_link at twice
                                              the camera rate: at each camera stamp and halfway between two
                                              (translation linear, rotation slerp)
    /pose                                     geometry_msgs/PoseStamped, frame map: base_link    (pose_topic=True)
    /odom                                     nav_msgs/Odometry, frame odom, child base_link,    (pose_topic=True)
                                              at the odometry's stamps (twist: forward differences, base_link axes)

Both images have frame_id ``camera_color_optical_frame``. At each camera stamp map -> odom -> base_link ->
camera_link -> camera_color_optical_frame composes to the walk's pose (camera-to-world, OpenCV camera, z-up world
= map): base_link takes up whatever of the walk's camera height and pitch the fixed mount does not.

The ground truth, in the project's format (``annotations.json``), goes inside a bag folder
(``<folder>/annotations.json``) and beside a bag file (``walk.bag`` / ``walk.mcap`` -> ``walk.annotations.json``);
see :func:`ground_truth_path`. Its images are the frames in stamp order; each has ``stamp_ns`` (the colour image's
header stamp, integer nanoseconds) and names ``<colour topic>/<sec>.<nanosec>`` / ``<depth topic>/<sec>.<nanosec>``
(topics without their leading slash) for ``file_name`` / ``depth_file_name``: there are no image files.
"""
import io
import os
import shutil
import tempfile
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation, Slerp

from detic_memory.data.converters.conventions import matrix_to_quat_xyzw
from detic_memory.data.format import EmbodiedCocoWriter, load_json, read_depth, read_rgb
from detic_memory.data.streams.rosbag import ground_truth_file

from .export_tum import scene_frames

__all__ = ["export_rosbag", "ground_truth_path", "check_output", "FORMATS", "COLOR_ENCODINGS", "DEPTH_ENCODINGS",
           "CAMERA_MOUNT", "MAP_TO_ODOM", "OPTICAL_ROTATION", "TOPICS", "FRAMES"]

FORMATS = ("rosbag", "rosbag2", "mcap")
COLOR_ENCODINGS = ("raw", "jpeg", "png")
DEPTH_ENCODINGS = ("16UC1", "32FC1")

TOPICS = {
    "color": "/camera/color/image_raw",
    "color_compressed": "/camera/color/image_raw/compressed",
    "depth": "/camera/aligned_depth_to_color/image_raw",
    "camera_info": "/camera/color/camera_info",
    "tf": "/tf",
    "tf_static": "/tf_static",
    "pose": "/pose",
    "odom": "/odom",
}
FRAMES = {"map": "map", "odom": "odom", "base": "base_link", "camera": "camera_link",
          "optical": "camera_color_optical_frame"}
COMPRESSED_FORMATS = {"jpeg": "rgb8; jpeg compressed bgr8", "png": "rgb8; png compressed bgr8"}


def _transform(xyz, rotation: Rotation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation.as_matrix()
    T[:3, 3] = xyz
    return T


# base_link -> camera_link: the camera 0.1 m ahead of the base's origin, 1.2 m up, level and facing forward
CAMERA_MOUNT = _transform((0.1, 0.0, 1.2), Rotation.identity())
# camera_link (x forward, y left, z up) -> camera_color_optical_frame (x right, y down, z forward), REP 103:
# the optical frame's axes, in camera_link coordinates, are its columns
OPTICAL_ROTATION = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# map -> odom: where odometry started, in the map (0.5 m, 0.3 m, 10 degrees about z)
MAP_TO_ODOM = _transform((0.5, 0.3, 0.0), Rotation.from_euler("z", 10.0, degrees=True))

MAP_TO_ODOM_RATE = 1.0  # Hz
DEFAULT_START = 1_700_000_000.0  # seconds; ROS time 0 means "latest" to a TF lookup


def ground_truth_path(output: str) -> str:
    """Where :func:`export_rosbag` writes the ground truth of the bag ``output``: where the plugin's reader looks for
    it (:func:`detic_memory.data.streams.rosbag.ground_truth_file`)."""
    return ground_truth_file(output)


def check_output(output: str, fmt: str) -> None:
    """Raise ValueError / FileExistsError where ``output`` cannot be a new bag of format ``fmt``."""
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    ext = os.path.splitext(os.path.normpath(output))[1]
    if fmt == "rosbag" and ext != ".bag":
        raise ValueError(f"{output}: a ROS 1 bag is a .bag file; name it <name>.bag")
    if fmt == "rosbag2" and ext in (".bag", ".db3", ".mcap"):
        raise ValueError(f"{output}: a ROS 2 bag (sqlite3) is a folder; give its name without {ext}")
    if fmt == "mcap" and ext in (".bag", ".db3"):
        raise ValueError(f"{output}: an MCAP bag is a folder, or a file <name>.mcap; not {ext}")
    for path in (output, ground_truth_path(output)):
        if os.path.lexists(path):
            raise FileExistsError(f"{path} exists already; a bag is written new (remove it first)")


def odometry_poses(camera_poses: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """odom -> base_link of N camera poses (N x 4 x 4 camera-to-map): at the camera stamps (N x 4 x 4, exact) and
    halfway between consecutive ones (N-1 x 4 x 4: translation the mean, rotation the slerp at 0.5)."""
    camera_to_base = CAMERA_MOUNT.copy()
    camera_to_base[:3, :3] = CAMERA_MOUNT[:3, :3] @ OPTICAL_ROTATION  # base_link -> optical frame
    at = np.linalg.inv(MAP_TO_ODOM) @ camera_poses @ np.linalg.inv(camera_to_base)
    n = len(at)
    half = np.repeat(np.eye(4)[None], max(n - 1, 0), axis=0)
    if n > 1:
        half[:, :3, 3] = 0.5 * (at[:-1, :3, 3] + at[1:, :3, 3])
        half[:, :3, :3] = Slerp(np.arange(n), Rotation.from_matrix(at[:, :3, :3]))(np.arange(n - 1) + 0.5).as_matrix()
    return at, half


def _twists(stamps_ns: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(M x 6) linear and angular velocity of base_link in its own axes: forward differences (the last sample
    repeats the one before; a single sample is at rest)."""
    out = np.zeros((len(poses), 6))
    if len(poses) < 2:
        return out
    dt = (np.diff(stamps_ns) * 1e-9)[:, None]
    R = poses[:, :3, :3]
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_i^T R_{i+1}
    out[:-1, :3] = np.einsum("nji,nj->ni", R[:-1], np.diff(poses[:, :3, 3], axis=0)) / dt
    out[:-1, 3:] = Rotation.from_matrix(rel).as_rotvec() / dt
    out[-1] = out[-2]
    return out


class _Messages:
    """Message builders for one typestore (ROS 1 Noetic or ROS 2 Humble: header seq, CameraInfo's field case)."""

    def __init__(self, ros1: bool):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # ROS 1 Noetic's store lacks it
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.T = self.store.types
        self.seq: Dict[str, int] = {}

    def serialize(self, msg) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msg.__msgtype__))
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))

    def header(self, stamp_ns: int, frame_id: str, counter: str):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                      nanosec=int(stamp_ns % 1_000_000_000))
        if not self.ros1:
            return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
        seq = self.seq.get(counter, 0)
        self.seq[counter] = seq + 1
        return self.T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)

    def _vector(self, xyz):
        return self.T["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))

    def _quaternion(self, q):
        return self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def _pose(self, T):
        p = T[:3, 3]
        return self.T["geometry_msgs/msg/Pose"](position=self.T["geometry_msgs/msg/Point"](
            x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=self._quaternion(matrix_to_quat_xyzw(T[:3, :3])))

    def tf(self, topic: str, stamp_ns: int, transforms: Sequence[Tuple[str, str, np.ndarray]]):
        """A TFMessage of (parent, child, 4 x 4 child-to-parent) transforms."""
        return self.T["tf2_msgs/msg/TFMessage"](transforms=[self.T["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp_ns, parent, topic), child_frame_id=child,
            transform=self.T["geometry_msgs/msg/Transform"](translation=self._vector(T[:3, 3]),
                                                            rotation=self._quaternion(matrix_to_quat_xyzw(T[:3, :3]))))
            for parent, child, T in transforms])

    def image(self, topic: str, stamp_ns: int, array: np.ndarray, encoding: str):
        h, w = array.shape[:2]
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return self.T["sensor_msgs/msg/Image"](header=self.header(stamp_ns, FRAMES["optical"], topic), height=h,
                                               width=w, encoding=encoding, is_bigendian=0, step=data.size // h,
                                               data=data)

    def compressed(self, topic: str, stamp_ns: int, data: bytes, fmt: str):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(stamp_ns, FRAMES["optical"], topic),
                                                         format=fmt, data=np.frombuffer(data, dtype=np.uint8))

    def camera_info(self, topic: str, stamp_ns: int, K: np.ndarray, width: int, height: int):
        P = np.concatenate([K, np.zeros((3, 1))], axis=1)
        arrays = {"D": np.zeros(5), "K": K.reshape(-1), "R": np.eye(3).reshape(-1), "P": P.reshape(-1)}
        if not self.ros1:
            arrays = {k.lower(): v for k, v in arrays.items()}
        roi = self.T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.T["sensor_msgs/msg/CameraInfo"](header=self.header(stamp_ns, FRAMES["optical"], topic),
                                                    height=int(height), width=int(width),
                                                    distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
                                                    **arrays)

    def pose_stamped(self, topic: str, stamp_ns: int, T: np.ndarray):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(stamp_ns, FRAMES["map"], topic),
                                                       pose=self._pose(T))

    def odometry(self, topic: str, stamp_ns: int, T: np.ndarray, twist: np.ndarray):
        zero = np.zeros(36)
        return self.T["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, FRAMES["odom"], topic), child_frame_id=FRAMES["base"],
            pose=self.T["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(T), covariance=zero),
            twist=self.T["geometry_msgs/msg/TwistWithCovariance"](twist=self.T["geometry_msgs/msg/Twist"](
                linear=self._vector(twist[:3]), angular=self._vector(twist[3:])), covariance=zero))


class _BagWriter:
    """One rosbags writer (ROS 1 or ROS 2, sqlite3 or MCAP) behind ``connection(topic, msgtype, latched)`` and
    ``write(connection, stamp_ns, msg)``."""

    def __init__(self, path: str, fmt: str, messages: _Messages):
        self.messages = messages
        if fmt == "rosbag":
            from rosbags.rosbag1 import Writer

            self.writer = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer(path, version=Writer.VERSION_LATEST, storage_plugin=plugin)
        self.writer.open()

    def connection(self, topic: str, msgtype: str, latched: bool = False):
        store = self.messages.store
        if self.messages.ros1:
            return self.writer.add_connection(topic, msgtype, typestore=store, latching=1 if latched else None)
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

        default = QosTime(0, 0)
        qos = Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
                  QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE, default, default,
                  QosLiveliness.AUTOMATIC, default, False)
        return self.writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=[qos])

    def write(self, connection, stamp_ns: int, msg) -> None:
        self.writer.write(connection, int(stamp_ns), self.messages.serialize(msg))

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.abort()


def _encode(rgb: np.ndarray, source: str, color: str) -> bytes:
    if color == "jpeg" and os.path.splitext(source)[1].lower() in (".jpg", ".jpeg"):
        with open(source, "rb") as f:  # the rendered JPEG as it is, not compressed twice
            return f.read()
    buf = io.BytesIO()
    if color == "jpeg":
        Image.fromarray(rgb).save(buf, format="JPEG", quality=95)
    else:
        Image.fromarray(rgb).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _depth_image(depth_m: np.ndarray, encoding: str) -> np.ndarray:
    """16UC1: little-endian uint16 millimetres, 0 where there is no return or the range does not fit (65.535 m);
    32FC1: little-endian float32 metres, NaN where there is no return."""
    valid = np.isfinite(depth_m) & (depth_m > 0)
    if encoding == "32FC1":
        return np.where(valid, depth_m, np.nan).astype("<f4")
    mm = np.round(np.where(valid, depth_m, 0.0).astype(np.float64) * 1000.0)
    return np.where(mm <= 65535, mm, 0).astype("<u2")


def export_rosbag(split_json: str, output: str, fmt: str = "rosbag", scene_id: Optional[str] = None,
                  rate: float = 10.0, color: str = "raw", depth: str = "16UC1", pose_topic: bool = False,
                  depth_offset: float = 0.0, start: float = DEFAULT_START) -> Dict:
    """Write one scene of the split ``split_json`` (default: its first scene) as the bag ``output`` of format
    ``fmt`` (see the module's documentation), and its ground truth at :func:`ground_truth_path`.

    Args:
        rate: camera frames per second (odometry at twice this, map -> odom at 1 Hz).
        color: "raw" (Image rgb8), "jpeg" or "png" (CompressedImage).
        depth: "16UC1" (millimetres) or "32FC1" (metres).
        pose_topic: also write /pose (PoseStamped of base_link in map) and /odom (Odometry of base_link in odom).
        depth_offset: seconds added to each depth image's stamp (colour and depth then pair by nearest stamp).
        start: the first frame's stamp, seconds since the epoch.

    Returns statistics: frames, scene_id, frames_per_episode, output, ground_truth, topics ({topic: count}).
    """
    if color not in COLOR_ENCODINGS:
        raise ValueError(f"color must be one of {COLOR_ENCODINGS}, got {color!r}")
    if depth not in DEPTH_ENCODINGS:
        raise ValueError(f"depth must be one of {DEPTH_ENCODINGS}, got {depth!r}")
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be a positive number of frames per second, got {rate!r}")
    if not (np.isfinite(start) and start > 0):
        raise ValueError(f"start must be a positive time in seconds (ROS time 0 means 'latest'), got {start!r}")
    if not np.isfinite(depth_offset) or abs(depth_offset) >= 0.5 / rate:
        raise ValueError(f"depth_offset must be less than half a frame period ({0.5 / rate} s) in size, got "
                         f"{depth_offset!r}")
    check_output(output, fmt)
    data = load_json(split_json)
    root = os.path.dirname(os.path.abspath(split_json))
    scene_id, frames, K = scene_frames(data, split_json, scene_id)
    n = len(frames)
    height, width = int(frames[0]["height"]), int(frames[0]["width"])

    start_ns = int(round(start * 1e9))
    camera_ns = start_ns + np.round(np.arange(n) * 1e9 / rate).astype(np.int64)
    half_ns = start_ns + np.round((np.arange(n - 1) + 0.5) * 1e9 / rate).astype(np.int64)
    depth_ns = camera_ns + int(round(depth_offset * 1e9))
    odom_ns = np.empty(2 * n - 1, dtype=np.int64)
    odom_ns[0::2], odom_ns[1::2] = camera_ns, half_ns
    at, half = odometry_poses(np.stack([np.asarray(im["pose"], dtype=np.float64) for im in frames]))
    odom = np.empty((2 * n - 1, 4, 4))
    odom[0::2], odom[1::2] = at, half
    map_odom_ns = start_ns + np.arange(int(np.ceil((camera_ns[-1] - start_ns) * 1e-9 * MAP_TO_ODOM_RATE)) + 1,
                                       dtype=np.int64) * int(round(1e9 / MAP_TO_ODOM_RATE))

    # every message as (stamp, order within a stamp, kind, index), written in stamp order
    kinds = [("tf_static", np.array([start_ns])), ("map_odom", map_odom_ns), ("odom_tf", odom_ns),
             ("camera_info", camera_ns), ("color", camera_ns), ("depth", depth_ns)]
    if pose_topic:
        kinds += [("odom", odom_ns), ("pose", camera_ns)]
    events = sorted((int(t), order, kind, i) for order, (kind, stamps) in enumerate(kinds)
                    for i, t in enumerate(stamps))

    messages = _Messages(ros1=fmt == "rosbag")
    standalone_mcap = fmt == "mcap" and output.endswith(".mcap")
    parent = os.path.dirname(os.path.abspath(output))
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".bag_", dir=parent) if standalone_mcap else None
    bag_path = os.path.join(staging, os.path.splitext(os.path.basename(output))[0]) if staging else output
    color_topic = TOPICS["color"] if color == "raw" else TOPICS["color_compressed"]
    counts = {}
    bag = None
    try:
        bag = _BagWriter(bag_path, fmt, messages)
        conns = {
            "tf_static": bag.connection(TOPICS["tf_static"], "tf2_msgs/msg/TFMessage", latched=True),
            "tf": bag.connection(TOPICS["tf"], "tf2_msgs/msg/TFMessage"),
            "camera_info": bag.connection(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo"),
            "color": bag.connection(color_topic, "sensor_msgs/msg/Image" if color == "raw"
                                    else "sensor_msgs/msg/CompressedImage"),
            "depth": bag.connection(TOPICS["depth"], "sensor_msgs/msg/Image"),
        }
        if pose_topic:
            conns["pose"] = bag.connection(TOPICS["pose"], "geometry_msgs/msg/PoseStamped")
            conns["odom"] = bag.connection(TOPICS["odom"], "nav_msgs/msg/Odometry")
        twists = _twists(odom_ns, odom) if pose_topic else None
        map_to_base = MAP_TO_ODOM @ at
        optical = _transform((0.0, 0.0, 0.0), Rotation.from_matrix(OPTICAL_ROTATION))
        for t, _, kind, i in events:
            if kind == "tf_static":
                conn, msg = conns["tf_static"], messages.tf(TOPICS["tf_static"], t, [
                    (FRAMES["base"], FRAMES["camera"], CAMERA_MOUNT),
                    (FRAMES["camera"], FRAMES["optical"], optical)])
            elif kind == "map_odom":
                conn, msg = conns["tf"], messages.tf(TOPICS["tf"], t, [(FRAMES["map"], FRAMES["odom"], MAP_TO_ODOM)])
            elif kind == "odom_tf":
                conn, msg = conns["tf"], messages.tf(TOPICS["tf"], t, [(FRAMES["odom"], FRAMES["base"], odom[i])])
            elif kind == "camera_info":
                conn, msg = conns["camera_info"], messages.camera_info(TOPICS["camera_info"], t, K, width, height)
            elif kind == "color":
                source = os.path.join(root, frames[i]["file_name"])
                rgb = read_rgb(source)
                conn = conns["color"]
                msg = (messages.image(color_topic, t, rgb, "rgb8") if color == "raw" else
                       messages.compressed(color_topic, t, _encode(rgb, source, color), COMPRESSED_FORMATS[color]))
            elif kind == "depth":
                im = frames[i]
                metres = read_depth(os.path.join(root, im["depth_file_name"]), float(im.get("depth_scale") or 1000.0))
                conn, msg = conns["depth"], messages.image(TOPICS["depth"], t, _depth_image(metres, depth), depth)
            elif kind == "odom":
                conn, msg = conns["odom"], messages.odometry(TOPICS["odom"], t, odom[i], twists[i])
            else:  # pose
                conn, msg = conns["pose"], messages.pose_stamped(TOPICS["pose"], t, map_to_base[i])
            bag.write(conn, t, msg)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
        bag.close()
        bag = None
        if standalone_mcap:
            os.replace(os.path.join(bag_path, os.path.basename(bag_path) + ".mcap"), output)
    except BaseException:  # no half-written bag is left behind
        if bag is not None:
            bag.abort()
        if os.path.isdir(output):
            shutil.rmtree(output, ignore_errors=True)
        elif os.path.lexists(output):
            os.remove(output)
        raise
    finally:
        if staging:
            shutil.rmtree(staging, ignore_errors=True)

    gt = ground_truth_path(output)
    _write_ground_truth(gt, data, frames, K, camera_ns, scene_id, color_topic, split_json, fmt, color, depth)
    return {"frames": n, "scene_id": scene_id, "frames_per_episode": 1 + max(im["frame_index"] for im in frames),
            "output": output, "ground_truth": gt, "topics": counts}


def _stamp_text(t: int) -> str:
    return f"{t // 1_000_000_000}.{t % 1_000_000_000:09d}"


def _write_ground_truth(path, data, frames, K, camera_ns, scene_id, color_topic, split_json, fmt, color, depth):
    anns_by_image: Dict[int, list] = {}
    for a in data.get("annotations", []):
        anns_by_image.setdefault(a["image_id"], []).append(a)
    writer = EmbodiedCocoWriter(
        [c["name"] for c in sorted(data["categories"], key=lambda c: c["id"])],
        info={"info": {"description": f"{scene_id} of {split_json}, as a {fmt} recording"},
              "embedding_file": data.get("embedding_file", "mp3d_clip.npy"),
              "recording": {"format": fmt, "color_topic": color_topic, "depth_topic": TOPICS["depth"],
                            "camera_info_topic": TOPICS["camera_info"], "color": color, "depth": depth,
                            "world_frame": FRAMES["map"], "camera_frame": FRAMES["optical"]}})
    frames_per_episode = 1 + max(im["frame_index"] for im in frames)
    depth_scale = 1000.0 if depth == "16UC1" else 1.0
    for n, (im, t) in enumerate(zip(frames, camera_ns)):
        stamp = _stamp_text(int(t))
        image_id = writer.add_image(f"{color_topic.lstrip('/')}/{stamp}", f"{TOPICS['depth'].lstrip('/')}/{stamp}",
                                    im["height"], im["width"], K, np.asarray(im["pose"], dtype=np.float64), scene_id,
                                    n // frames_per_episode, n % frames_per_episode, depth_scale, stamp_ns=int(t))
        for a in anns_by_image.get(im["id"], []):
            extra = {k: v for k, v in a.items() if k not in ("id", "image_id", "category_id", "bbox", "segmentation",
                                                             "area", "iscrowd")}
            writer.add_annotation(image_id, a["category_id"], a["bbox"], a.get("segmentation"), a.get("area"), **extra)
    writer.save(path)
