"""The TF buffer (detic_memory.data.streams.tf_tree): chains through the tree, interpolation, time limits, missing links."""
import numpy as np
import pytest

from detic_memory.data.streams.tf_tree import TFError, TransformTree

S = 1_000_000_000  # ns per second
T0 = 1_700_000_000 * S


def rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_z(angle):  # x, y, z, w
    return (0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2))


def test_a_quarter_of_the_way_between_two_transforms():
    """odom -> base_link at t and t + 100 ms; the lookup at t + 25 ms moves a quarter of the translation and turns a
    quarter of the angle about the same axis."""
    tree = TransformTree()
    tree.add("odom", "base_link", T0, (0.0, 0.0, 0.0), quat_z(0.0))
    tree.add("odom", "base_link", T0 + S // 10, (1.0, -2.0, 0.4), quat_z(np.radians(80)))
    T = tree.lookup("odom", "base_link", T0 + S // 40)
    np.testing.assert_allclose(T[:3, 3], [0.25, -0.5, 0.1], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], rot_z(np.radians(20)), atol=1e-12)
    # the inverse lookup is the inverse transform
    np.testing.assert_allclose(tree.lookup("base_link", "odom", T0 + S // 40), np.linalg.inv(T), atol=1e-12)
    # a rotation about another axis: a quarter of 90 degrees about x
    tree.add("base_link", "arm", T0, (0, 0, 0), (0.0, 0.0, 0.0, 1.0))
    tree.add("base_link", "arm", T0 + S // 10, (0, 0, 0), (np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)))
    R = tree.lookup("base_link", "arm", T0 + S // 40)[:3, :3]
    a = np.radians(22.5)
    np.testing.assert_allclose(R, [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]], atol=1e-12)


def test_a_chain_composes_static_and_dynamic_links_through_the_common_ancestor():
    tree = TransformTree()
    tree.add("map", "odom", T0, (1.0, 2.0, 0.0), quat_z(np.pi / 2))
    tree.add("map", "odom", T0 + 5 * S, (1.0, 2.0, 0.0), quat_z(np.pi / 2))
    tree.add("odom", "base_link", T0, (0.0, 0.0, 0.0), quat_z(0.0))
    tree.add("odom", "base_link", T0 + 2 * S, (2.0, 0.0, 0.0), quat_z(0.0))
    tree.add("base_link", "camera_link", 0, (0.0, 0.0, 1.0), quat_z(0.0), static=True)
    tree.add("map", "landmark", 0, (5.0, 5.0, 0.0), quat_z(0.0), static=True)
    assert tree.root("camera_link") == "map" and tree.is_static("camera_link") and not tree.is_static("odom")
    T = tree.lookup("map", "camera_link", T0 + S)  # base at (1, 0, 0) in odom; odom turned 90 degrees in map
    np.testing.assert_allclose(T[:3, 3], [1.0, 3.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], rot_z(np.pi / 2), atol=1e-12)
    # through the common ancestor (map): the camera seen from the landmark
    L = tree.lookup("landmark", "camera_link", T0 + S)
    np.testing.assert_allclose(L[:3, 3], [-4.0, -2.0, 1.0], atol=1e-12)
    # many times at once, the same as one at a time
    times = T0 + np.array([0, S // 3, S, 2 * S])
    Ts, valid, _ = tree.lookup_many("map", "camera_link", times)
    assert valid.all()
    for t, Tt in zip(times, Ts):
        np.testing.assert_allclose(Tt, tree.lookup("map", "camera_link", int(t)), atol=1e-12)


def test_no_extrapolation_beyond_max_time_diff():
    tree = TransformTree()
    tree.add("odom", "base_link", T0, (0.0, 0.0, 0.0), quat_z(0.0))
    tree.add("odom", "base_link", T0 + S, (1.0, 0.0, 0.0), quat_z(0.0))
    # within 0.1 s after the last transform: that transform, held
    np.testing.assert_allclose(tree.lookup("odom", "base_link", T0 + S + S // 20)[:3, 3], [1.0, 0, 0])
    with pytest.raises(TFError, match=r"odom -> base_link has transforms from .* more than max_time_diff 0.1 s"):
        tree.lookup("odom", "base_link", T0 + S + S // 5)
    with pytest.raises(TFError, match="no extrapolation"):
        tree.lookup("odom", "base_link", T0 - S // 5)
    assert tree.lookup("odom", "base_link", T0 - S // 5, max_time_diff=0.3)[0, 3] == 0.0
    _, valid, links = tree.lookup_many("odom", "base_link", [T0 - S, T0, T0 + S // 2, T0 + 2 * S])
    assert valid.tolist() == [False, True, True, False] and list(links) == ["odom -> base_link"]
    # a single transform holds for max_time_diff either side
    tree.add("base_link", "wheel", T0, (0, 0, 0), quat_z(0.0))
    _, valid, _ = tree.lookup_many("base_link", "wheel", [T0 - S // 20, T0, T0 + S // 5])
    assert valid.tolist() == [True, True, False]


def test_missing_frames_and_links_are_named():
    tree = TransformTree()
    tree.add("map", "odom", T0, (0, 0, 0), quat_z(0.0))
    tree.add("odom", "base_link", T0, (0, 0, 0), quat_z(0.0))
    tree.add("camera_link", "camera_color_optical_frame", 0, (0, 0, 0), (-0.5, 0.5, -0.5, 0.5), static=True)
    with pytest.raises(TFError, match=r"'camera_color_optical_frame' goes up camera_color_optical_frame -> camera_link "
                                      r"and 'camera_link' has no parent.*Missing link: a transform from a frame of "
                                      r"'map''s tree to 'camera_link'"):
        tree.lookup("map", "camera_color_optical_frame", T0)
    with pytest.raises(TFError, match=r"frame 'earth' \(target .*\) is in no transform"):
        tree.lookup("earth", "base_link", T0)
    with pytest.raises(TFError, match=r"frame 'base_link' has two parents: 'odom' .* and 'map'"):
        tree.add("map", "base_link", T0, (0, 0, 0), quat_z(0.0))
    # ROS 1 frame names with a leading slash are the same frames
    tree.add("/base_link", "/camera_link", 0, (0, 0, 0), quat_z(0.0), static=True)
    assert tree.lookup("map", "camera_color_optical_frame", T0).shape == (4, 4)
    assert "camera_link" in tree and tree.parent("/camera_link") == "base_link"


def test_a_lookup_depends_on_the_two_transforms_around_it_only():
    """Between a transform at 0 s (identity, at the origin) and one at 10 s (turned 90 degrees about z, 2 m along x),
    the lookup at 2.5 s is turned 22.5 degrees and 0.5 m along: by hand. It is the same bit for bit with earlier
    transforms in the tree or forgotten (forget_before, a live buffer's bound)."""
    s = 1_000_000_000
    quarter = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))
    tree = TransformTree()
    for stamp, t, q in ((-20 * s, (5.0, 5.0, 5.0), (0.0, 0.0, 1.0, 0.0)), (-10 * s, (1.0, 0.0, 0.0), quarter),
                        (0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), (10 * s, (2.0, 0.0, 0.0), quarter)):
        tree.add("map", "base_link", stamp, t, q)
    T = tree.lookup("map", "base_link", int(2.5 * s))
    angle = np.pi / 8
    expected = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0, 0, 1]])
    np.testing.assert_allclose(T[:3, :3], expected, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.0, 0.0], atol=1e-12)
    tree.forget_before(int(2 * s))  # keeps the transform at 0 s (the newest before) and the one at 10 s
    assert np.array_equal(tree.lookup("map", "base_link", int(2.5 * s)), T)
    with pytest.raises(TFError, match="no extrapolation"):
        tree.lookup("map", "base_link", -15 * s)  # forgotten
