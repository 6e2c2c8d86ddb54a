"""Frames of a live camera, assembled from its messages as they arrive (:class:`FrameAssembler`): colour and depth
paired by header stamp, the pose interpolated at the colour image's stamp, in bounded buffers, with a drop policy.
Plain Python and NumPy: :mod:`detic_memory.ros2` decodes the messages and feeds them in.

The pairing and the pose are the bag reader's (:mod:`detic_memory.data.streams.rosbag`), not a copy of them: a colour
image takes the depth image of nearest stamp within ``pair_tolerance`` seconds
(:func:`~detic_memory.data.streams.rosbag.pair_by_stamp`), and its pose is the lookup, at its stamp, of a
:class:`~detic_memory.data.streams.tf_tree.TransformTree` holding the pose messages as the time-stamped link of the
pose's body frame and the camera's mounting as a static link below it, held at most ``max_pose_age`` seconds beyond
the last pose (never extrapolated). A live recording's frames are therefore the frames, poses and depths its bag
gives.

Time is message time: "now" is the newest stamp received on any input, plus the seconds since the last message
arrived when the caller says how long the inputs have been quiet (so that the last frames of a stream that stops are
decided too). A colour image waits at most ``max(pair_tolerance, max_pose_age)`` seconds of message time for its
depth partner, its pose and the camera's intrinsics; then it is dropped and counted by reason
(:data:`DROP_REASONS`). Every colour image received is taken once or dropped once.

``drop_policy``: ``"latest"`` takes only the newest complete frame when several are ready (the model is slower than
the camera: the older ones are dropped as ``queue``), so the lag stays bounded; ``"never"`` takes every complete frame
in stamp order. Either way at most ``queue_size`` colour images wait; beyond, the oldest is dropped as ``queue``.
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Deque, Dict, List, Optional, Tuple

import numpy as np

from ..data.streams.rosbag import pair_by_stamp
from ..data.streams.tf_tree import TFError, TransformTree

__all__ = ["DROP_POLICIES", "DROP_REASONS", "LiveFrame", "FrameAssembler", "mount_transform"]

DROP_POLICIES = ("latest", "never")
DROP_REASONS = ("no_depth_partner", "no_pose", "no_camera_info", "bad_message", "queue")
NS = 1_000_000_000
WORLD, BODY, CAMERA = "world", "body", "camera"  # the assembler's own tree: world -> body (poses) -> camera (mount)


def mount_transform(mount) -> Tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion x y z w) of a camera mounting given as 7 numbers ``x y z qx qy qz qw`` (the camera's
    optical frame in the pose's body frame), or a ValueError naming what is wrong."""
    values = np.asarray(mount, dtype=np.float64).reshape(-1)
    if values.shape != (7,) or not np.isfinite(values).all():
        raise ValueError(f"camera_mount must be 7 finite numbers x y z qx qy qz qw, got {values.tolist()}")
    if np.linalg.norm(values[3:]) < 1e-9:
        raise ValueError(f"camera_mount's quaternion {values[3:].tolist()} has zero length")
    return values[:3], values[3:]


@dataclass
class LiveFrame:
    """One complete frame: the colour image's ``stamp`` (ns) and ``frame_id``, RGB H x W x 3 uint8, depth H x W
    float32 metres, intrinsics 3 x 3 and camera-to-world pose 4 x 4 (float64), the camera it came from."""

    stamp: int
    frame_id: str
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    pose: np.ndarray
    camera: str = ""
    index: int = 0  # the frame's position among the frames this assembler gave


@dataclass
class _Color:
    stamp: int
    frame_id: str
    rgb: np.ndarray


