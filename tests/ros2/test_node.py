"""The live ROS 2 node (detic_memory.ros2) as ROS users test theirs: in one process, a player node publishing a
synthetic recording (embodied_bench's export_rosbag, played by detic_memory.ros2.player) into the node over DDS on the
loopback (a random ROS_DOMAIN_ID, discovery limited to the local host), subscribers reading what it publishes.

Fed the recording in order with drop_policy never, the node detects what run_stream detects on the same bag, frame by
frame, and ends with its memory, tensor for tensor; its map is export_map's; a late subscriber gets the map; a query
answers as tools/query_memory.py --json does; save, reset and a restart from memory_path; bad messages are counted,
never raised."""
import json
import os
import threading
import time

import numpy as np
import pytest
import torch

rclpy = pytest.importorskip("rclpy", reason="ROS 2's Python client: make install installs it (requirements-ros2.txt)")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from detic_memory.data.format import load_json  # noqa: E402
from detic_memory.maps.files import occupancy_image  # noqa: E402
from detic_memory.maps.memory_maps import memory_semantic_map  # noqa: E402

from helpers import REPO  # noqa: E402
from node_setup import PLAYED, REMAP, base_params  # noqa: E402

pytestmark = pytest.mark.slow  # DDS discovery and a detector per test



class Running:
    """The node, a player and listeners spun by one executor in a thread."""

    def __init__(self, context, params, cli_args=REMAP):
        from detic_memory.ros2.node import DeticMemoryNode

        self.context = context
        self.node = DeticMemoryNode(context=context, cli_args=list(cli_args),
                                    parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.player = rclpy.create_node("player", context=context)
        self.listener = rclpy.create_node("listener", context=context)
        self.detections, self.answers = [], []
        self.listener.create_subscription(String, "/detic_memory/detections",
                                          lambda m: self.detections.append(json.loads(m.data)), 100)
        self.listener.create_subscription(String, "/detic_memory/query_result",
                                          lambda m: self.answers.append(json.loads(m.data)), 10)
        self.executor = SingleThreadedExecutor(context=context)  # as python -m detic_memory.ros2 spins
        for n in (self.node, self.player, self.listener):
            self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        time.sleep(1.0)  # discovery

    def play(self, bag, rate=2.0, reliable=True):
        from detic_memory.ros2.player import play_bag

        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE) if reliable else None
        return play_bag(self.player, bag, rate=rate, qos=qos, topics=PLAYED)

    def wait_for(self, condition, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not condition():
            time.sleep(0.05)
        return condition()

    def close(self):
        self.node.shutdown()
        self.executor.shutdown()
        self.thread.join(timeout=10)
        for n in (self.node, self.player, self.listener):
            n.destroy_node()


def test_fed_a_recording_in_order_the_node_is_run_stream_on_it(recording, offline_run, ros_context, tmp_path):
    bag, weights = recording
    stream, offline = offline_run
    expected = load_json(os.path.join(offline, "detections.json"))
    live = Running(ros_context, base_params(weights, memory_path=str(tmp_path / "live.pth")))
    try:
        published = live.play(bag)
        assert published["/camera/color/image_raw"] == len(stream)
        assert live.wait_for(lambda: len(live.detections) == len(stream)), (len(live.detections), str(live.node.counts()))
        live.node.drain()
        counts = live.node.counts()
        assert counts["received"] == counts["processed"] == len(stream) and counts["pending"] == 0
        # frame by frame, the detections of detections.json
        for k, message in enumerate(live.detections):
            want = [r for r in expected if r["image_id"] == k + 1]
            got = message["detections"]
            assert [(d["bbox"], d["score"], d["category_id"]) for d in got] == \
                [(r["bbox"], r["score"], r["category_id"]) for r in want], k
            assert message["frame_id"] == "camera_color_optical_frame"
            assert message["stamp"]["sec"] * 10 ** 9 + message["stamp"]["nanosec"] == \
                int(round(stream.frames[k].stamp * 1e9))
        # the map on ~/map: map.pgm's cells, as the memory is now
        smap = memory_semantic_map(live.node.predictor, "walk")
        picture = occupancy_image(smap)
        grid_msgs = []
        late = rclpy.create_node("late", context=ros_context)  # a late subscriber still gets the last map
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        from nav_msgs.msg import OccupancyGrid

        time.sleep(0.7)  # a map published after the last frame
        late.create_subscription(OccupancyGrid, "/detic_memory/map", grid_msgs.append, qos)
        live.executor.add_node(late)
        assert live.wait_for(lambda: grid_msgs, 10.0)
        grid = grid_msgs[-1]
        values = np.flipud(np.asarray(grid.data, dtype=np.int8).reshape(grid.info.height, grid.info.width))
        assert np.array_equal(values == 100, picture == 0) and np.array_equal(values == 0, picture == 254)
        assert grid.info.resolution == pytest.approx(smap.cell_size) and grid.header.frame_id == "map"
        # a query: the answer of tools/query_memory.py --json
        msg = String(data="class:" + smap.names[int(smap.labels[smap.labels >= 0][0])] if (smap.labels >= 0).any()
                     else "class:" + smap.names[0])
        asker = rclpy.create_node("asker", context=ros_context)
        publisher = asker.create_publisher(String, "/detic_memory/query", 10)
        live.executor.add_node(asker)
        time.sleep(0.5)
        publisher.publish(msg)
        assert live.wait_for(lambda: live.answers, 20.0)
        assert "streams" in live.answers[0] and "walk" in live.answers[0]["streams"], live.answers[0]
    finally:
        live.close()
    # the memory, tensor for tensor (saved on shutdown)
    saved = torch.load(str(tmp_path / "live.pth"), weights_only=False)
    reference = torch.load(os.path.join(offline, "memory.pth"), weights_only=False)
    assert saved.keys() == reference.keys()
    flat_a, flat_b = _tensors(saved), _tensors(reference)
    assert flat_a.keys() == flat_b.keys()
    for key in flat_a:
        assert torch.equal(flat_a[key], flat_b[key]), key


def _tensors(obj, prefix=""):
    out = {}
    if torch.is_tensor(obj):
        out[prefix] = obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out.update(_tensors(v, f"{prefix}.{k}"))
    elif isinstance(obj, (list, tuple)):
        for k, v in enumerate(obj):
            out.update(_tensors(v, f"{prefix}.{k}"))
    return out


def test_save_reset_restart_and_bad_messages(recording, ros_context, tmp_path):
    from sensor_msgs.msg import Image
    from std_srvs.srv import Trigger

    bag, weights = recording
    path = str(tmp_path / "home.pth")
    live = Running(ros_context, base_params(weights, memory_path=path))
    try:
        live.play(bag)
        assert live.wait_for(lambda: live.node.counts()["processed"] == 8)
        bad = live.player.create_publisher(Image, "/camera/color/image_raw", 10)
        time.sleep(0.5)
        msg = Image(height=48, width=64, encoding="yuv422", step=128, data=bytes(48 * 128))
        bad.publish(msg)  # an unknown encoding: counted, warned, nothing written
        assert live.wait_for(lambda: live.node.counts()["dropped_bad_message"] == 1, 10.0)
        client = live.player.create_client(Trigger, "/detic_memory/save_memory")
        assert client.wait_for_service(10.0)
        response = client.call(Trigger.Request())
        assert response.success and os.path.isfile(path), response.message
        cells = live.node.predictor.memory_store.get("walk").num_cells
        assert cells > 0
        reset = live.player.create_client(Trigger, "/detic_memory/reset")
        assert reset.wait_for_service(10.0) and reset.call(Trigger.Request()).success
        assert "walk" not in live.node.predictor.memory_store
    finally:
        live.close()  # saves the (now empty) memory: the file holds no stream
    saved = torch.load(path, weights_only=False)
    assert _tensors(saved) == {} or not any("walk" in k for k in _tensors(saved))
    # the next visit: a memory file saved before is loaded at start
    again = Running(ros_context, base_params(weights, memory_path=str(tmp_path / "visit.pth")))
    try:
        again.play(bag)
        assert again.wait_for(lambda: again.node.counts()["processed"] == 8)
    finally:
        again.close()
    restarted = Running(ros_context, base_params(weights, memory_path=str(tmp_path / "visit.pth")))
    try:
        assert restarted.node.predictor.memory_store.get("walk").num_cells == cells
    finally:
        restarted.close()


def test_a_fast_camera_and_a_slow_model_with_latest(recording, ros_context):
    """30 Hz against a model several times slower: processed + dropped = received, and the frames taken are the
    newest each time (the lag stays bounded)."""
    bag, weights = recording
    live = Running(ros_context, base_params(weights, drop_policy="latest", queue_size=3))
    try:
        live.play(bag, rate=3.0)  # the 10 Hz recording at 30 Hz
        live.node.drain()
        assert live.wait_for(lambda: live.node.counts()["pending"] == 0, 20.0)
        counts = live.node.counts()
        dropped = sum(v for k, v in counts.items() if k.startswith("dropped_"))
        assert counts["received"] == 8 and counts["processed"] + dropped == 8, counts
        assert counts["processed"] >= 1
        stamps = [m["stamp"]["sec"] * 10 ** 9 + m["stamp"]["nanosec"] for m in live.detections]
        assert stamps == sorted(stamps)
    finally:
        live.close()


def test_the_parameter_file_names_declared_parameters_only():
    """configs/ros2/detic_memory.yaml: a --params-file of the node, every key one the node declares, each value of
    the declared default's type."""
    import yaml

    from detic_memory.ros2.node import PARAMETERS

    with open(os.path.join(REPO, "configs", "ros2", "detic_memory.yaml")) as f:
        params = yaml.safe_load(f)["detic_memory"]["ros__parameters"]
    assert set(params) <= set(PARAMETERS), set(params) - set(PARAMETERS)
    for name, value in params.items():
        default = PARAMETERS[name][0]
        assert isinstance(value, type(default)) or (isinstance(default, float) and isinstance(value, int)), name


def test_two_cameras_one_model_each_its_own_memory(recording, offline_run, ros_context, tmp_path):
    """Two camera namespaces fed the same recording, stream_per_camera: each camera's memory is run_stream's on the
    recording (its cells exactly, its features to float32 rounding: frames of the two cameras run in one batch, whose
    convolutions sum in another order than a single frame's, EmbodiedPredictor.batch), and each published its frames'
    detections."""
    bag, weights = recording
    stream, offline = offline_run
    reference = _tensors(torch.load(os.path.join(offline, "memory.pth"), weights_only=False)["streams"]["walk"])
    remaps = ["--ros-args"]
    for camera in ("front", "rear"):
        remaps += ["-r", f"{camera}/color/image:=/camera/color/image_raw",
                   "-r", f"{camera}/depth/image:=/camera/aligned_depth_to_color/image_raw",
                   "-r", f"{camera}/color/camera_info:=/camera/color/camera_info", "-r", f"{camera}/pose:=/pose"]
    path = str(tmp_path / "two.pth")
    live = Running(ros_context, base_params(weights, cameras=["front", "rear"], stream_per_camera=True,
                                            memory_path=path), cli_args=remaps)
    try:
        live.play(bag)
        assert live.wait_for(lambda: len(live.detections) == 2 * len(stream)), str(live.node.counts())
        live.node.drain()
        counts = live.node.counts()
        assert counts["received"] == counts["processed"] == 2 * len(stream), counts
        assert sorted(live.node.predictor.memory_store.stream_ids) == ["walk/front", "walk/rear"]
    finally:
        live.close()
    saved = torch.load(path, weights_only=False)
    for camera in ("front", "rear"):
        mine = _tensors(saved["streams"][f"walk/{camera}"])
        assert mine.keys() == reference.keys()
        for key in mine:
            if mine[key].is_floating_point():
                torch.testing.assert_close(mine[key], reference[key], rtol=1e-5, atol=1e-6, msg=(camera, key))
            else:
                assert torch.equal(mine[key], reference[key]), (camera, key)


def test_a_publisher_whose_qos_cannot_reach_the_node_is_warned_about_and_counted(recording, ros_context):
    """A best-effort camera publisher against input_qos DEFAULT (reliable): DDS delivers nothing, the node says so
    (and counts it in /diagnostics); with SENSOR_DATA the same publisher is received."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    _, weights = recording
    live = Running(ros_context, base_params(weights, input_qos="DEFAULT"))
    try:
        publisher = live.player.create_publisher(Image, "/camera/color/image_raw", qos_profile_sensor_data)
        assert live.wait_for(lambda: live.node.counts()["incompatible_publishers"] >= 1, 10.0)
        publisher.publish(Image(height=48, width=64, encoding="rgb8", step=192, data=bytes(48 * 192)))
        time.sleep(0.5)
        assert live.node.counts()["received"] == 0
    finally:
        live.close()
    live = Running(ros_context, base_params(weights, input_qos="SENSOR_DATA"))
    try:
        publisher = live.player.create_publisher(Image, "/camera/color/image_raw", qos_profile_sensor_data)
        assert live.wait_for(lambda: publisher.get_subscription_count() >= 1, 10.0)
        publisher.publish(Image(height=48, width=64, encoding="rgb8", step=192, data=bytes(48 * 192)))
        assert live.wait_for(lambda: live.node.counts()["received"] == 1, 10.0)
        assert live.node.counts()["incompatible_publishers"] == 0
    finally:
        live.close()
