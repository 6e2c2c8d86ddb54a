"""A TF buffer as ROS keeps one: the static and the time-stamped transforms of a recording, looked up along the
tree at any time (``tf2``'s ``lookupTransform``), for :mod:`detic_memory.data.streams.rosbag`.

Each transform is an edge ``parent -> child`` giving ``T_parent_child`` (4 x 4: a point in the child frame mapped to
the parent frame), so every frame has at most one parent and the frames form trees. :meth:`TransformTree.lookup`
``(target, source, time)`` composes ``T_target_source`` through the two frames' nearest common ancestor. A
time-stamped edge is interpolated between its two transforms nearest the time (translation linearly, rotation by
spherical linear interpolation: the rotation between the two turned by the time's fraction of their
interval); before its first or after its last transform it holds that
transform for at most ``max_time_diff`` seconds, and beyond that the edge has no value (no extrapolation). Static
edges hold at every time.

Frame names are normalised as ``tf2`` does: without a leading ``/`` (ROS 1 recordings often carry one).
Times are integer nanoseconds.
"""
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ["TFError", "TransformTree", "frame_name", "stamp_ns"]


class TFError(ValueError):
    """A lookup the tree cannot answer: a frame it lacks, a broken chain, a time outside a transform's range."""


def frame_name(name: str) -> str:
    """``name`` as ``tf2`` compares frames: without leading slashes."""
    return str(name).lstrip("/")


