"""The synthetic walk exported as a robot's recording (embodied_bench/synthetic/export_rosbag.py,
tools/make_synthetic.py --format rosbag/rosbag2/mcap), read back with rosbags' own reader and checked by hand: topics and counts, encodings,
the camera's calibration, depth, and the TF tree composed here with NumPy against the walk's poses."""
import io
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rosbags.highlevel import AnyReader

from detic_memory.data.format import load_json, read_depth, read_rgb
from embodied_bench.synthetic.export_rosbag import export_rosbag, ground_truth_path
from embodied_bench.synthetic.generate import generate_split

from helpers import load_tool

make_synthetic = load_tool("make_synthetic")

W, H = 64, 48
EPISODES, FRAMES = 2, 3
N = EPISODES * FRAMES
RATE = 10.0
COLOR, COMPRESSED = "/camera/color/image_raw", "/camera/color/image_raw/compressed"
DEPTH, INFO = "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info"
OPTICAL = "camera_color_optical_frame"


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("split") / "test")
    generate_split(folder, "test", 1, EPISODES, FRAMES, (W, H), seed=5, progress=False)
    data = load_json(os.path.join(folder, "annotations.json"))
    return os.path.join(folder, "annotations.json"), data["images"]  # one scene, in walk order


def read_bag(path):
    """{topic: [(log time ns, message type, message)]} of a bag, in log time order."""
    out = {}
    with AnyReader([Path(path)]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, conn.msgtype, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def quat_to_matrix(q):
    """(x, y, z, w) -> 3 x 3, written out."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def to_matrix(translation, rotation):
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix([rotation.x, rotation.y, rotation.z, rotation.w])
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


def transforms(topics):
    """{(parent, child): [(stamp ns, 4 x 4 child-to-parent)]} of /tf and /tf_static."""
    out = {}
    for topic in ("/tf_static", "/tf"):
        for _, _, msg in topics.get(topic, []):
            for tr in msg.transforms:
                out.setdefault((tr.header.frame_id, tr.child_frame_id), []).append(
                    (stamp(tr.header), to_matrix(tr.transform.translation, tr.transform.rotation)))
    return out


def rotation_error(Ra, Rb):
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1.0, 1.0)))


def assert_pose_close(got, want):
    assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 1e-3
    assert rotation_error(got[:3, :3], want[:3, :3]) < 1e-4


def calibration(msg):
    """(K, D, P) of a CameraInfo, ROS 1 (K) or ROS 2 (k) field names."""
    get = (lambda name: getattr(msg, name)) if hasattr(msg, "K") else (lambda name: getattr(msg, name.lower()))
    return np.asarray(get("K")).reshape(3, 3), np.asarray(get("D")), np.asarray(get("P")).reshape(3, 4)


CASES = {  # name: (fmt, output name, color, depth, pose_topic)
    "rosbag-raw-16UC1": ("rosbag", "walk.bag", "raw", "16UC1", False),
    "rosbag-png-32FC1-pose": ("rosbag", "walk.bag", "png", "32FC1", True),
    "rosbag2-raw-32FC1": ("rosbag2", "walk", "raw", "32FC1", False),
    "rosbag2-jpeg-16UC1-pose": ("rosbag2", "walk", "jpeg", "16UC1", True),
    "mcap-png-16UC1-pose": ("mcap", "walk", "png", "16UC1", True),
    "mcap-file-raw-32FC1": ("mcap", "walk.mcap", "raw", "32FC1", False),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bag_reads_back_with_rosbags_as_the_walk_it_was(split, tmp_path, case):
    fmt, name, color, depth, pose_topic = CASES[case]
    split_json, images = split
    root = os.path.dirname(split_json)
    out = str(tmp_path / name)
    stats = export_rosbag(split_json, out, fmt, rate=RATE, color=color, depth=depth, pose_topic=pose_topic)
    assert stats["frames"] == N and stats["ground_truth"] == ground_truth_path(out)
    assert os.path.isdir(out) == (fmt != "rosbag" and not name.endswith(".mcap"))
    topics = read_bag(out)
    color_topic = COLOR if color == "raw" else COMPRESSED
    map_odom_count = int(np.ceil((N - 1) / RATE)) + 1  # at 1 Hz from the first camera stamp to past the last
    expected = {"/tf_static": 1, "/tf": (2 * N - 1) + map_odom_count, INFO: N, color_topic: N, DEPTH: N}
    if pose_topic:
        expected.update({"/pose": N, "/odom": 2 * N - 1})
    assert {t: len(m) for t, m in topics.items()} == expected == stats["topics"]
    for t, msgs in topics.items():  # logged at the header stamps, in order
        logged = [lt for lt, _, _ in msgs]
        assert logged == sorted(logged)
        if t not in ("/tf", "/tf_static"):
            assert logged == [stamp(m.header) for _, _, m in msgs]

    camera_ns = [stamp(m.header) for _, _, m in topics[color_topic]]
    assert np.allclose(np.diff(camera_ns), 1e9 / RATE)
    assert [stamp(m.header) for _, _, m in topics[DEPTH]] == camera_ns == [stamp(m.header) for _, _, m in topics[INFO]]

    for (_, _, info), (_, ctype, cmsg), (_, _, dmsg), im in zip(topics[INFO], topics[color_topic], topics[DEPTH],
                                                                images):
        K, D, P = calibration(info)
        np.testing.assert_allclose(K, im["intrinsics"], atol=1e-12)
        np.testing.assert_allclose(P, np.concatenate([K, np.zeros((3, 1))], axis=1), atol=1e-12)
        assert (info.width, info.height, info.distortion_model) == (W, H, "plumb_bob") and not D.any()
        assert info.header.frame_id == cmsg.header.frame_id == dmsg.header.frame_id == OPTICAL
        source = os.path.join(root, im["file_name"])
        if color == "raw":
            assert ctype == "sensor_msgs/msg/Image"
            assert (cmsg.encoding, cmsg.width, cmsg.height, cmsg.step, cmsg.is_bigendian) == ("rgb8", W, H, 3 * W, 0)
            np.testing.assert_array_equal(np.asarray(cmsg.data).reshape(H, W, 3), read_rgb(source))
        else:
            assert ctype == "sensor_msgs/msg/CompressedImage"
            assert cmsg.format == f"rgb8; {color} compressed bgr8"
            data = bytes(np.asarray(cmsg.data))
            if color == "png":
                with Image.open(io.BytesIO(data)) as decoded:
                    assert decoded.format == "PNG"
                    np.testing.assert_array_equal(np.asarray(decoded.convert("RGB")), read_rgb(source))
            else:  # the rendered JPEG, as it is
                with open(source, "rb") as f:
                    assert data == f.read()
        truth = read_depth(os.path.join(root, im["depth_file_name"]), float(im["depth_scale"]))
        assert (dmsg.encoding, dmsg.width, dmsg.height, dmsg.is_bigendian) == (depth, W, H, 0)
        raw = np.asarray(dmsg.data).tobytes()
        if depth == "16UC1":
            assert dmsg.step == 2 * W
            metres = np.frombuffer(raw, dtype="<u2").reshape(H, W) / 1000.0
        else:
            assert dmsg.step == 4 * W
            values = np.frombuffer(raw, dtype="<f4").reshape(H, W)
            assert np.array_equal(np.isnan(values), truth == 0)  # no return: NaN
            metres = np.nan_to_num(values, nan=0.0)
        assert np.abs(metres - truth).max() <= 1e-3 + 1e-6

    # the TF tree, composed here, at each camera stamp: the walk's pose
    tf = transforms(topics)
    assert set(tf) == {("map", "odom"), ("odom", "base_link"), ("base_link", "camera_link"),
                       ("camera_link", OPTICAL)}
    (static_msg,) = [m for _, _, m in topics["/tf_static"]]
    assert {(tr.header.frame_id, tr.child_frame_id) for tr in static_msg.transforms} == {
        ("base_link", "camera_link"), ("camera_link", OPTICAL)}
    ((_, mount),), ((_, optical),) = tf[("base_link", "camera_link")], tf[("camera_link", OPTICAL)]
    # REP 103: the optical frame looks along camera_link's x, its x is camera_link's -y, its y camera_link's -z
    np.testing.assert_allclose(optical[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(optical[:3, 3], 0.0, atol=1e-12)
    map_odom = tf[("map", "odom")]
    assert [t for t, _ in map_odom] == [camera_ns[0] + k * 1_000_000_000 for k in range(len(map_odom))]
    assert map_odom[-1][0] >= camera_ns[-1]  # a lookup at every camera stamp lies within the 1 Hz messages
    M = map_odom[0][1]
    assert all(np.allclose(T, M, atol=1e-12) for _, T in map_odom)
    assert np.linalg.norm(M[:3, 3]) > 0.1 and rotation_error(M[:3, :3], np.eye(3)) > np.radians(5)  # not identity
    odom = tf[("odom", "base_link")]
    odom_ns = [t for t, _ in odom]
    assert odom_ns == sorted(odom_ns) and odom_ns[0::2] == camera_ns
    assert np.allclose(np.diff(odom_ns), 0.5e9 / RATE)  # twice the camera rate
    base = {t: T for t, T in odom}
    for t, im in zip(camera_ns, images):
        assert_pose_close(M @ base[t] @ mount @ optical, np.array(im["pose"]))
    for k in range(1, len(odom) - 1, 2):  # the halfway ones: translation the mean, rotation the slerp at 0.5
        before, mid, after = odom[k - 1][1], odom[k][1], odom[k + 1][1]
        np.testing.assert_allclose(mid[:3, 3], 0.5 * (before[:3, 3] + after[:3, 3]), atol=1e-9)
        half = rotation_error(before[:3, :3], after[:3, :3]) / 2
        assert rotation_error(before[:3, :3], mid[:3, :3]) == pytest.approx(half, abs=1e-7)
        assert rotation_error(mid[:3, :3], after[:3, :3]) == pytest.approx(half, abs=1e-7)

    if pose_topic:
        poses = topics["/pose"]
        assert [stamp(m.header) for _, _, m in poses] == camera_ns
        for (_, _, msg), im in zip(poses, images):
            assert msg.header.frame_id == "map"
            base_in_map = to_matrix(msg.pose.position, msg.pose.orientation)
            assert_pose_close(base_in_map @ mount @ optical, np.array(im["pose"]))
        odometry = topics["/odom"]
        assert [stamp(m.header) for _, _, m in odometry] == odom_ns
        for (_, _, msg), (_, T) in zip(odometry, odom):
            assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
            np.testing.assert_allclose(to_matrix(msg.pose.pose.position, msg.pose.pose.orientation), T, atol=1e-9)
        # twist: base_link's velocity in its own axes, forward differences of the odometry
        v = odometry[0][2].twist.twist.linear
        R0, d = odom[0][1][:3, :3], odom[1][1][:3, 3] - odom[0][1][:3, 3]
        np.testing.assert_allclose([v.x, v.y, v.z], R0.T @ d / (0.5 / RATE), atol=1e-6)

    truth = load_json(ground_truth_path(out))
    assert [im["stamp_ns"] for im in truth["images"]] == camera_ns
    assert [im["pose"] for im in truth["images"]] == [im["pose"] for im in images]
    assert truth["recording"]["color_topic"] == color_topic and truth["recording"]["format"] == fmt
    assert len(truth["annotations"]) == len(load_json(split_json)["annotations"])


def test_the_mcap_inside_a_bag_folder_is_a_standalone_mcap_file(split, tmp_path):
    folder = str(tmp_path / "walk")
    export_rosbag(split[0], folder, "mcap", pose_topic=True)
    assert sorted(os.listdir(folder)) == ["annotations.json", "metadata.yaml", "walk.mcap"]
    alone = str(tmp_path / "copied.mcap")
    with open(os.path.join(folder, "walk.mcap"), "rb") as src, open(alone, "wb") as dst:
        dst.write(src.read())
    a, b = read_bag(folder), read_bag(alone)
    assert {t: len(m) for t, m in a.items()} == {t: len(m) for t, m in b.items()}
    assert [m.transforms[0].transform.translation.x for _, _, m in a["/tf"]] == [
        m.transforms[0].transform.translation.x for _, _, m in b["/tf"]]


def test_depth_offset_shifts_the_depth_stamps_only(split, tmp_path):
    out = str(tmp_path / "walk.bag")
    export_rosbag(split[0], out, "rosbag", depth_offset=0.01)
    topics = read_bag(out)
    color = [stamp(m.header) for _, _, m in topics[COLOR]]
    assert [stamp(m.header) for _, _, m in topics[DEPTH]] == [t + 10_000_000 for t in color]
    assert [stamp(m.header) for _, _, m in topics[INFO]] == color


def test_bad_input_is_refused_with_what_is_wrong(split, tmp_path):
    split_json = split[0]
    with pytest.raises(ValueError, match="fmt must be one of"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), "ros3")
    with pytest.raises(ValueError, match="a ROS 1 bag is a .bag file"):
        export_rosbag(split_json, str(tmp_path / "walk"), "rosbag")
    with pytest.raises(ValueError, match="a ROS 2 bag .* is a folder"):
        export_rosbag(split_json, str(tmp_path / "walk.db3"), "rosbag2")
    with pytest.raises(ValueError, match="color must be one of"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), color="bmp")
    with pytest.raises(ValueError, match="depth must be one of"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), depth="8UC1")
    with pytest.raises(ValueError, match="rate must be a positive"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), rate=0)
    with pytest.raises(ValueError, match="depth_offset must be less than half a frame period"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), depth_offset=0.05)
    with pytest.raises(ValueError, match="no frames of scene 'nowhere'"):
        export_rosbag(split_json, str(tmp_path / "w.bag"), scene_id="nowhere")
    assert not os.listdir(tmp_path)
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError, match="taken exists already"):
        export_rosbag(split_json, str(tmp_path / "taken"), "rosbag2")


def test_make_synthetic_writes_one_bag_per_scene(tmp_path, capsys):
    one = str(tmp_path / "walk.bag")
    assert make_synthetic.main(["--format", "rosbag", "--output", one, "--split", "test", "--scenes", "1",
                                "--episodes-per-scene", "2", "--frames-per-episode", "4", "--size", "32x24",
                                "--substeps", "2", "--rate", "5", "--color-encoding", "png", "--depth-encoding",
                                "32FC1", "--pose-topic"]) == 0
    topics = read_bag(one)  # 8 frames at 5 Hz: 1.4 s, map -> odom at 0, 1 and 2 s
    assert {t: len(m) for t, m in topics.items()} == {"/tf_static": 1, "/tf": 15 + 3, INFO: 8, COMPRESSED: 8,
                                                      DEPTH: 8, "/pose": 8, "/odom": 15}
    assert topics[DEPTH][0][2].encoding == "32FC1"
    assert np.allclose(np.diff([stamp(m.header) for _, _, m in topics[INFO]]), 0.2e9)
    assert len(load_json(str(tmp_path / "walk.annotations.json"))["images"]) == 8
    several = str(tmp_path / "bags")
    assert make_synthetic.main(["--format", "rosbag2", "--output", several, "--split", "test", "--scenes", "2",
                                "--episodes-per-scene", "1", "--frames-per-episode", "2", "--size", "32x24"]) == 0
    assert sorted(os.listdir(several)) == ["synth_test_0000", "synth_test_0001"]
    for scene in os.listdir(several):
        assert {"metadata.yaml", "annotations.json", f"{scene}.db3"} <= set(os.listdir(os.path.join(several, scene)))
        assert len(read_bag(os.path.join(several, scene))[COLOR]) == 2
    capsys.readouterr()
    for argv, message in (
            (["--format", "tum", "--color-encoding", "png"], "--color-encoding: options of a bag"),
            (["--format", "dataset", "--rate", "5"], "--rate is the frame rate of a recording"),
            (["--format", "rosbag", "--output", str(tmp_path / "walk")], "a ROS 1 bag is a .bag file"),
            (["--format", "rosbag", "--output", one], "exists already"),
            (["--format", "mcap", "--output", str(tmp_path / "x.mcap"), "--scenes", "2"], "give a folder's name")):
        with pytest.raises(SystemExit):
            make_synthetic.main((["--output", str(tmp_path / "x")] if "--output" not in argv else []) + argv)
        assert message in capsys.readouterr().err
