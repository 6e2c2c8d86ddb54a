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

Waiting is by input, so that messages of several topics arriving out of order decide nothing early: a colour image
is paired once a depth image stamped at or after it has arrived (or the depth input has been quiet for
``input_timeout`` seconds), and posed once a pose stamped at or after it has arrived (interpolated) or the pose input
has been quiet for ``input_timeout`` seconds (then the last pose is held, if within ``max_pose_age`` of the stamp); a
colour image without intrinsics waits as long. Then it is dropped and counted by reason (:data:`DROP_REASONS`). Every
colour image received is taken once or dropped once. Quiet means by ``clock`` (seconds, default ``time.monotonic``):
``input_timeout`` is wall time, so a busy process that delays its callbacks must not be mistaken for a quiet input;
``pair_tolerance`` and ``max_pose_age`` are stamp time.

``drop_policy``: ``"latest"`` takes only the newest complete frame when several are ready (the model is slower than
the camera: the older ones are dropped as ``queue``), so the lag stays bounded; ``"never"`` takes every complete frame
in stamp order. Either way at most ``queue_size`` colour images wait; beyond, the oldest is dropped as ``queue``.
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Callable, Deque, Dict, List, Optional, Tuple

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
    arrived: float  # clock() when it came


@dataclass
class FrameAssembler:
    """One camera's frames from its colour, depth, CameraInfo and pose messages (see the module's documentation).

    ``camera_mount``: 7 numbers ``x y z qx qy qz qw``, the optical frame in the pose's body frame (identity: the
    poses are the optical frame's). Counts: ``received`` (by input), ``dropped`` (by reason), ``taken``; ``problems``:
    what made the last bad frames bad, for the node to log."""

    pair_tolerance: float = 0.02
    max_pose_age: float = 0.1
    input_timeout: float = 1.0
    drop_policy: str = "latest"
    queue_size: int = 10
    camera_mount: Tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    camera: str = ""
    received: Dict[str, int] = field(default_factory=lambda: {"color": 0, "depth": 0, "camera_info": 0, "pose": 0})
    dropped: Dict[str, int] = field(default_factory=lambda: {reason: 0 for reason in DROP_REASONS})
    taken: int = 0
    clock: Callable[[], float] = time.monotonic
    problems: Deque[str] = field(default_factory=lambda: collections.deque(maxlen=20))  # why frames were bad (newest)

    def __post_init__(self):
        if self.drop_policy not in DROP_POLICIES:
            raise ValueError(f"drop_policy {self.drop_policy!r}: expected one of {DROP_POLICIES}")
        if not (self.pair_tolerance >= 0 and self.max_pose_age >= 0 and self.input_timeout >= 0
                and int(self.queue_size) >= 1):
            raise ValueError(f"pair_tolerance {self.pair_tolerance}, max_pose_age {self.max_pose_age} and input_timeout "
                             f"{self.input_timeout} must be >= 0 s and queue_size {self.queue_size} >= 1")
        translation, quaternion = mount_transform(self.camera_mount)
        self._colors: Deque[_Color] = collections.deque()
        self._depths: Deque[Tuple[int, np.ndarray]] = collections.deque()
        self._tree = TransformTree()
        self._tree.add(BODY, CAMERA, 0, tuple(translation), tuple(quaternion), static=True)
        self._newest_pose: Optional[int] = None  # the latest pose stamp received (ns)
        self._intrinsics: Optional[np.ndarray] = None
        self._info_size: Optional[Tuple[int, int]] = None
        self._arrived = {"color": None, "depth": None, "pose": None}  # clock() at each input's last message

    # ------------------------------------------------------------------------------------------------ inputs
    def _quiet(self, what: str, color: "_Color") -> float:
        """Seconds the input ``what`` has been quiet for ``color``: since its last message, or since the colour image
        came when that was later."""
        arrived = self._arrived[what]
        return self.clock() - (color.arrived if arrived is None else max(arrived, color.arrived))

    def add_color(self, stamp: int, frame_id: str, rgb: np.ndarray) -> None:
        self.received["color"] += 1
        self._arrived["color"] = self.clock()
        self._colors.append(_Color(int(stamp), frame_id, rgb, self._arrived["color"]))
        while len(self._colors) > int(self.queue_size):
            self._colors.popleft()
            self.dropped["queue"] += 1

    def add_depth(self, stamp: int, depth: np.ndarray) -> None:
        self.received["depth"] += 1
        self._arrived["depth"] = self.clock()
        self._depths.append((int(stamp), depth))

    def set_camera_info(self, intrinsics, width: int, height: int) -> None:
        self.received["camera_info"] += 1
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
        self._arrived["pose"] = self.clock()
        self._tree.add(WORLD, BODY, int(stamp), tuple(position), tuple(quaternion))
        self._newest_pose = int(stamp) if self._newest_pose is None else max(self._newest_pose, int(stamp))

    def bad_message(self) -> None:
        """A message that could not be decoded (counted; nothing kept)."""
        self.dropped["bad_message"] += 1

    @property
    def pending(self) -> int:
        """Colour images waiting for their partner, pose or intrinsics."""
        return len(self._colors)

    # ------------------------------------------------------------------------------------------------ frames
    def take(self) -> List[LiveFrame]:
        """The frames complete now, by the drop policy (see the module's documentation)."""
        ready: List[LiveFrame] = []
        kept: Deque[_Color] = collections.deque()
        while self._colors:
            color = self._colors.popleft()
            frame, reason, final = self._complete(color)
            if frame is not None:
                ready.append(frame)
            elif final:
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
        self._forget()
        return ready

    def _complete(self, color: _Color):
        """(the frame, None, True) when ``color`` is complete; else (None, what it lacks, whether that is final)."""
        wait = self.input_timeout
        if self._intrinsics is None:
            return None, "no_camera_info", self.clock() - color.arrived >= wait
        if not self._depths:
            return None, "no_depth_partner", self._quiet("depth", color) >= wait
        stamps = np.fromiter((s for s, _ in self._depths), dtype=np.int64, count=len(self._depths))
        order = np.argsort(stamps, kind="stable")
        nearest, within = pair_by_stamp([color.stamp], stamps[order], self.pair_tolerance)
        # a depth stamped nearer may still come until one stamped at or after the colour has, or the input is quiet
        settled = stamps.max() >= color.stamp or self._quiet("depth", color) >= wait
        if not within[0]:
            passed = stamps.max() > color.stamp + int(round(self.pair_tolerance * NS))
            return None, "no_depth_partner", passed or self._quiet("depth", color) >= wait
        if not settled:
            return None, "no_depth_partner", False
        depth = self._depths[int(order[nearest[0]])][1]
        # the pose after the stamp may still come (interpolate rather than hold) until the pose input is quiet
        later = self._newest_pose is not None and self._newest_pose >= color.stamp
        if not later and self._quiet("pose", color) < wait:
            return None, "no_pose", False
        if self._newest_pose is None:
            return None, "no_pose", True
        try:
            pose = self._tree.lookup(WORLD, CAMERA, color.stamp, max_time_diff=self.max_pose_age)
        except TFError:
            return None, "no_pose", True
        if depth.shape != color.rgb.shape[:2] or self._info_size != color.rgb.shape[:2]:
            (h, w), (dh, dw), (ih, iw) = color.rgb.shape[:2], depth.shape[:2], self._info_size
            self.problems.append(
                f"the colour image at {color.stamp / NS:.9f} s is {w}x{h}, its depth image {dw}x{dh} and the "
                f"CameraInfo {iw}x{ih}: dropped. The depth must be registered to the colour image (RealSense: "
                "align_depth.enable:=true) and the CameraInfo must be the colour camera's")
            return None, "bad_message", True
        return LiveFrame(color.stamp, color.frame_id, color.rgb, depth, self._intrinsics.copy(), pose,
                         camera=self.camera), None, True

    def _forget(self) -> None:
        """Depths and poses no colour image still waiting can use (the buffers' bound)."""
        if not self._colors and not self._depths:
            return
        oldest = min((c.stamp for c in self._colors), default=None)
        if oldest is None:  # nothing waits: keep the newest depth and what a lookup at its stamp needs
            oldest = self._depths[-1][0] if self._depths else 0
        limit = oldest - int(round(self.pair_tolerance * NS)) - 1
        while len(self._depths) > 1 and self._depths[0][0] < limit:
            self._depths.popleft()
        keep_from = limit - int(round(self.max_pose_age * NS))
        self._tree.forget_before(keep_from)