@dataclass
class FrameAssembler:
    """One camera's frames from its colour, depth, CameraInfo and pose messages (see the module's documentation).

    ``camera_mount``: 7 numbers ``x y z qx qy qz qw``, the optical frame in the pose's body frame (identity: the
    poses are the optical frame's). Counts: ``received`` (by input), ``dropped`` (by reason), ``taken``."""

    pair_tolerance: float = 0.02
    max_pose_age: float = 0.1
    drop_policy: str = "latest"
    queue_size: int = 10
    camera_mount: Tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    camera: str = ""
    received: Dict[str, int] = field(default_factory=lambda: {"color": 0, "depth": 0, "camera_info": 0, "pose": 0})
    dropped: Dict[str, int] = field(default_factory=lambda: {reason: 0 for reason in DROP_REASONS})
    taken: int = 0

    def __post_init__(self):
        if self.drop_policy not in DROP_POLICIES:
            raise ValueError(f"drop_policy {self.drop_policy!r}: expected one of {DROP_POLICIES}")
        if not (self.pair_tolerance >= 0 and self.max_pose_age >= 0 and int(self.queue_size) >= 1):
            raise ValueError(f"pair_tolerance {self.pair_tolerance} and max_pose_age {self.max_pose_age} must be >= 0 "
                             f"s and queue_size {self.queue_size} >= 1")
        translation, quaternion = mount_transform(self.camera_mount)
        self._colors: Deque[_Color] = collections.deque()
        self._depths: Deque[Tuple[int, np.ndarray]] = collections.deque()
        self._tree = TransformTree()
        self._tree.add(BODY, CAMERA, 0, tuple(translation), tuple(quaternion), static=True)
        self._pose_stamps: List[int] = []
        self._intrinsics: Optional[np.ndarray] = None
        self._info_size: Optional[Tuple[int, int]] = None
        self.now = None  # the newest stamp received (ns)

    # ------------------------------------------------------------------------------------------------ inputs
    def _tick(self, stamp: int) -> None:
        self.now = stamp if self.now is None else max(self.now, stamp)

    def add_color(self, stamp: int, frame_id: str, rgb: np.ndarray) -> None:
        self.received["color"] += 1
        self._tick(stamp)
        self._colors.append(_Color(int(stamp), frame_id, rgb))
        while len(self._colors) > int(self.queue_size):
            self._colors.popleft()
            self.dropped["queue"] += 1

    def add_depth(self, stamp: int, depth: np.ndarray) -> None:
        self.received["depth"] += 1
        self._tick(stamp)
        self._depths.append((int(stamp), depth))

    def set_camera_info(self, intrinsics, width: int, height: int, stamp: Optional[int] = None) -> None:
        self.received["camera_info"] += 1
        if stamp is not None:
            self._tick(stamp)
        self._intrinsics = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3)
        self._info_size = (int(height), int(width))

    def add_pose(self, stamp: int, position, quaternion) -> None:
        """A pose of the body frame in the world (``position`` x y z, ``quaternion`` x y z w); a ValueError (the
        message is counted as bad) for a non-finite one or a quaternion of zero length."""
        self.received["pose"] += 1
        position, quaternion = np.asarray(position, np.float64), np.asarray(quaternion, np.float64)
        if not (np.isfinite(position).all() and np.isfinite(quaternion).all()) or np.linalg.norm(quaternion) < 1e-9:
            self.dropped["bad_message"] += 1
            raise ValueError(f"a pose at {stamp / NS:.9f} s is not finite or its quaternion has zero length: "
                             f"{position.tolist()} {quaternion.tolist()}")
        self._tick(stamp)
        self._tree.add(WORLD, BODY, int(stamp), tuple(position), tuple(quaternion))
        self._pose_stamps.append(int(stamp))

    def bad_message(self) -> None:
        """A message that could not be decoded (counted; nothing kept)."""
        self.dropped["bad_message"] += 1

    @property
    def pending(self) -> int:
        """Colour images waiting for their partner, pose or intrinsics."""
        return len(self._colors)

    # ------------------------------------------------------------------------------------------------ frames
    def take(self, quiet_s: float = 0.0) -> List[LiveFrame]:
        """The frames complete now, by the drop policy (see the module's documentation); ``quiet_s``: seconds since
        the last message arrived, added to message time."""
        if self.now is None:
            return []
        now = self.now + int(round(max(quiet_s, 0.0) * NS))
        wait = int(round(max(self.pair_tolerance, self.max_pose_age) * NS))
        ready: List[LiveFrame] = []
        kept: Deque[_Color] = collections.deque()
        while self._colors:
            color = self._colors.popleft()
            frame, reason = self._complete(color, now)
            if frame is not None:
                ready.append(frame)
            elif reason is not None and now >= color.stamp + wait:
                self.dropped[reason] += 1
            elif reason == "bad_message":
                self.dropped[reason] += 1
            else:
                kept.append(color)
        self._colors = kept
        if self.drop_policy == "latest" and len(ready) > 1:
            self.dropped["queue"] += len(ready) - 1
            ready = ready[-1:]
        for frame in ready:
            frame.index = self.taken
            self.taken += 1
        self._forget(now - 2 * wait - NS)
        return ready

    def _complete(self, color: _Color, now: int):
        """(the frame, None) when ``color`` is complete, else (None, what it waits for or why it cannot be)."""
        if not self._depths:
            return None, "no_depth_partner"
        stamps = np.fromiter((s for s, _ in self._depths), dtype=np.int64, count=len(self._depths))
        order = np.argsort(stamps, kind="stable")
        nearest, within = pair_by_stamp([color.stamp], stamps[order], self.pair_tolerance)
        tolerance = int(round(self.pair_tolerance * NS))
        # a depth stamped later than the partner's may still arrive until one at or after the colour's stamp has, or
        # message time is past the tolerance
        settled = stamps.max() >= color.stamp or now > color.stamp + tolerance
        if not within[0] or not settled:
            return None, "no_depth_partner"
        depth = self._depths[int(order[nearest[0]])][1]
        if self._intrinsics is None:
            return None, "no_camera_info"
        if not self._pose_stamps:
            return None, "no_pose"
        has_later_pose = max(self._pose_stamps) >= color.stamp
        if not has_later_pose and now < color.stamp + int(round(self.max_pose_age * NS)):
            return None, "no_pose"  # the pose after the stamp may still come: interpolate rather than hold
        try:
            pose = self._tree.lookup(WORLD, CAMERA, color.stamp, max_time_diff=self.max_pose_age)
        except TFError:
            return None, "no_pose"
        if depth.shape != color.rgb.shape[:2] or self._info_size != color.rgb.shape[:2]:
            return None, "bad_message"
        return LiveFrame(color.stamp, color.frame_id, color.rgb, depth, self._intrinsics.copy(), pose,
                         camera=self.camera), None

    def _forget(self, before: int) -> None:
        """Depths and poses no colour image still waiting can use."""
        oldest = min((c.stamp for c in self._colors), default=self.now)
        limit = min(before, oldest - int(round(self.pair_tolerance * NS)) - 1)
        while len(self._depths) > 1 and self._depths[0][0] < limit:
            self._depths.popleft()
        self._tree.forget_before(limit - int(round(self.max_pose_age * NS)))
        self._pose_stamps = [s for s in self._pose_stamps if s >= limit - int(round(self.max_pose_age * NS))] or \
            self._pose_stamps[-1:]

