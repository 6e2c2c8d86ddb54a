"""ROS bags as streams (detic_memory.data.streams.rosbag through open_stream): bags written here with rosbags' own writers
(ROS 1, ROS 2 sqlite3, ROS 2 MCAP, a standalone .mcap) from a few hand-made frames: a wall at a known depth seen by
a camera on a known path, the truth computed by hand."""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from detic_memory.data.converters.conventions import matrix_to_quat_xyzw
from detic_memory.data.format import load_json
from detic_memory.data.streams import open_stream
from detic_memory.data.streams.rosbag import BagError, BagStream, image_header

from helpers import REPO, load_tool

S = 1_000_000_000  # ns per second
T0 = 1_700_000_000 * S  # the walk's start (header stamps)
W, H = 16, 12
K = np.array([[10.0, 0.0, 7.5], [0.0, 11.0, 5.5], [0.0, 0.0, 1.0]])
FRAMES = 5
PERIOD = S // 10  # 10 Hz
OFFSET = S // 40  # images at 25 ms past the TF grid: every pose is interpolated
OPTICAL = "camera_color_optical_frame"


# the walk, by hand: base_link moves along odom's x at 0.5 m/s and turns about z at 0.1 rad/s from T0; map -> odom a
# constant turn of 30 degrees and (1, 2, 0); the camera 1.2 m up, 0.1 m ahead, pitched 10 degrees down
def rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def rigid(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


MAP_ODOM = rigid(rot(2, np.radians(30)), [1.0, 2.0, 0.0])
BASE_CAMERA_LINK = rigid(rot(1, np.radians(10)), [0.1, 0.0, 1.2])
LINK_OPTICAL = rigid(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])


def odom_base(t_ns):
    dt = (t_ns - T0) / S
    return rigid(rot(2, 0.1 * dt), [0.5 * dt, 0.0, 0.0])


def camera_pose(t_ns, world="map"):
    T = odom_base(t_ns) @ BASE_CAMERA_LINK @ LINK_OPTICAL
    return MAP_ODOM @ T if world == "map" else T


def image_stamp(k):
    return T0 + OFFSET + k * PERIOD


def rgb_of(k):
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([xx * 15, yy * 20, np.full_like(xx, 40 * k + 10)], -1).astype(np.uint8)


def depth_of(k):  # the wall at 2 m + 0.1 m per frame; pixel (0, 0) no return
    d = np.full((H, W), 2.0 + 0.1 * k)
    d[0, 0] = 0.0
    return d


