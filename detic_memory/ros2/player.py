"""A recording played into ROS 2 (``tools/play_bag.py``): a ROS 1 / ROS 2 / MCAP bag's image, CameraInfo and pose
messages read with rosbags and published with rclpy, with their own stamps, in bag order, at the recording's pace
times ``rate`` (or as fast as they go, ``rate`` 0), so that the live node can be tried on a recording without the ROS 2
command line. Looped, each pass after the first is stamped later than the one before (by the recording's span of
stamps and one frame period), so that a node sees time go on rather than jump back."""
from __future__ import annotations

import importlib
import time
from typing import Dict, Iterator, Optional, Sequence, Tuple

import numpy as np

from ..data.streams.rosbag import CAMERA_INFO, COMPRESSED, IMAGE, POSE_TYPES, open_reader
from .messages import stamp_ns, time_of

__all__ = ["PLAYED_TYPES", "ros_message", "bag_messages", "play_bag", "loop_shift"]

PLAYED_TYPES = (IMAGE, COMPRESSED, CAMERA_INFO) + POSE_TYPES


def _ros_class(msgtype: str):
    """The rclpy message class of a rosbags type name (``sensor_msgs/msg/Image``)."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def ros_message(value, cls):
    """The rclpy message of class ``cls`` holding what the deserialised rosbags message ``value`` holds (field by
    field; byte arrays as bytes)."""
    out = cls()
    for name, kind in cls.get_fields_and_field_types().items():
        if not hasattr(value, name):
            continue  # a ROS 1 message's missing field keeps its default
        field = getattr(value, name)
        default = getattr(out, name)
        if hasattr(default, "get_fields_and_field_types"):
            setattr(out, name, ros_message(field, type(default)))
        elif kind in ("sequence<uint8>", "uint8[]") or kind.startswith("uint8["):
            setattr(out, name, np.asarray(field, dtype=np.uint8).tobytes())
        elif isinstance(field, np.ndarray):
            setattr(out, name, field.tolist())
        else:
            setattr(out, name, field)
    return out


def bag_messages(path: str, topics: Optional[Sequence[str]] = None) -> Iterator[Tuple[str, int, object]]:
    """(topic, bag time ns, rclpy message) of every message of the played types (or of ``topics``) in bag order."""
    with open_reader(path) as reader:
        conns = [c for c in reader.connections
                 if (c.topic in topics if topics else c.msgtype in PLAYED_TYPES)]
        if not conns:
            raise ValueError(f"{path}: no topic to play (topics {sorted({c.topic for c in reader.connections})})")
        classes = {c.topic: _ros_class(c.msgtype) for c in conns}
        for conn, bag_time, raw in reader.messages(conns):
            yield conn.topic, int(bag_time), ros_message(reader.deserialize(raw, conn.msgtype), classes[conn.topic])


def play_bag(node, path: str, rate: float = 1.0, loop: bool = False, topics: Optional[Sequence[str]] = None,
             qos=None, times: int = 0, stop=None, wait_for_subscribers: float = 5.0) -> Dict[str, int]:
    """Publish the bag at ``path`` from ``node`` (one publisher a topic, the bag's topic names), once every topic has
    a subscriber or ``wait_for_subscribers`` seconds have passed; ``rate``: the recording's pace times this (0: no
    waiting); ``loop``: again from the start until ``stop()`` is true (or ``times`` passes, when given). Returns the
    messages published by topic."""
    from rclpy.qos import qos_profile_sensor_data

    with open_reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections
                 if (c.topic in topics if topics else c.msgtype in PLAYED_TYPES)}
    publishers = {topic: node.create_publisher(_ros_class(msgtype), topic, qos or qos_profile_sensor_data)
                  for topic, msgtype in types.items()}
    # the first messages of a best-effort topic are lost to a subscriber not yet matched: wait for one a topic
    end = time.monotonic() + wait_for_subscribers
    while time.monotonic() < end and not all(p.get_subscription_count() for p in publishers.values()):
        time.sleep(0.05)
    published: Dict[str, int] = {}
    passes, offset, shift, stamps = 0, 0, 0, {}
    while True:
        started, first = time.monotonic(), None
        for topic, bag_time, msg in bag_messages(path, topics):
            if stop is not None and stop():
                return published
            first = bag_time if first is None else first
            if rate > 0:
                wait = (bag_time - first) / 1e9 / rate - (time.monotonic() - started)
                if wait > 0:
                    time.sleep(wait)
            if passes == 0:
                stamps.setdefault(topic, []).append(stamp_ns(msg.header.stamp))
            elif offset:
                msg.header.stamp = time_of(stamp_ns(msg.header.stamp) + offset)
            publishers[topic].publish(msg)
            published[topic] = published.get(topic, 0) + 1
        passes += 1
        if not loop or (times and passes >= times) or (stop is not None and stop()):
            return published
        shift = shift or loop_shift(stamps)  # from the first pass's stamps, once
        offset += shift


def loop_shift(stamps: Dict[str, list]) -> int:
    """Nanoseconds each looped pass is stamped after the one before: the span of the recording's header stamps and
    one period (the median step) of its busiest topic."""
    every = [s for values in stamps.values() for s in values]
    if not every:
        return 0
    busiest = np.sort(np.asarray(max(stamps.values(), key=len), dtype=np.int64))
    steps = np.diff(busiest)
    period = int(np.median(steps[steps > 0])) if (steps > 0).any() else 1_000_000_000
    return int(max(every) - min(every)) + period
