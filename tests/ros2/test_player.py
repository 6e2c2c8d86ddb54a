"""tools/play_bag.py's player (detic_memory.ros2.player) into a stand-in node that keeps what is published: the
recording's messages with their own stamps, in bag order, and a looped pass stamped one span and one frame period
after the pass before. No DDS."""

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="ROS 2's Python client: make install installs it (requirements-ros2.txt)")

from detic_memory.data.streams import open_stream  # noqa: E402
from detic_memory.ros2.messages import decode_color, stamp_ns  # noqa: E402
from detic_memory.ros2.player import loop_shift, play_bag  # noqa: E402
from embodied_bench.synthetic.export_rosbag import export_rosbag  # noqa: E402
from embodied_bench.synthetic.generate import generate_split  # noqa: E402

COLOR = "/camera/color/image_raw"


class Publisher:
    def __init__(self, log, topic):
        self.log, self.topic = log, topic

    def publish(self, msg):
        self.log.append((self.topic, msg))

    def get_subscription_count(self):
        return 1


class Node:
    def __init__(self):
        self.log = []

    def create_publisher(self, cls, topic, qos):
        return Publisher(self.log, topic)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("player")
    generate_split(str(root / "split"), "test", 1, 1, 3, (32, 24), seed=4, progress=False)
    path = str(root / "walk")
    export_rosbag(str(root / "split" / "annotations.json"), path, "rosbag2", pose_topic=True, rate=10.0)
    return path


def test_a_recording_is_published_as_recorded_and_looped_later(bag):
    stream = open_stream(bag, pose_topic="/pose")
    node = Node()
    published = play_bag(node, bag, rate=0.0, loop=True, times=2, topics=[COLOR, "/pose"])
    assert published == {COLOR: 6, "/pose": 6}  # 3 frames and their 3 poses, twice
    colour = [msg for topic, msg in node.log if topic == COLOR]
    stamps = [stamp_ns(msg.header.stamp) for msg in colour]
    recorded = [int(round(frame.stamp * 1e9)) for frame in stream.frames]
    assert stamps[:3] == recorded
    for k, frame in enumerate(stream.frames):  # the pixels the bag reader reads
        assert np.array_equal(decode_color(colour[k], False), frame.load()[0])
    # the second pass: every stamp moved by the first pass's span of stamps (colour and pose) and one 100 ms period
    pose = [stamp_ns(msg.header.stamp) for topic, msg in node.log if topic == "/pose"]
    span = max(stamps[:3] + pose[:3]) - min(stamps[:3] + pose[:3])
    shift = span + 100_000_000
    assert stamps[3:] == [s + shift for s in stamps[:3]]
    assert pose[3:] == [s + shift for s in pose[:3]]


def test_the_loop_shift_is_the_span_and_the_busiest_topics_period():
    assert loop_shift({"/a": [10, 20, 30], "/b": [5, 35]}) == 30 + 10
    assert loop_shift({"/a": [7]}) == 1_000_000_000  # one message: one second
    assert loop_shift({}) == 0
