"""The live node's message conversions (detic_memory.ros2.messages) on rclpy's own message objects, against
hand-made pixels, stamps and poses: no DDS, no model."""
import json

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="ROS 2's Python client: make install installs it (requirements-ros2.txt)")

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from detic_memory.data.streams.rosbag import BagError  # noqa: E402
from detic_memory.ros2.messages import (  # noqa: E402
    camera_info_matrix,
    decode_color,
    decode_depth,
    detections_json,
    pose_of,
    stamp_ns,
    time_of,
)


def image(encoding, pixels, step=None, bigendian=0):
    """An rclpy Image of ``pixels`` (H x W [x C]), each row padded to ``step`` bytes."""
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1).view(np.uint8).reshape(h, -1)
    step = step or row.shape[1]
    padded = np.zeros((h, step), np.uint8)
    padded[:, :row.shape[1]] = row
    return Image(height=h, width=w, encoding=encoding, is_bigendian=bigendian, step=step, data=padded.tobytes())


def test_colour_encodings_become_rgb_whatever_the_row_padding():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    alpha = np.full((2, 3, 1), 255, np.uint8)
    cases = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "rgba8": np.concatenate([rgb, alpha], -1),
             "bgra8": np.concatenate([rgb[..., ::-1], alpha], -1)}
    for encoding, pixels in cases.items():
        got = decode_color(image(encoding, np.ascontiguousarray(pixels), step=16), False)
        assert got.dtype == np.uint8 and np.array_equal(got, rgb), encoding
    grey = np.array([[0, 7, 255], [1, 2, 3]], np.uint8)
    assert np.array_equal(decode_color(image("mono8", grey), False), np.repeat(grey[..., None], 3, axis=2))
    with pytest.raises(BagError, match="unknown colour encoding 'yuv422'"):
        decode_color(image("yuv422", np.zeros((2, 4), np.uint8)), False)
    with pytest.raises(BagError):  # fewer bytes than height x step
        decode_color(Image(height=2, width=3, encoding="rgb8", step=9, data=bytes(10)), False)


def test_depth_in_millimetres_or_metres_becomes_metres():
    mm = np.array([[0, 1000, 1500], [250, 65535, 2]], np.uint16)
    np.testing.assert_array_equal(decode_depth(image("16UC1", mm, step=8), 1000.0),
                                  np.array([[0, 1, 1.5], [0.25, 65.535, 0.002]], np.float32))
    np.testing.assert_array_equal(decode_depth(image("16UC1", mm.astype(">u2"), bigendian=1), 1000.0)[0], [0, 1, 1.5])
    metres = np.array([[0.5, np.nan, 2.0]], np.float32)
    np.testing.assert_array_equal(decode_depth(image("32FC1", metres), 1000.0), metres)
    with pytest.raises(BagError, match="unknown depth encoding 'rgb8'"):
        decode_depth(image("rgb8", np.zeros((1, 1, 3), np.uint8)), 1000.0)


def test_camera_info_and_stamps():
    info = CameraInfo(width=64, height=48, k=[40.0, 0.0, 31.5, 0.0, 41.0, 23.5, 0.0, 0.0, 1.0])
    K, width, height = camera_info_matrix(info)
    assert (width, height) == (64, 48) and K[1, 1] == 41.0 and K[0, 2] == 31.5
    with pytest.raises(ValueError, match="without a calibration"):
        camera_info_matrix(CameraInfo(width=64, height=48))  # an uncalibrated camera publishes zeros
    assert stamp_ns(Time(sec=3, nanosec=5)) == 3_000_000_005
    t = time_of(12_000_000_007)
    assert (t.sec, t.nanosec) == (12, 7)


