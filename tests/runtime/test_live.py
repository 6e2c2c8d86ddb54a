"""Live frames (detic_memory.runtime.live.FrameAssembler) against hand-made message sequences: colour and depth paired
by stamp, the pose interpolated at the colour stamp, waits and drops by reason in message time, the drop policies."""
import numpy as np
import pytest

from detic_memory.runtime.live import DROP_REASONS, FrameAssembler, mount_transform

S = 1_000_000_000
MS = 1_000_000
K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]])
IDENTITY = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def rgb(value=0):
    return np.full((48, 64, 3), value, dtype=np.uint8)


def depth(value=2.0):
    return np.full((48, 64), value, dtype=np.float32)


class Clock:
    """Seconds that pass when the test says so."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def assembler(clock=None, **kw):
    a = FrameAssembler(clock=clock or Clock(), **kw)
    a.set_camera_info(K, 64, 48)
    return a


def accounted(a):
    return a.taken + sum(a.dropped[r] for r in DROP_REASONS if r != "bad_message") + a.pending


def test_a_colour_takes_the_nearest_depth_and_the_pose_between_its_two_neighbours():
    a = assembler(pair_tolerance=0.02, max_pose_age=0.1)
    a.add_pose(0, (0.0, 0.0, 0.0), (0, 0, 0, 1))
    a.add_color(100 * MS, "cam", rgb(1))
    a.add_depth(95 * MS, depth(1.0))
    a.add_depth(108 * MS, depth(3.0))  # 8 ms away: farther than the 5 ms one
    assert a.take() == []  # no pose after the stamp yet, and the pose input is not quiet
    a.add_pose(200 * MS, (2.0, 0.0, 0.0), (0, 0, 0, 1))
    [frame] = a.take()
    assert frame.stamp == 100 * MS and frame.frame_id == "cam" and frame.index == 0
    assert float(frame.depth[0, 0]) == 1.0  # the depth at 95 ms
    np.testing.assert_allclose(frame.pose[:3, 3], [1.0, 0.0, 0.0], atol=1e-12)  # halfway between 0 and 200 ms
    np.testing.assert_array_equal(frame.intrinsics, K)
    assert a.pending == 0 and accounted(a) == a.received["color"] == 1


def test_the_camera_mount_is_the_optical_frame_in_the_body_frame():
    # the body at x = 1 facing +x; the camera 0.5 m above it, its optical axes REP 103's: z forward = body x
    optical = (-0.5, 0.5, -0.5, 0.5)  # x y z w: body <- optical, optical z along body x, optical y along -body z
    a = assembler(camera_mount=(0.0, 0.0, 0.5) + optical)
    a.add_pose(0, (1.0, 0.0, 0.0), (0, 0, 0, 1))
    a.add_pose(S, (1.0, 0.0, 0.0), (0, 0, 0, 1))
    a.add_color(S // 2, "cam", rgb())
    a.add_depth(S // 2, depth())
    [frame] = a.take()
    np.testing.assert_allclose(frame.pose[:3, 3], [1.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(frame.pose[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)  # looks along world x
    np.testing.assert_allclose(frame.pose[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)  # image down is world down
    with pytest.raises(ValueError, match="7 finite numbers"):
        mount_transform([0, 0, 0, 1])


def test_each_input_is_waited_for_until_it_has_passed_the_stamp_or_is_quiet():
    clock = Clock()
    a = assembler(clock, pair_tolerance=0.01, max_pose_age=0.05, input_timeout=0.05)
    a.add_color(0, "cam", rgb())  # no depth ever
    a.add_pose(0, (0, 0, 0), (0, 0, 0, 1))
    a.add_pose(S, (0, 0, 0), (0, 0, 0, 1))
    a.add_color(60 * MS, "cam", rgb())  # messages of other topics, later stamps: they decide nothing for frame 0
    assert a.take() == [] and a.pending == 2
    a.add_depth(60 * MS, depth())  # the depth input has passed frame 0's stamp, 60 ms away: no partner
    [frame] = a.take()
    assert frame.stamp == 60 * MS and a.dropped["no_depth_partner"] == 1
    b = assembler(clock, pair_tolerance=0.01, max_pose_age=0.05, input_timeout=0.05)
    b.add_pose(0, (0, 0, 0), (0, 0, 0, 1))
    b.add_color(40 * MS, "cam", rgb())
    b.add_depth(40 * MS, depth())
    assert b.take() == []  # no pose stamped after it yet, and the pose input is not quiet
    clock.t += 0.06  # the poses stopped: the last one, 40 ms before, is held (within max_pose_age)
    [frame] = b.take()
    assert frame.stamp == 40 * MS
    b.add_color(100 * MS, "cam", rgb())
    b.add_depth(100 * MS, depth())
    assert b.take() == [] and b.dropped["no_pose"] == 0  # it waits for a pose from when it came
    clock.t += 0.06
    assert b.take() == [] and b.dropped["no_pose"] == 1  # quiet, and the last pose 100 ms before: no pose
    c = FrameAssembler(clock=clock)  # no CameraInfo
    c.add_pose(0, (0, 0, 0), (0, 0, 0, 1))
    c.add_pose(S, (0, 0, 0), (0, 0, 0, 1))
    c.add_color(10 * MS, "cam", rgb())
    c.add_depth(10 * MS, depth())
    assert c.take() == []
    clock.t += 1.0
    assert c.take() == [] and c.dropped["no_camera_info"] == 1
    d = assembler(clock)
    d.add_pose(0, (0, 0, 0), (0, 0, 0, 1))
    d.add_pose(S, (0, 0, 0), (0, 0, 0, 1))
    d.add_color(10 * MS, "cam", rgb())
    d.add_depth(10 * MS, np.zeros((24, 32), np.float32))  # not the colour's size
    assert d.take() == [] and d.dropped["bad_message"] == 1
    with pytest.raises(ValueError, match="not finite"):
        d.add_pose(2 * S, (np.nan, 0, 0), (0, 0, 0, 1))
    assert d.dropped["bad_message"] == 2


def test_latest_takes_the_newest_complete_frame_and_never_takes_them_all_in_order():
    for policy, expected in (("latest", [4]), ("never", [0, 1, 2, 3, 4])):
        a = assembler(drop_policy=policy, queue_size=10)
        a.add_pose(0, (0, 0, 0), (0, 0, 0, 1))
        for k in range(5):
            a.add_color(k * 33 * MS, "cam", rgb(k))
            a.add_depth(k * 33 * MS, depth())
        a.add_pose(S, (0, 0, 0), (0, 0, 0, 1))
        frames = a.take()
        assert [int(f.rgb[0, 0, 0]) for f in frames] == expected
        assert a.dropped["queue"] == 5 - len(expected)
        assert accounted(a) == a.received["color"] == 5


def test_at_most_queue_size_colour_images_wait():
    a = assembler(drop_policy="never", queue_size=3)
    for k in range(5):
        a.add_color(k * MS, "cam", rgb(k))  # no depth: all wait
    assert a.pending == 3 and a.dropped["queue"] == 2 and accounted(a) == 5
    with pytest.raises(ValueError, match="drop_policy"):
        FrameAssembler(drop_policy="sometimes")


def test_bad_inputs_are_counted_and_explained_and_never_taken():
    clock = Clock()
    a = assembler(clock, input_timeout=1.0)
    a.add_pose(0, (0.0, 0.0, 0.0), (0, 0, 0, 1))
    a.add_pose(2 * S, (0.0, 0.0, 0.0), (0, 0, 0, 1))
    # a depth image of another size than its colour image: dropped as bad, with the sizes named
    a.add_color(1 * S, "cam", rgb())
    a.add_depth(1 * S, np.zeros((24, 32), np.float32))
    assert a.take() == [] and a.dropped["bad_message"] == 1 and a.pending == 0
    assert "is 64x48, its depth image 32x24 and the CameraInfo 64x48" in a.problems[-1]
    # a CameraInfo of another size than the images
    a.set_camera_info(K, 320, 240)
    a.add_color(int(1.5 * S), "cam", rgb())
    a.add_depth(int(1.5 * S), depth())
    assert a.take() == [] and a.dropped["bad_message"] == 2
    assert "CameraInfo 320x240" in a.problems[-1]
    # a pose that is not finite, or whose quaternion has no length: refused with a message, counted, not kept
    with pytest.raises(ValueError, match="not finite"):
        a.add_pose(3 * S, (float("nan"), 0.0, 0.0), (0, 0, 0, 1))
    with pytest.raises(ValueError, match="zero length"):
        a.add_pose(3 * S, (0.0, 0.0, 0.0), (0, 0, 0, 0))
    assert a.dropped["bad_message"] == 4 and a.received["pose"] == 4
    # no CameraInfo at all: the colour image waits input_timeout seconds, then is dropped as no_camera_info
    b = FrameAssembler(clock=clock, input_timeout=1.0)
    b.add_pose(0, (0.0, 0.0, 0.0), (0, 0, 0, 1))
    b.add_color(1 * S, "cam", rgb())
    b.add_depth(1 * S, depth())
    assert b.take() == [] and b.pending == 1
    clock.t += 1.0
    assert b.take() == [] and b.pending == 0 and b.dropped["no_camera_info"] == 1
