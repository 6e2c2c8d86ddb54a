"""``python -m detic_memory.ros2`` as a process, as a robot runs it: parameters from a --params-file, topics remapped
on the command line, SIGINT (Ctrl-C) and SIGTERM (a launch system stopping it) both ending it with its memory saved,
and a mistake in its parameters one line and exit status 2, no traceback."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
import yaml

rclpy = pytest.importorskip("rclpy", reason="ROS 2's Python client: make install installs it (requirements-ros2.txt)")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from detic_memory.ros2.player import play_bag  # noqa: E402

from helpers import REPO  # noqa: E402
from node_setup import CONFIG, OPTS, PLAYED, REMAP, base_params  # noqa: E402

pytestmark = pytest.mark.slow  # a fresh interpreter with torch, Detectron2 and rclpy per test


@pytest.fixture
def ros_env(ros_domain):
    """The node process's environment: the test's ROS 2 domain, one torch thread."""
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO)


def start(params_file, env):
    return subprocess.Popen([sys.executable, "-m", "detic_memory.ros2", *REMAP, "--params-file", str(params_file)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stop(process):
    if process.poll() is None:
        process.kill()
    return process.communicate(timeout=30)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_the_node_with_its_memory_saved(recording, ros_env, ros_context, tmp_path, sig):
    bag, weights = recording
    memory = tmp_path / "home.pth"
    params = base_params(weights, memory_path=str(memory), map_period=10.0)
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump({"detic_memory": {"ros__parameters": params}}))
    process = start(params_file, ros_env)
    node = rclpy.create_node("player", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    detections = []
    node.create_subscription(String, "/detic_memory/detections", lambda m: detections.append(json.loads(m.data)), 100)
    try:
        # the node's subscriptions appear once its model is built: play_bag waits for them
        end = time.monotonic() + 120
        while time.monotonic() < end and node.count_publishers("/detic_memory/detections") == 0:
            assert process.poll() is None, stop(process)
            executor.spin_once(timeout_sec=0.1)
        assert node.count_publishers("/detic_memory/detections") == 1, stop(process)
        published = play_bag(node, bag, rate=2.0, qos=QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
                             topics=PLAYED,
                             wait_for_subscribers=30.0)
        assert published["/camera/color/image_raw"] == 8
        end = time.monotonic() + 120
        while time.monotonic() < end and len(detections) < 8:
            executor.spin_once(timeout_sec=0.1)
        assert len(detections) == 8, stop(process)
        assert not memory.exists()  # nothing saved before the signal (no autosave)
        process.send_signal(sig)
        out, err = process.communicate(timeout=60)
    finally:
        stop(process)
        executor.shutdown()
        node.destroy_node()
    assert process.returncode == 0, err
    assert "Traceback" not in err, err
    saved = torch.load(str(memory), weights_only=False)
    assert list(saved["streams"]) == ["walk"]
    state = saved["streams"]["walk"]["state"]
    assert len(state["keys"]) > 0 and int(state["frame"]) == 8  # the cells of the 8 frames written


def test_a_wrong_parameter_is_one_line_and_exit_status_2(ros_env, tmp_path):
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump({"detic_memory": {"ros__parameters": {
        "config_file": CONFIG, "opts": OPTS, "pose_type": "gps"}}}))
    process = start(params_file, ros_env)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 2, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == ["detic_memory: parameter pose_type 'gps': expected one of ('odometry', 'pose', "
                     "'pose_with_covariance', 'tf')"], err
