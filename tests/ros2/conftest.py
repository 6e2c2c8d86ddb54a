"""The live node's fixtures: a recording and weights for it, a ROS 2 context on its own domain, on the loopback."""
import os
import random

import pytest
import torch

from detic_memory import EmbodiedPredictor
from detic_memory.config import load_config
from detic_memory.data.streams import open_stream
from detic_memory.runtime.stream_runner import run_stream
from embodied_bench.synthetic.export_rosbag import export_rosbag
from embodied_bench.synthetic.generate import generate_split

from node_setup import CONFIG, OPTS


@pytest.fixture(scope="session")
def recording(tmp_path_factory):
    """A synthetic walk as a ROS 2 bag with /pose, random weights saved as a checkpoint (both sides load them)."""
    root = tmp_path_factory.mktemp("ros2")
    folder = str(root / "split")
    generate_split(folder, "test", 1, 2, 4, (64, 48), seed=3, progress=False)
    bag = str(root / "walk")
    export_rosbag(os.path.join(folder, "annotations.json"), bag, "rosbag2", pose_topic=True)
    torch.manual_seed(0)
    predictor = EmbodiedPredictor(load_config(CONFIG, ["MODEL.WEIGHTS", ""] + OPTS))
    weights = str(root / "weights.pth")
    torch.save({"model": predictor.model.state_dict()}, weights)
    return bag, weights


@pytest.fixture(scope="session")
def offline_run(recording, tmp_path_factory):
    """run_stream on the recording with its weights, as tools/run_stream.py runs it: (the stream, the run's folder,
    with detections.json and memory.pth), the reference the live node is held to."""
    bag, weights = recording
    stream = open_stream(bag, pose_topic="/pose", pair_tolerance=0.05)
    torch.manual_seed(0)
    offline = EmbodiedPredictor(load_config(CONFIG, ["MODEL.WEIGHTS", weights] + OPTS))
    folder = str(tmp_path_factory.mktemp("offline"))
    run_stream(offline, stream, folder, stream_id="walk", video=False, overlays=False, progress=False)
    return stream, folder


@pytest.fixture
def ros_domain(monkeypatch):
    """A random ROS_DOMAIN_ID with discovery on this host only, for this process and the processes it starts."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(random.randint(10, 200)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


@pytest.fixture
def ros_context(ros_domain):
    """An rclpy context of its own on that domain; shut down after."""
    rclpy = pytest.importorskip("rclpy")
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)
