"""ROS 2 messages to and from the plugin's arrays, for the live node (:mod:`detic_memory.ros2.node`): colour and depth
images decoded as the bag reader decodes them (:func:`~detic_memory.data.streams.rosbag.decode_color`,
:func:`~detic_memory.data.streams.rosbag.decode_depth`), poses, detections as JSON, the memory's map as an
``OccupancyGrid`` (the cells of ``tools/export_map.py``'s ``map.pgm``), its objects as RViz markers, pictures as
``Image``."""
from __future__ import annotations

import json
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose
from nav_msgs.msg import MapMetaData, OccupancyGrid
from sensor_msgs.msg import Image
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from ..data.streams.rosbag import decode_color, decode_depth
from ..data.streams.tf_tree import frame_name, stamp_ns
from ..maps.files import FREE_PIXEL, OCCUPIED, occupancy_image

__all__ = ["POSE_TYPES", "decode_color", "decode_depth", "stamp_ns", "frame_name", "pose_of", "camera_info_matrix",
           "detections_json", "detection_2d_array", "occupancy_grid", "object_markers", "image_message", "time_of"]

POSE_TYPES = ("odometry", "pose", "pose_with_covariance", "tf")


def time_of(stamp: int) -> Time:
    """A ``builtin_interfaces/Time`` of ``stamp`` nanoseconds."""
    return Time(sec=int(stamp // 1_000_000_000), nanosec=int(stamp % 1_000_000_000))


def pose_of(msg, pose_type: str) -> Tuple[int, str, Tuple[float, float, float], Tuple[float, float, float, float]]:
    """(stamp ns, parent frame, position, quaternion x y z w) of an ``Odometry``, ``PoseStamped`` or
    ``PoseWithCovarianceStamped``."""
    pose = msg.pose if pose_type == "pose" else msg.pose.pose
    p, q = pose.position, pose.orientation
    return (stamp_ns(msg.header.stamp), frame_name(msg.header.frame_id), (p.x, p.y, p.z), (q.x, q.y, q.z, q.w))


def camera_info_matrix(msg) -> Tuple[np.ndarray, int, int]:
    """(K 3 x 3, width, height) of a ``CameraInfo``; a ValueError for one without a calibration."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"a CameraInfo without a calibration (K = {K.reshape(-1).tolist()})")
    return K, int(msg.width), int(msg.height)


def detections_json(stamp: int, frame_id: str, records: Sequence[Dict], names: Sequence[str]) -> str:
    """One frame's detections as the node publishes them: the stamp, the frame and each record of
    ``detections.json`` (``bbox`` XYWH, ``score``, ``category_id`` = class index + 1) with its class name."""
    return json.dumps({"stamp": {"sec": int(stamp // 1_000_000_000), "nanosec": int(stamp % 1_000_000_000)},
                       "frame_id": frame_id,
                       "detections": [{"bbox": r["bbox"], "score": r["score"], "category_id": r["category_id"],
                                       "class": names[r["category_id"] - 1]} for r in records]})


def detection_2d_array(records: Sequence[Dict], names: Sequence[str], header: Header, vision_msgs):
    """One frame's detections as a ``vision_msgs/Detection2DArray`` with ``header`` (the image's), from the module
    ``vision_msgs.msg`` given (a ROS 2 install's; not on PyPI). Each detection: its box's centre and size in pixels,
    one hypothesis (the class name as ``class_id``, the score), ``id`` the detection's rank in the frame. Written
    for vision_msgs 4 (Humble and later: ``hypothesis.class_id``, ``center.position``) and for the older layout
    (``id`` and ``score`` on the hypothesis, ``center.x``)."""
    out = vision_msgs.Detection2DArray(header=header)
    for k, record in enumerate(records):
        x, y, w, h = (float(v) for v in record["bbox"])
        detection = vision_msgs.Detection2D(header=header)
        if hasattr(detection, "id"):
            detection.id = str(k)
        box = detection.bbox
        if hasattr(box.center, "position"):
            box.center.position.x, box.center.position.y = x + w / 2, y + h / 2
        else:
            box.center.x, box.center.y = x + w / 2, y + h / 2
        box.size_x, box.size_y = w, h
        result = vision_msgs.ObjectHypothesisWithPose()
        name, score = names[record["category_id"] - 1], float(record["score"])
        if hasattr(result, "hypothesis"):
            result.hypothesis.class_id, result.hypothesis.score = name, score
        else:
            result.id, result.score = name, score
        detection.results.append(result)
        out.detections.append(detection)
    return out


def occupancy_grid(smap, header: Header) -> OccupancyGrid:
    """The memory's map as an ``OccupancyGrid``: the cells of ``map.pgm`` (an object cell occupied, 100; an observed
    cell free, 0; the rest unknown, -1), row 0 the lowest row of cells, the origin the corner of the lowest-left cell
    (``map.yaml``'s)."""
    picture = occupancy_image(smap)  # row 0: the top
    values = np.full(picture.shape, -1, dtype=np.int8)
    values[picture == OCCUPIED] = 100
    values[picture == FREE_PIXEL] = 0
    grid = OccupancyGrid(header=header)
    info = MapMetaData(resolution=float(smap.cell_size), width=int(picture.shape[1]), height=int(picture.shape[0]))
    lo, _ = smap.bounds()
    origin = Pose()
    origin.position.x, origin.position.y = (float(v) for v in np.asarray(lo) * smap.cell_size)
    origin.orientation.w = 1.0
    info.origin = origin
    grid.info = info
    grid.data = np.flipud(values).reshape(-1).tolist()
    return grid


def object_markers(smap, header: Header, lifetime_s: float, highlight: Optional[List[int]] = None,
                   namespace: str = "objects") -> MarkerArray:
    """The map's objects as RViz markers in ``header``'s frame: a box of each object's extent (ground plane, 0.1 m
    tall) and its class name above it, living ``lifetime_s`` seconds; the objects of ``highlight`` (their ids, e.g. a
    query's answer) red, the others grey."""
    out = MarkerArray()
    clear = Marker(header=header, action=Marker.DELETEALL, ns=namespace)
    out.markers.append(clear)
    life = Duration(sec=int(lifetime_s), nanosec=int((lifetime_s % 1) * 1e9))
    highlight = set(highlight or [])
    for obj in smap.objects:
        centre = (np.asarray(obj.extent_min, dtype=np.float64) + np.asarray(obj.extent_max, dtype=np.float64)) / 2
        size = np.asarray(obj.size, dtype=np.float64)
        box = Marker(header=header, ns=namespace, id=2 * int(obj.id), type=Marker.CUBE, action=Marker.ADD,
                     lifetime=life)
        box.pose.position.x, box.pose.position.y, box.pose.position.z = float(centre[0]), float(centre[1]), 0.05
        box.pose.orientation.w = 1.0
        box.scale.x, box.scale.y, box.scale.z = max(float(size[0]), 0.05), max(float(size[1]), 0.05), 0.1
        red = int(obj.id) in highlight
        box.color.r, box.color.g, box.color.b, box.color.a = (1.0, 0.1, 0.1, 0.9) if red else (0.6, 0.6, 0.6, 0.6)
        text = Marker(header=header, ns=namespace, id=2 * int(obj.id) + 1, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, lifetime=life, text=f"{obj.name} {obj.score:.2f}")
        text.pose.position.x, text.pose.position.y, text.pose.position.z = float(centre[0]), float(centre[1]), 0.4
        text.pose.orientation.w = 1.0
        text.scale.z = 0.25
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        out.markers += [box, text]
    return out


def image_message(picture: np.ndarray, header: Header) -> Image:
    """An rgb8 ``Image`` of an H x W x 3 uint8 picture."""
    picture = np.ascontiguousarray(picture, dtype=np.uint8)
    return Image(header=header, height=int(picture.shape[0]), width=int(picture.shape[1]), encoding="rgb8",
                 is_bigendian=0, step=int(picture.shape[1] * 3), data=picture.tobytes())