class _Edge:
    """One parent -> child link: a constant transform, or transforms at increasing times."""

    def __init__(self, parent: str, child: str, static: bool, source: str):
        self.parent, self.child, self.static, self.source = parent, child, static, source
        self.stamps: List[int] = []
        self.translations: List[Sequence[float]] = []
        self.quaternions: List[Sequence[float]] = []  # x, y, z, w
        self._arrays = None

    def add(self, stamp: int, translation, quaternion) -> None:
        if self.static:  # the latest static transform of a child is the one that holds (as tf2's /tf_static latch)
            self.stamps, self.translations, self.quaternions = [], [], []
        self.stamps.append(int(stamp))
        self.translations.append(translation)
        self.quaternions.append(quaternion)
        self._arrays = None

    def arrays(self):
        """(stamps int64 K, translations K x 3, Rotation of K): sorted by time, one transform per stamp (the last
        one given)."""
        if self._arrays is None:
            stamps = np.asarray(self.stamps, dtype=np.int64)
            order = np.argsort(stamps, kind="stable")[::-1]  # latest given first among equal stamps
            stamps_sorted, first = np.unique(stamps[order], return_index=True)
            keep = order[first]
            quats = np.asarray(self.quaternions, dtype=np.float64)[keep].reshape(-1, 4)
            norms = np.linalg.norm(quats, axis=1)
            if np.any(~np.isfinite(norms) | (norms < 1e-9)):
                raise TFError(f"TF {self.parent} -> {self.child}: a quaternion of zero length or not finite "
                              f"({self.source})")
            from scipy.spatial.transform import Rotation  # here: scipy.spatial takes 0.2 s to import

            self._arrays = (stamps_sorted, np.asarray(self.translations, dtype=np.float64)[keep].reshape(-1, 3),
                            Rotation.from_quat(quats))
        return self._arrays

    def at(self, times: np.ndarray, max_time_diff_ns: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R N x 3 x 3, t N x 3, valid N) of this edge at ``times`` (int64 ns)."""
        stamps, translations, rotations = self.arrays()
        n = len(times)
        if self.static:
            return (np.broadcast_to(rotations[-1].as_matrix(), (n, 3, 3)),
                    np.broadcast_to(translations[-1], (n, 3)), np.ones(n, dtype=bool))
        valid = (times >= stamps[0] - max_time_diff_ns) & (times <= stamps[-1] + max_time_diff_ns)
        clipped = np.clip(times, stamps[0], stamps[-1])
        if len(stamps) == 1:
            return (np.broadcast_to(rotations[0].as_matrix(), (n, 3, 3)),
                    np.broadcast_to(translations[0], (n, 3)), valid)
        # each time between the two transforms around it, by its fraction of their interval (integer nanoseconds,
        # so the value depends on those two transforms only, not on what else the edge holds)
        i = np.clip(np.searchsorted(stamps, clipped, side="right") - 1, 0, len(stamps) - 2)
        fraction = (clipped - stamps[i]).astype(np.float64) / (stamps[i + 1] - stamps[i]).astype(np.float64)
        t = translations[i] + fraction[:, None] * (translations[i + 1] - translations[i])
        before = rotations[i]
        turn = (before.inv() * rotations[i + 1]).as_rotvec()
        R = (before * type(before).from_rotvec(fraction[:, None] * turn)).as_matrix()  # type: scipy's Rotation
        return R, t, valid

    def forget_before(self, stamp: int) -> None:
        """Drop the transforms older than ``stamp`` (ns) but the newest of them, which a lookup at ``stamp`` or
        later still interpolates from (a live buffer's bound)."""
        if self.static or not self.stamps:
            return
        stamps = np.asarray(self.stamps, dtype=np.int64)
        older = np.flatnonzero(stamps < stamp)
        if len(older) <= 1:
            return
        keep = np.ones(len(stamps), dtype=bool)
        keep[older[stamps[older] < stamps[older].max()]] = False
        self.stamps = [s for s, k in zip(self.stamps, keep) if k]
        self.translations = [t for t, k in zip(self.translations, keep) if k]
        self.quaternions = [q for q, k in zip(self.quaternions, keep) if k]
        self._arrays = None

    def time_range(self) -> Optional[Tuple[int, int]]:
        if self.static:
            return None
        stamps = self.arrays()[0]
        return int(stamps[0]), int(stamps[-1])


class TransformTree:
    """Static and time-stamped transforms, looked up along the tree (see the module's documentation).

    ``add(parent, child, stamp, translation, quaternion_xyzw, static=False)`` records one transform;
    ``add_tf_message(msg, static, source)`` all those of a deserialised ``tf2_msgs/TFMessage``;
    ``set_edge(parent, child, stamps, translations, quaternions)`` replaces a child's link by time-stamped
    transforms (e.g. the poses of a pose topic). A child given two different parents is an error naming both.
    """

    def __init__(self):
        self._edges: Dict[str, _Edge] = {}  # child -> its link to its parent

    # building
    def add(self, parent: str, child: str, stamp: int, translation, quaternion, static: bool = False,
            source: str = "") -> None:
        parent, child = frame_name(parent), frame_name(child)
        if not parent or not child:
            raise TFError(f"TF {source}: a transform with an empty frame id (parent {parent!r}, child {child!r})")
        if parent == child:
            raise TFError(f"TF {source}: a transform from {parent!r} to itself")
        edge = self._edges.get(child)
        if edge is None:
            edge = self._edges[child] = _Edge(parent, child, static, source)
        elif edge.parent != parent or edge.static != static:
            raise TFError(
                f"TF: frame {child!r} has two parents: {edge.parent!r} ({'static, ' if edge.static else ''}"
                f"{edge.source}) and {parent!r} ({'static, ' if static else ''}{source}); a TF tree gives each frame "
                "one parent")
        edge.add(stamp, translation, quaternion)

    def add_tf_message(self, msg, static: bool, source: str) -> None:
        """Every ``geometry_msgs/TransformStamped`` of a ``tf2_msgs/TFMessage`` (``source``: its topic)."""
        for tf in msg.transforms:
            tr, q = tf.transform.translation, tf.transform.rotation
            self.add(tf.header.frame_id, tf.child_frame_id, stamp_ns(tf.header.stamp), (tr.x, tr.y, tr.z),
                     (q.x, q.y, q.z, q.w), static=static, source=source)

    def set_edge(self, parent: str, child: str, stamps, translations, quaternions, source: str = "") -> None:
        """``child``'s link: ``parent -> child`` at ``stamps`` (int ns), replacing any link it had."""
        child = frame_name(child)
        self._edges.pop(child, None)
        for stamp, t, q in zip(stamps, translations, quaternions):
            self.add(parent, child, stamp, t, q, source=source)

    def forget_before(self, stamp: int) -> None:
        """Every time-stamped link without its transforms older than ``stamp`` (ns), but the newest of them."""
        for edge in self._edges.values():
            edge.forget_before(stamp)

    # reading
    @property
    def frames(self) -> List[str]:
        names = set(self._edges)
        names.update(e.parent for e in self._edges.values())
        return sorted(names)

    def __contains__(self, frame: str) -> bool:
        frame = frame_name(frame)
        return frame in self._edges or any(e.parent == frame for e in self._edges.values())

    def parent(self, frame: str) -> Optional[str]:
        edge = self._edges.get(frame_name(frame))
        return None if edge is None else edge.parent

    def is_static(self, frame: str) -> bool:
        """Whether ``frame``'s link to its parent is static."""
        edge = self._edges.get(frame_name(frame))
        return edge is not None and edge.static

    def path_to_root(self, frame: str) -> List[str]:
        """[frame, its parent, ..., the root of its tree]."""
        path, seen = [frame_name(frame)], {frame_name(frame)}
        while path[-1] in self._edges:
            up = self._edges[path[-1]].parent
            if up in seen:
                raise TFError(f"TF: the links form a loop: {' -> '.join(path + [up])}")
            path.append(up)
            seen.add(up)
        return path

    def root(self, frame: str) -> str:
        return self.path_to_root(frame)[-1]

    def roots(self) -> List[str]:
        return sorted({self.root(f) for f in self.frames})

    def chain(self, target: str, source: str) -> Tuple[List[str], List[str]]:
        """(source up to the common ancestor, target up to it): the frames whose links the lookup composes
        (each list ends at the common ancestor). A :class:`TFError` naming the missing link when they are in
        different trees."""
        target, source = frame_name(target), frame_name(source)
        for name, what in ((target, "target"), (source, "source")):
            if name not in self:
                raise TFError(f"TF: frame {name!r} ({what} of the lookup {target!r} <- {source!r}) is in no transform "
                              f"on /tf or /tf_static; the tree has {self._describe_frames()}")
        up_source, up_target = self.path_to_root(source), self.path_to_root(target)
        common = next((f for f in up_source if f in set(up_target)), None)
        if common is None:
            raise TFError(
                f"TF: no chain of transforms from {target!r} to {source!r}: {source!r} goes up "
                f"{' -> '.join(up_source)} and {up_source[-1]!r} has no parent, while {target!r} is in the tree of "
                f"{up_target[-1]!r} ({' -> '.join(up_target)}). Missing link: a transform from a frame of "
                f"{up_target[-1]!r}'s tree to {up_source[-1]!r} (on /tf or /tf_static)")
        return up_source[: up_source.index(common) + 1], up_target[: up_target.index(common) + 1]

    def _compose_up(self, path: List[str], times: np.ndarray, tol: int):
        """T_ancestor_frame (R N x 3 x 3, t N x 3) along ``path`` (frame ... ancestor), and the time validity of
        each link on it: a dict link name -> valid N."""
        n = len(times)
        R = np.broadcast_to(np.eye(3), (n, 3, 3))
        t = np.zeros((n, 3))
        validity = {}
        for child in path[:-1]:  # T_parent_child @ (what is below)
            edge = self._edges[child]
            Re, te, ok = edge.at(times, tol)
            t = np.einsum("nij,nj->ni", Re, t) + te
            R = np.einsum("nij,njk->nik", Re, R)
            if not edge.static:
                validity[f"{edge.parent} -> {child}"] = ok
        return R, t, validity

    def lookup_many(self, target: str, source: str, times, max_time_diff: float = 0.1):
        """T_target_source at each of ``times`` (int ns): (N x 4 x 4, valid N, per-link validity dict). A frame
        whose chain is valid at a time has every time-stamped link on it within its transforms' time range (or at
        most ``max_time_diff`` seconds outside it)."""
        times = np.asarray(times, dtype=np.int64).reshape(-1)
        up_source, up_target = self.chain(target, source)
        tol = int(round(float(max_time_diff) * 1e9))
        Rs, ts, valid_s = self._compose_up(up_source, times, tol)
        Rt, tt, valid_t = self._compose_up(up_target, times, tol)
        # T_target_source = inv(T_anc_target) @ T_anc_source
        RtT = np.transpose(Rt, (0, 2, 1))
        T = np.zeros((len(times), 4, 4))
        T[:, :3, :3] = np.einsum("nij,njk->nik", RtT, Rs)
        T[:, :3, 3] = np.einsum("nij,nj->ni", RtT, ts - tt)
        T[:, 3, 3] = 1.0
        links = {**valid_s, **valid_t}
        valid = np.ones(len(times), dtype=bool)
        for ok in links.values():
            valid &= ok
        return T, valid, links

    def lookup(self, target: str, source: str, time: int, max_time_diff: float = 0.1) -> np.ndarray:
        """T_target_source (4 x 4) at ``time`` (int ns); a :class:`TFError` naming the link when a time-stamped
        link has no transform within ``max_time_diff`` seconds of its range."""
        T, valid, links = self.lookup_many(target, source, [time], max_time_diff)
        if not valid[0]:
            for name, ok in links.items():
                if not ok[0]:
                    lo, hi = self._edges[name.split(" -> ")[-1]].time_range()
                    raise TFError(
                        f"TF: the link {name} has transforms from {lo / 1e9:.9f} s to {hi / 1e9:.9f} s; the lookup "
                        f"at {int(time) / 1e9:.9f} s is more than max_time_diff {max_time_diff} s outside (no "
                        "extrapolation)")
        return T[0]

    def _describe_frames(self) -> str:
        frames = self.frames
        if not frames:
            return "no frames"
        return f"the frames {frames[:30]}{' ...' if len(frames) > 30 else ''}"

    def describe(self) -> str:
        """The tree as ``parent -> child`` lines (static links marked)."""
        lines = [f"{e.parent} -> {c}{' (static)' if e.static else f' ({len(e.stamps)} transforms)'}"
                 for c, e in sorted(self._edges.items())]
        return "\n".join(lines)


def stamp_ns(stamp) -> int:
    """A ``builtin_interfaces/Time`` (ROS 2) or ROS 1 time as rosbags reads it (sec, nanosec), in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
