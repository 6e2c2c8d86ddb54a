"""Collision-free random camera paths (episodes) through a :class:`~.scene.Scene`.

The robot moves on the navigation grid (cells whose centre keeps ``ROBOT_RADIUS`` from walls and furniture),
towards random goals along geodesic shortest paths (breadth-first distance fields), with the discrete actions of
embodied benchmarks: step forward 0.25 m, or turn in place, plus occasional look-around turns.  The camera is at
``camera_height`` looking horizontally.
"""
import math
from collections import deque
from typing import List, Optional

import numpy as np

from .scene import NAV_RES, Scene

__all__ = ["largest_component", "distance_field", "camera_pose", "sample_episode", "interpolate_poses"]

STEP = 0.25
_NB = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def largest_component(free: np.ndarray) -> np.ndarray:
    """Mask of the largest 8-connected component of ``free``."""
    label = -np.ones(free.shape, dtype=np.int64)
    best, best_n, cur = None, 0, 0
    H, W = free.shape
    for start in zip(*np.nonzero(free)):
        if label[start] >= 0:
            continue
        q = deque([start])
        label[start] = cur
        n = 0
        while q:
            i, j = q.popleft()
            n += 1
            for di, dj in _NB:
                a, b = i + di, j + dj
                if 0 <= a < H and 0 <= b < W and free[a, b] and label[a, b] < 0:
                    label[a, b] = cur
                    q.append((a, b))
        if n > best_n:
            best, best_n = cur, n
        cur += 1
    return label == best if best is not None else np.zeros_like(free)


def distance_field(free: np.ndarray, goal) -> np.ndarray:
    """Breadth-first (8-neighbour, unit steps) distance in cells from ``goal`` over ``free``; inf elsewhere."""
    H, W = free.shape
    dist = np.full(free.shape, np.inf)
    dist[goal] = 0
    q = deque([goal])
    while q:
        i, j = q.popleft()
        d = dist[i, j] + 1
        for di, dj in _NB:
            a, b = i + di, j + dj
            if 0 <= a < H and 0 <= b < W and free[a, b] and dist[a, b] > d:
                # no corner cutting past obstacles
                if di and dj and not (free[i + di, j] and free[i, j + dj]):
                    continue
                dist[a, b] = d
                q.append((a, b))
    return dist


def camera_pose(x: float, y: float, heading: float, height: float = 1.25, pitch: float = 0.0) -> np.ndarray:
    """4x4 camera-to-world pose of an OpenCV camera at (x, y, height) looking along ``heading`` (radians from
    world +x towards +y), tilted down by ``pitch`` radians."""
    f = np.array([math.cos(heading) * math.cos(pitch), math.sin(heading) * math.cos(pitch), -math.sin(pitch)])
    right = np.array([math.sin(heading), -math.cos(heading), 0.0])
    down = np.cross(f, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = right, down, f
    T[:3, 3] = (x, y, height)
    return T


def interpolate_poses(poses: List[np.ndarray], substeps: int) -> List[np.ndarray]:
    """``poses`` (level cameras of :func:`camera_pose`) with ``substeps - 1`` poses inserted between each consecutive
    pair: position linear, heading along the shorter turn, so that a walk of big steps and turns becomes the smooth
    stream a robot's camera records (consecutive frames overlap). ``substeps`` 1: the poses as given."""
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if substeps == 1 or len(poses) < 2:
        return [p.copy() for p in poses]
    out = []
    for a, b in zip(poses[:-1], poses[1:]):
        ha, hb = math.atan2(a[1, 2], a[0, 2]), math.atan2(b[1, 2], b[0, 2])  # the forward axis' heading
        turn = (hb - ha + math.pi) % (2 * math.pi) - math.pi
        for k in range(substeps):
            t = k / substeps
            x, y = a[:2, 3] + t * (b[:2, 3] - a[:2, 3])
            out.append(camera_pose(float(x), float(y), ha + t * turn, float(a[2, 3])))
    out.append(poses[-1].copy())
    return out


def _cell(xy):
    return int(xy[1] / NAV_RES), int(xy[0] / NAV_RES)


def _is_free(free, x, y):
    i, j = int(y / NAV_RES), int(x / NAV_RES)
    return 0 <= i < free.shape[0] and 0 <= j < free.shape[1] and bool(free[i, j])


def _segment_free(free, p, q, n=4):
    return all(_is_free(free, p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t) for t in np.linspace(0, 1, n + 1))


def sample_episode(scene: Scene, rng: np.random.Generator, frames: int, nav: Optional[np.ndarray] = None,
                   camera_height: float = 1.25) -> List[np.ndarray]:
    """``frames`` camera poses along one collision-free random path."""
    free = nav if nav is not None else largest_component(scene.nav_free)
    cells = np.argwhere(free)
    if len(cells) == 0:
        raise ValueError("scene has no free space to navigate")

    def random_point():
        i, j = cells[rng.integers(len(cells))]
        return np.array([(j + 0.5) * NAV_RES, (i + 0.5) * NAV_RES])

    def new_goal(pos):
        for _ in range(20):
            g = random_point()
            if np.linalg.norm(g - pos) > 2.0:
                break
        dist = distance_field(free, _cell(g))
        return g, dist

    pos = random_point()
    heading = float(rng.uniform(-math.pi, math.pi))
    goal, dist = new_goal(pos)
    poses = []
    for t in range(frames):
        poses.append(camera_pose(pos[0], pos[1], heading, camera_height))
        if t == frames - 1:
            break
        if rng.random() < 0.18:  # look around
            heading += float(rng.choice([-1, 1]) * rng.uniform(math.radians(20), math.radians(50)))
            continue
        if np.linalg.norm(goal - pos) < 0.35 or not np.isfinite(dist[_cell(pos)]):
            goal, dist = new_goal(pos)
        # next waypoint: walk the distance field downhill for a few cells
        i, j = _cell(pos)
        for _ in range(5):
            best = (dist[i, j], i, j)
            for di, dj in _NB:
                a, b = i + di, j + dj
                if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and dist[a, b] < best[0]:
                    best = (dist[a, b], a, b)
            _, i, j = best
        target = np.array([(j + 0.5) * NAV_RES, (i + 0.5) * NAV_RES])
        want = math.atan2(target[1] - pos[1], target[0] - pos[0]) if np.linalg.norm(target - pos) > 1e-6 else heading
        diff = (want - heading + math.pi) % (2 * math.pi) - math.pi
        max_turn = math.radians(30)
        if abs(diff) > max_turn:  # turn in place towards the path
            heading += math.copysign(max_turn, diff)
            continue
        heading = want + float(rng.normal(0, math.radians(4)))
        nxt = pos + STEP * np.array([math.cos(heading), math.sin(heading)])
        if _segment_free(free, pos, nxt):
            pos = nxt
        else:
            heading += float(rng.choice([-1, 1]) * math.radians(30))
    return poses