def test_the_three_pose_messages():
    stamped = PoseStamped()
    stamped.header.stamp, stamped.header.frame_id = Time(sec=1, nanosec=2), "/map"
    stamped.pose.position.x, stamped.pose.orientation.w = 1.5, 1.0
    odometry = Odometry()
    odometry.header.stamp, odometry.header.frame_id = Time(sec=1, nanosec=2), "odom"
    odometry.pose.pose.position.y, odometry.pose.pose.orientation.z = 2.5, 1.0
    odometry.pose.pose.orientation.w = 0.0  # a Quaternion message starts as the identity (w = 1)
    covariance = PoseWithCovarianceStamped()
    covariance.header.frame_id = "map"
    covariance.pose.pose.position.z, covariance.pose.pose.orientation.x = -1.0, 1.0
    covariance.pose.pose.orientation.w = 0.0
    assert pose_of(stamped, "pose") == (1_000_000_002, "map", (1.5, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert pose_of(odometry, "odometry") == (1_000_000_002, "odom", (0.0, 2.5, 0.0), (0.0, 0.0, 1.0, 0.0))
    assert pose_of(covariance, "pose_with_covariance") == (0, "map", (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))


def test_detections_json_is_the_records_with_their_stamp_and_class():
    records = [{"image_id": 1, "bbox": [1.0, 2.0, 3.0, 4.0], "score": 0.5, "category_id": 2}]
    message = json.loads(detections_json(5_000_000_001, "cam", records, ["mug", "chair"]))
    assert message == {"stamp": {"sec": 5, "nanosec": 1}, "frame_id": "cam",
                       "detections": [{"bbox": [1.0, 2.0, 3.0, 4.0], "score": 0.5, "category_id": 2,
                                       "class": "chair"}]}


class Fields:
    """A stand-in message: keyword fields, nested ones made on first use by the subclasses below."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


def vision_msgs_module(humble):
    """A stand-in for ``vision_msgs.msg`` (not on PyPI) with vision_msgs 4's layout (Humble and later) or the older
    one, with the fields detection_2d_array writes."""
    class Center(Fields):
        def __init__(self):
            if humble:
                super().__init__(position=Fields(x=0.0, y=0.0), theta=0.0)
            else:
                super().__init__(x=0.0, y=0.0, theta=0.0)

    class BoundingBox2D(Fields):
        def __init__(self):
            super().__init__(center=Center(), size_x=0.0, size_y=0.0)

    class Detection2D(Fields):
        def __init__(self, header=None):
            super().__init__(header=header, results=[], bbox=BoundingBox2D(), **({"id": ""} if humble else {}))

    class ObjectHypothesisWithPose(Fields):
        def __init__(self):
            if humble:
                super().__init__(hypothesis=Fields(class_id="", score=0.0))
            else:
                super().__init__(id="", score=0.0)

    class Detection2DArray(Fields):
        def __init__(self, header=None):
            super().__init__(header=header, detections=[])

    return Fields(Detection2DArray=Detection2DArray, Detection2D=Detection2D,
                  ObjectHypothesisWithPose=ObjectHypothesisWithPose)


@pytest.mark.parametrize("humble", [True, False], ids=["vision_msgs4", "older"])
def test_detections_as_vision_msgs_boxes_centred_in_pixels(humble):
    from std_msgs.msg import Header

    from detic_memory.ros2.messages import detection_2d_array

    header = Header(frame_id="cam")
    records = [{"bbox": [10.0, 20.0, 4.0, 6.0], "score": 0.75, "category_id": 1},
               {"bbox": [0.0, 0.0, 1.0, 1.0], "score": 0.5, "category_id": 2}]
    out = detection_2d_array(records, ["mug", "chair"], header, vision_msgs_module(humble))
    assert out.header is header and len(out.detections) == 2
    first = out.detections[0]
    centre = first.bbox.center.position if humble else first.bbox.center
    assert (centre.x, centre.y, first.bbox.size_x, first.bbox.size_y) == (12.0, 23.0, 4.0, 6.0)
    [hypothesis] = first.results
    got = (hypothesis.hypothesis.class_id, hypothesis.hypothesis.score) if humble else (hypothesis.id, hypothesis.score)
    assert got == ("mug", 0.75)
    second = out.detections[1].results[0]
    assert (second.hypothesis.class_id if humble else second.id) == "chair"
    if humble:
        assert [d.id for d in out.detections] == ["0", "1"]