class BagWriter:
    """One bag of the walk in ``fmt``: ros1 (.bag), sqlite3 / mcap (ROS 2 folders), mcap-file / sqlite3-file (the
    storage file alone, without its folder's metadata.yaml)."""

    def __init__(self, path, fmt):
        from rosbags.typesys import Stores, get_typestore

        self.fmt, self.ros1 = fmt, fmt == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.ts.types:  # not in rosbags' ROS 1 store: its definition
            from rosbags.typesys import get_types_from_msg

            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                "tf2_msgs/msg/TFMessage"))
        self.final = Path(path)
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.writer = Writer(self.final)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            self.folder = self.final.with_suffix("") if fmt.endswith("-file") else self.final
            plugin = StoragePlugin.SQLITE3 if fmt.startswith("sqlite3") else StoragePlugin.MCAP
            self.writer = Writer(self.folder, version=9, storage_plugin=plugin)
        self.writer.open()
        self.conns = {}

    def t(self, name):
        return self.ts.types[name]

    def header(self, stamp, frame_id):
        Time = self.t("builtin_interfaces/msg/Time")
        extra = {"seq": 0} if self.ros1 else {}
        return self.t("std_msgs/msg/Header")(stamp=Time(sec=stamp // S, nanosec=stamp % S), frame_id=frame_id, **extra)

    def write(self, topic, msgtype, msg, bag_time):
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        raw = self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)
        self.writer.write(self.conns[topic], int(bag_time), raw)

    def image(self, topic, stamp, frame_id, pixels, encoding, bag_time=None):
        pixels = np.ascontiguousarray(pixels)
        h, w = pixels.shape[:2]
        msg = self.t("sensor_msgs/msg/Image")(
            header=self.header(stamp, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=pixels.nbytes // h, data=pixels.reshape(-1).view(np.uint8))
        self.write(topic, "sensor_msgs/msg/Image", msg, stamp + 5_000_000 if bag_time is None else bag_time)

    def compressed(self, topic, stamp, frame_id, rgb, fmt):
        from io import BytesIO

        from PIL import Image

        buf = BytesIO()
        Image.fromarray(rgb).save(buf, format=fmt.upper(), **({"quality": 95} if fmt == "jpeg" else {}))
        msg = self.t("sensor_msgs/msg/CompressedImage")(
            header=self.header(stamp, frame_id), format=f"rgb8; {fmt} compressed bgr8",
            data=np.frombuffer(buf.getvalue(), dtype=np.uint8))
        self.write(topic, "sensor_msgs/msg/CompressedImage", msg, stamp + 5_000_000)

    def camera_info(self, topic, stamp, width=W, height=H, k=K):
        roi = self.t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        P = np.concatenate([k, np.zeros((3, 1))], axis=1).reshape(-1)
        fields = dict(header=self.header(stamp, OPTICAL), height=height, width=width, distortion_model="plumb_bob",
                      binning_x=0, binning_y=0, roi=roi)
        arrays = dict(d=np.zeros(5), k=np.asarray(k, float).reshape(-1), r=np.eye(3).reshape(-1), p=P)
        fields.update({(n.upper() if self.ros1 else n): v for n, v in arrays.items()})
        self.write(topic, "sensor_msgs/msg/CameraInfo", self.t("sensor_msgs/msg/CameraInfo")(**fields), stamp + 1)

    def _pose(self, T):
        q = matrix_to_quat_xyzw(T[:3, :3])
        Point, Quat = self.t("geometry_msgs/msg/Point"), self.t("geometry_msgs/msg/Quaternion")
        return self.t("geometry_msgs/msg/Pose")(position=Point(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                                orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]))

    def tf(self, topic, stamp, links):
        """links: (parent, child, 4 x 4)."""
        V3, Q = self.t("geometry_msgs/msg/Vector3"), self.t("geometry_msgs/msg/Quaternion")
        out = []
        for parent, child, T in links:
            q = matrix_to_quat_xyzw(T[:3, :3])
            out.append(self.t("geometry_msgs/msg/TransformStamped")(
                header=self.header(stamp, parent), child_frame_id=child,
                transform=self.t("geometry_msgs/msg/Transform")(translation=V3(x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                                                                rotation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))))
        self.write(topic, "tf2_msgs/msg/TFMessage", self.t("tf2_msgs/msg/TFMessage")(transforms=out), stamp + 2)

    def pose_topic(self, topic, msgtype, stamp, frame_id, T, child="base_link"):
        pose = self._pose(T)
        if msgtype == "geometry_msgs/msg/PoseStamped":
            msg = self.t(msgtype)(header=self.header(stamp, frame_id), pose=pose)
        else:
            with_cov = self.t("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36))
            if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
                msg = self.t(msgtype)(header=self.header(stamp, frame_id), pose=with_cov)
            else:
                V3 = self.t("geometry_msgs/msg/Vector3")
                twist = self.t("geometry_msgs/msg/TwistWithCovariance")(
                    twist=self.t("geometry_msgs/msg/Twist")(linear=V3(x=0.0, y=0.0, z=0.0),
                                                            angular=V3(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36))
                msg = self.t(msgtype)(header=self.header(stamp, frame_id), child_frame_id=child, pose=with_cov,
                                      twist=twist)
        self.write(topic, msgtype, msg, stamp + 3)

    def close(self):
        self.writer.close()
        if self.fmt.endswith("-file"):  # the storage file alone, without its metadata.yaml
            (storage,) = self.folder.glob("*.mcap" if self.fmt == "mcap-file" else "*.db3")
            shutil.move(str(storage), str(self.final))
            shutil.rmtree(self.folder)
        return str(self.final)


def write_walk(path, fmt="ros1", color="rgb8", depth="16UC1", frames=FRAMES, tf=True, tf_static=True,
               static_links=None, pose=None, info=True, info_size=(W, H), depth_frame=OPTICAL, depth_size=(W, H),
               drop_depth=(), tf_end=None, extra=None):
    """The walk as a bag; returns its path. ``pose``: (topic type, header frame) of a pose topic to write;
    ``drop_depth``: frames written without depth; ``tf_end``: odom -> base_link ends at this stamp; ``extra``: a
    function(writer) adding topics."""
    w = BagWriter(path, fmt)
    if tf_static:
        links = static_links if static_links is not None else [("base_link", "camera_link", BASE_CAMERA_LINK),
                                                               ("camera_link", OPTICAL, LINK_OPTICAL)]
        w.tf("/tf_static", T0 - S, links)
    if tf:
        end = tf_end if tf_end is not None else T0 + frames * PERIOD + S // 2
        for t in (T0 - S, (T0 + end) // 2, end):  # map -> odom: constant, a few times over the walk
            w.tf("/tf", t, [("map", "odom", MAP_ODOM)])
        for t in range(T0 - S // 2, end + 1, PERIOD // 2):  # odom -> base_link at twice the camera rate
            w.tf("/tf", t, [("odom", "base_link", odom_base(t))])
    if pose is not None:
        msgtype, frame_id = pose
        for t in range(T0 - S // 2, T0 + frames * PERIOD + S // 2, PERIOD // 2):
            T = odom_base(t) if frame_id == "odom" else MAP_ODOM @ odom_base(t)
            w.pose_topic("/pose", msgtype, t, frame_id, T)
    for k in range(frames):
        stamp = image_stamp(k)
        rgb = rgb_of(k)
        if color in ("png", "jpeg"):
            w.compressed("/camera/color/image_raw/compressed", stamp, OPTICAL, rgb, color)
        else:
            pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1],
                      "rgba8": np.concatenate([rgb, np.full((H, W, 1), 255, np.uint8)], -1),
                      "bgra8": np.concatenate([rgb[..., ::-1], np.full((H, W, 1), 7, np.uint8)], -1)}.get(color, rgb)
            w.image("/camera/color/image_raw", stamp, OPTICAL, pixels, color)
        if info:
            w.camera_info("/camera/color/camera_info", stamp, *info_size)
        if depth and k not in drop_depth:
            d = depth_of(k)
            if depth_size != (W, H):
                d = np.full((depth_size[1], depth_size[0]), 2.0)
            if depth == "16UC1":
                pixels = np.round(d * 1000).astype(np.uint16)
            else:
                pixels = d.astype(np.float32)
                pixels[0, 0] = np.nan
            w.image("/camera/aligned_depth_to_color/image_raw", stamp, depth_frame, pixels, depth, stamp + 7_000_000)
    if extra is not None:
        extra(w)
    return w.close()


def assert_walk(stream, ks, world="map", depth_atol=1e-3):
    assert isinstance(stream, BagStream) and len(stream) == len(ks)
    for frame, k in zip(stream.frames, ks):
        np.testing.assert_allclose(frame.intrinsics, K)
        truth = camera_pose(image_stamp(k), world)
        assert np.abs(frame.pose[:3, 3] - truth[:3, 3]).max() < 1e-3  # position < 1 mm
        cos = (np.trace(frame.pose[:3, :3].T @ truth[:3, :3]) - 1) / 2
        assert np.arccos(np.clip(cos, -1, 1)) < 1e-4  # rotation < 1e-4 rad
        assert frame.stamp == pytest.approx(image_stamp(k) / S, abs=1e-6)
        assert frame.name == f"{image_stamp(k) // S}.{image_stamp(k) % S:09d}"
    # the iteration reads the same frames as the index
    loaded = [(f.name, f.load()) for f in stream]
    assert [n for n, _ in loaded] == [f.name for f in stream.frames]
    for (_, (rgb, depth)), k in zip(loaded, ks):
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
        truth = depth_of(k)
        np.testing.assert_allclose(depth[1:, 1:], truth[1:, 1:], atol=depth_atol)
        assert depth[0, 0] == 0 or np.isnan(depth[0, 0])
    return loaded


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3", "mcap", "mcap-file", "sqlite3-file"])
def test_each_bag_format_reads_back_as_the_walk(tmp_path, fmt):
    name = {"ros1": "walk.bag", "mcap-file": "walk.mcap", "sqlite3-file": "walk.db3"}.get(fmt, "walk")
    path = write_walk(str(tmp_path / name), fmt)
    stream = open_stream(path)
    assert stream.kind == {"ros1": "rosbag1", "mcap-file": "mcap", "sqlite3-file": "sqlite3"}.get(fmt, "rosbag2")
    assert stream.topics == {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                             "info": "/camera/color/camera_info"}
    assert stream.world_frame == "map" and stream.camera_frame == OPTICAL and not stream.has_ground_truth
    assert stream.skipped == {"no_depth_partner": 0, "no_pose": 0}
    loaded = assert_walk(stream, range(FRAMES))
    for (_, (rgb, _)), k in zip(loaded, range(FRAMES)):
        assert np.array_equal(rgb, rgb_of(k))
    # a frame read alone (a seek through the bag) is the frame the iteration gave
    rgb, depth = stream.frames[3].load()
    assert np.array_equal(rgb, rgb_of(3)) and np.array_equal(depth, loaded[3][1][1])
    assert {f.scene_id for f in stream.frames} == {"walk"}


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
@pytest.mark.parametrize("color", ["bgr8", "rgba8", "bgra8", "mono8", "png", "jpeg"])
def test_every_colour_encoding(tmp_path, fmt, color):
    path = write_walk(str(tmp_path / ("walk.bag" if fmt == "ros1" else "walk")), fmt, color=color)
    stream = open_stream(path)
    if color in ("png", "jpeg"):
        assert stream.topics["color"] == "/camera/color/image_raw/compressed"
    for frame, k in zip(stream, range(FRAMES)):
        rgb, _ = frame.load()
        truth = rgb_of(k)
        if color == "mono8":
            truth = np.repeat(truth[..., :1], 3, axis=2)
        if color == "jpeg":  # lossy: loosely
            assert np.abs(rgb.astype(int) - truth).mean() < 6
        else:
            assert np.array_equal(rgb, truth), color
    assert_walk(stream, range(FRAMES))


@pytest.mark.parametrize("fmt", ["ros1", "sqlite3"])
def test_float_depth_in_metres_keeps_nan_as_no_return(tmp_path, fmt):
    path = write_walk(str(tmp_path / ("walk.bag" if fmt == "ros1" else "walk")), fmt, depth="32FC1")
    stream = open_stream(path)
    loaded = assert_walk(stream, range(FRAMES), depth_atol=1e-6)
    assert all(np.isnan(depth[0, 0]) for _, (_, depth) in loaded)
    # 16UC1 with another unit: --depth-scale (units per metre)
    path = write_walk(str(tmp_path / ("mm.bag" if fmt == "ros1" else "mm")), fmt)
    rgb, depth = next(iter(open_stream(path, depth_scale=500.0))).load()
    assert depth[5, 5] == pytest.approx(4.0)  # 2000 units of 1/500 m


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
@pytest.mark.parametrize("msgtype,frame_id,world", [
    ("geometry_msgs/msg/PoseStamped", "map", None),
    ("geometry_msgs/msg/PoseWithCovarianceStamped", "map", None),
    ("nav_msgs/msg/Odometry", "odom", None),
    ("nav_msgs/msg/Odometry", "odom", "map"),  # the odometry composed with TF's map -> odom
])
def test_poses_from_a_pose_topic(tmp_path, fmt, msgtype, frame_id, world):
    path = write_walk(str(tmp_path / ("walk.bag" if fmt == "ros1" else "walk")), fmt, pose=(msgtype, frame_id),
                      tf=world is not None)
    stream = open_stream(path, pose_topic="/pose", world_frame=world)
    assert stream.world_frame == (world or frame_id) and stream.topics["pose"] == "/pose"
    assert_walk(stream, range(FRAMES), world=world or frame_id)


def test_a_pose_topic_with_another_body_frame(tmp_path):
    """PoseStamped of the camera_link: --pose-frame camera_link, composed with camera_link -> optical only."""
    def extra(w):
        for t in range(T0, T0 + FRAMES * PERIOD + S // 2, PERIOD // 2):
            w.pose_topic("/slam/pose", "geometry_msgs/msg/PoseStamped", t, "map",
                         MAP_ODOM @ odom_base(t) @ BASE_CAMERA_LINK)

    path = write_walk(str(tmp_path / "walk.bag"), tf=False, static_links=[("camera_link", OPTICAL, LINK_OPTICAL)],
                      extra=extra)
    stream = open_stream(path, pose_topic="/slam/pose", pose_frame="camera_link")
    assert_walk(stream, range(FRAMES))


def test_frames_without_a_depth_partner_or_a_pose_are_skipped_and_counted(tmp_path):
    # frame 1 has no depth; odom -> base_link ends 75 ms before frame 4 (beyond max_time_diff 0.05 s)
    tf_end = image_stamp(4) - 75_000_000
    path = write_walk(str(tmp_path / "walk.bag"), drop_depth=(1,), tf_end=tf_end)
    stream = open_stream(path, max_time_diff=0.05)
    assert stream.skipped == {"no_depth_partner": 1, "no_pose": 1}
    assert stream.pair_tolerance == pytest.approx(0.05)  # half the 10 Hz period
    assert_walk(stream, [0, 2, 3])
    # the default max_time_diff (0.1 s) keeps frame 4: its transform held, not extrapolated (the pose at the TF's end)
    held = open_stream(path)
    assert held.skipped == {"no_depth_partner": 1, "no_pose": 0} and len(held) == 4
    np.testing.assert_allclose(held.frames[-1].pose, camera_pose(tf_end), atol=1e-9)


def test_start_and_duration_select_a_part(tmp_path):
    path = write_walk(str(tmp_path / "walk"), "mcap", frames=8)
    stream = open_stream(path)  # the bag starts with /tf_static at T0 - 1 s (bag time T0 - 1 s + 2 ns)
    first = (image_stamp(0) + 5_000_000 - (T0 - S + 2)) / S
    part = open_stream(path, start=first + 0.25, duration=0.3)  # frames 3, 4, 5 (bag times)
    assert [f.name for f in part.frames] == [f.name for f in stream.frames[3:6]]
    assert_walk(part, [3, 4, 5])


def test_the_header_of_a_deserialised_image(tmp_path):
    from rosbags.highlevel import AnyReader

    path = write_walk(str(tmp_path / "walk.bag"), frames=1)
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/color/image_raw"]
        conn, _, raw = next(reader.messages(conns))
        h = image_header(reader.deserialize(raw, conn.msgtype), compressed=False)
    assert (h.stamp, h.frame_id, h.height, h.width, h.encoding) == (image_stamp(0), OPTICAL, H, W, "rgb8")


# errors, before any model runs


def test_missing_camera_info_depth_and_unknown_encodings_are_named(tmp_path):
    with pytest.raises(BagError, match=r"walk1.bag: no CameraInfo topic \(a sensor_msgs/CameraInfo\); the bag has "
                                       r".*/camera/color/image_raw \(sensor_msgs/msg/Image, 'rgb8'\)"):
        open_stream(write_walk(str(tmp_path / "walk1.bag"), info=False))
    with pytest.raises(BagError, match=r"walk2: no depth topic \(a sensor_msgs/Image in 16UC1/32FC1/mono16\)"):
        open_stream(write_walk(str(tmp_path / "walk2"), "sqlite3", depth=None))
    with pytest.raises(BagError,
                       match=r"no colour topic .*/camera/color/image_raw \(sensor_msgs/msg/Image, 'yuv422'\)"):
        open_stream(write_walk(str(tmp_path / "walk3.bag"), color="yuv422"))
    with pytest.raises(BagError, match=r"/camera/color/image_raw: unknown colour encoding 'yuv422'"):
        open_stream(str(tmp_path / "walk3.bag"), color_topic="/camera/color/image_raw")
    with pytest.raises(BagError, match=r"/camera/aligned_depth_to_color/image_raw: unknown depth encoding '8UC1'"):
        open_stream(write_walk(str(tmp_path / "walk4.bag"), depth="8UC1"),
                    depth_topic="/camera/aligned_depth_to_color/image_raw")


def test_broken_tf_chains_and_absent_world_frames_are_named(tmp_path):
    # no base_link -> camera_link: the camera's branch ends at camera_link
    path = write_walk(str(tmp_path / "walk.bag"), static_links=[("camera_link", OPTICAL, LINK_OPTICAL)])
    with pytest.raises(BagError, match=r"walk.bag: TF: no chain of transforms from 'map' to "
                                       r"'camera_color_optical_frame'.*'camera_link' has no parent.*Missing link: a "
                                       r"transform from a frame of 'map''s tree to 'camera_link'"):
        open_stream(path)
    # no /tf_static at all: the optical frame is in no transform
    path = write_walk(str(tmp_path / "nostatic.bag"), tf_static=False)
    with pytest.raises(BagError, match=r"frame 'camera_color_optical_frame' \(source .*\) is in no transform"):
        open_stream(path)
    path = write_walk(str(tmp_path / "fine.bag"))
    with pytest.raises(BagError, match=r"the world frame 'earth' is not in the TF tree; its frames are \['base_link'"):
        open_stream(path, world_frame="earth")
    # no TF and no pose topic
    path = write_walk(str(tmp_path / "notf.bag"), tf=False, tf_static=False)
    with pytest.raises(BagError, match=r"no transforms \(no /tf, /tf_static\).*--pose-topic"):
        open_stream(path)
    with pytest.raises(BagError, match=r"--pose-topic /odom: no such topic"):
        open_stream(path, pose_topic="/odom")


def test_a_bag_that_cannot_be_opened_is_named(tmp_path):
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\nnot a bag")
    with pytest.raises(BagError, match=r"broken.bag: cannot open as a ROS bag"):
        open_stream(str(tmp_path / "broken.bag"))
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(BagError, match=r"broken.mcap: cannot open as a ROS bag"):
        open_stream(str(tmp_path / "broken.mcap"))
    with pytest.raises(ValueError, match=r"\['color_topic'\] are options of a ROS bag"):
        open_stream(str(tmp_path), color_topic="/x")


def test_several_candidates_are_listed_and_a_flag_chooses(tmp_path):
    def extra(w):
        for k in range(FRAMES):
            w.image("/camera2/color/image_raw", image_stamp(k), "camera2_optical", rgb_of(k), "rgb8")
            w.camera_info("/camera2/color/camera_info", image_stamp(k))

    path = write_walk(str(tmp_path / "walk.bag"), extra=extra)
    with pytest.raises(BagError, match=r"several colour topics: \['/camera/color/image_raw', "
                                       r"'/camera2/color/image_raw'\]; choose one with --color-topic"):
        open_stream(path)
    stream = open_stream(path, color_topic="/camera/color/image_raw")  # its CameraInfo: the one in its namespace
    assert stream.topics["info"] == "/camera/color/camera_info"
    assert_walk(stream, range(FRAMES))
    with pytest.raises(BagError, match=r"--color-topic /nope: no such topic; the bag's colour candidates are"):
        open_stream(path, color_topic="/nope")
    # a raw topic and its compressed twin, RGB and an infrared mono8, an aligned and an unaligned depth: preferred
    def twins(w):
        for k in range(FRAMES):
            w.compressed("/camera/color/image_raw/compressed", image_stamp(k), OPTICAL, rgb_of(k), "png")
            w.image("/camera/infra1/image_rect_raw", image_stamp(k), "camera_infra1_optical_frame",
                    rgb_of(k)[..., :1], "mono8")
            w.image("/camera/depth/image_rect_raw", image_stamp(k), "camera_depth_optical_frame",
                    np.zeros((H, W), np.uint16), "16UC1")
            w.camera_info("/camera/depth/camera_info", image_stamp(k))

    stream = open_stream(write_walk(str(tmp_path / "realsense.bag"), extra=twins))
    assert stream.topics == {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                             "info": "/camera/color/camera_info"}


def test_misaligned_depth_and_camera_info_of_another_size_are_refused(tmp_path):
    with pytest.raises(BagError, match=r"the depth /camera/aligned_depth_to_color/image_raw \(frame "
                                       r"'camera_depth_optical_frame', 16 x 12\) is not registered to the colour "
                                       r"/camera/color/image_raw \(frame 'camera_color_optical_frame', 16 x 12\)"):
        open_stream(write_walk(str(tmp_path / "a.bag"), depth_frame="camera_depth_optical_frame"))
    with pytest.raises(BagError, match=r"\(frame 'camera_color_optical_frame', 8 x 6\) is not registered"):
        open_stream(write_walk(str(tmp_path / "b.bag"), depth_size=(8, 6)))
    with pytest.raises(BagError, match=r"the CameraInfo /camera/color/camera_info is for 32 x 24 images, the colour "
                                       r"images of /camera/color/image_raw are 16 x 12"):
        open_stream(write_walk(str(tmp_path / "c"), "mcap", info_size=(32, 24)))


def test_a_world_whose_up_is_not_the_models_is_an_error_naming_the_key(tmp_path):
    path = write_walk(str(tmp_path / "walk.bag"))
    with pytest.raises(BagError, match=r"the world frame 'map' is z-up .* but MODEL.MEMORY.UP_AXIS is 'y': set "
                                       r"MODEL.MEMORY.UP_AXIS z"):
        open_stream(path, up_axis="y")
    assert len(open_stream(path, up_axis="z")) == FRAMES
    # a y-up world (a camera-like SLAM map): optical y along -y of that world
    y_up = rigid(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0, 0, 0])  # map's z is slam_map's y

    def extra(w):
        w.tf("/tf_static", T0 - S, [("slam_map", "map", y_up)])

    path = write_walk(str(tmp_path / "yup.bag"), extra=extra)
    with pytest.raises(BagError, match=r"'slam_map' is y-up .*set MODEL.MEMORY.UP_AXIS y"):
        open_stream(path, world_frame="slam_map")
    assert len(open_stream(path, world_frame="slam_map", up_axis="y")) == FRAMES


# through tools/run_stream.py: the skipped counts in summary.json, and a second visit from the first's memory


@pytest.mark.slow
def test_run_stream_on_a_bag_writes_the_skipped_counts(tmp_path):
    import torch

    run_stream = load_tool("run_stream")
    config = os.path.join(REPO, "configs", "synthetic", "Detic-C2_R18_Synthetic_ImplicitObjectMemory.yaml")
    path = write_walk(str(tmp_path / "walk"), "mcap", color="png", drop_depth=(1,),
                      tf_end=image_stamp(4) - 75_000_000)
    bag_flags = ["--no-video", "--no-overlays", "--stream-id", "home", "--max-time-diff", "0.05"]
    opts = ["MODEL.WEIGHTS", "", "MODEL.DEVICE", "cpu", "INPUT.MIN_SIZE_TEST", "24", "INPUT.MAX_SIZE_TEST", "32",
            "MODEL.ROI_HEADS.SCORE_THRESH_TEST", "0.0", "MODEL.MEMORY.SCORE_THRESH", "0.0"]
    out, saved = str(tmp_path / "out"), str(tmp_path / "visit1.pth")
    torch.manual_seed(0)
    assert run_stream.main(["--config-file", config, "--input", path, "--output", out, "--save-memory", saved]
                           + bag_flags + opts) == 0
    summary = load_json(os.path.join(out, "summary.json"))
    assert summary["kind"] == "rosbag2" and summary["frames"] == 3
    assert summary["skipped"] == {"no_depth_partner": 1, "no_pose": 1}
    names = {d["file_name"] for d in load_json(os.path.join(out, "detections.json"))}
    assert names <= {f"{image_stamp(k) // S}.{image_stamp(k) % S:09d}" for k in (0, 2, 3)}
    # the next visit from the first's memory: the same cells, counted twice
    torch.manual_seed(0)
    second = str(tmp_path / "second")
    assert run_stream.main(["--config-file", config, "--input", path, "--output", second, "--memory", saved]
                           + bag_flags + opts) == 0
    first_state = next(iter(torch.load(saved, weights_only=True)["streams"].values()))["state"]
    second_state = next(iter(torch.load(os.path.join(second, "memory.pth"),
                                        weights_only=True)["streams"].values()))["state"]
    assert len(first_state["keys"]) > 0 and torch.equal(second_state["keys"], first_state["keys"])
    assert torch.equal(second_state["counts"], 2 * first_state["counts"])
