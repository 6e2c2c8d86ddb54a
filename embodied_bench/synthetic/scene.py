"""Procedural indoor scenes: room layout, walls with doors, furniture placement, lights, a navigation grid.

:func:`build_scene` returns a :class:`Scene`: flat NumPy arrays of primitives (what the renderer ray-casts),
a material table, instance -> category table, per-room surface materials and lights, a room-id grid (used to
texture and light walls, floors and ceilings per room) and a free-space grid for collision-free paths.
World frame: z up, floor at z = 0, the apartment spans [0, X] x [0, Y].
"""
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from detic_memory.data.classes import PAPER_15_CLASSES

from .objects import BOX, CYLINDER, ObjectSpec, build_object
from .styles import MaterialBank, Pattern, Style

__all__ = ["Scene", "build_scene", "WALL_MATERIAL", "ROBOT_RADIUS"]

WALL_MATERIAL = -1  # primitives textured by the room they face
WALL_T = 0.1  # wall thickness
DOOR_H = 2.05
ROBOT_RADIUS = 0.2
GRID_RES = 0.05  # room-id grid
NAV_RES = 0.1  # navigation grid


@dataclass
class Scene:
    style: str
    size: Tuple[float, float]
    ceiling: float
    prim_kind: np.ndarray  # (P,) int
    prim_center: np.ndarray  # (P, 3)
    prim_half: np.ndarray  # (P, 3)
    prim_yaw: np.ndarray  # (P,)
    prim_material: np.ndarray  # (P,) index into materials, or WALL_MATERIAL
    prim_instance: np.ndarray  # (P,) 0 = background, else instance id
    materials: Dict[str, np.ndarray]
    instance_category: np.ndarray  # (I + 1,) category id (1..15), 0 for background / unlabelled clutter
    room_floor_mat: np.ndarray  # (R,)
    room_wall_mat: np.ndarray
    room_ceil_mat: np.ndarray
    room_ambient: np.ndarray  # (R,)
    light_pos: np.ndarray  # (R, L, 3)
    light_color: np.ndarray  # (R, L, 3), zero for unused slots
    light_falloff: float
    room_grid: np.ndarray  # (Gy, Gx) room index of each GRID_RES cell (walls filled from neighbours)
    nav_free: np.ndarray  # (Ny, Nx) bool, NAV_RES cells where the robot's centre may be
    room_types: List[str] = field(default_factory=list)

    def room_at(self, xy: np.ndarray) -> np.ndarray:
        gy, gx = self.room_grid.shape
        j = np.clip((xy[..., 0] / GRID_RES).astype(np.int64), 0, gx - 1)
        i = np.clip((xy[..., 1] / GRID_RES).astype(np.int64), 0, gy - 1)
        return self.room_grid[i, j]


# ------------------------------------------------------------------------------------------------------------
# layout

@dataclass
class _Wall:
    axis: str  # "x": the wall runs along x at y = pos; "y": runs along y at x = pos
    pos: float
    a: float
    b: float
    doors: List[Tuple[float, float]] = field(default_factory=list)
    open: bool = False  # an open-plan gap: no wall at all


def _split(rng, cells, walls, n_rooms, style: Style):
    """Binary space partition of the footprint into rooms, with a door in every dividing wall."""
    for _ in range(60):
        if len(cells) >= n_rooms:
            break
        areas = [(c[2] - c[0]) * (c[3] - c[1]) for c in cells]
        k = int(np.argmax(np.asarray(areas) * rng.uniform(0.8, 1.2, len(areas))))
        x0, y0, x1, y1 = cells[k]
        along_x = (x1 - x0) >= (y1 - y0)  # split the longer side
        lo, hi = (x0, x1) if along_x else (y0, y1)
        if hi - lo < 4.4:
            continue
        for _try in range(10):
            s = float(rng.uniform(lo + 2.2, hi - 2.2))
            # the new wall must not end inside a door of the walls it meets
            ok = True
            for w in walls:
                if (w.axis == ("x" if along_x else "y")) and any(d0 - 0.3 < s < d1 + 0.3 for d0, d1 in w.doors):
                    ends = (y0, y1) if along_x else (x0, x1)
                    if any(abs(w.pos - e) < 1e-6 for e in ends) and w.a <= s <= w.b:
                        ok = False
            if ok:
                break
        else:
            continue
        a, b = (y0, y1) if along_x else (x0, x1)
        wall = _Wall("y" if along_x else "x", s, a, b)
        if rng.random() < style.open_plan_prob:
            wall.open = True
        else:
            dw = float(rng.uniform(0.9, 1.2))
            d0 = float(rng.uniform(a + 0.3, b - 0.3 - dw))
            wall.doors.append((d0, d0 + dw))
        walls.append(wall)
        if along_x:
            cells[k:k + 1] = [(x0, y0, s, y1), (s, y0, x1, y1)]
        else:
            cells[k:k + 1] = [(x0, y0, x1, s), (x0, s, x1, y1)]
    return cells


def _room_types(rng, cells):
    areas = np.array([(c[2] - c[0]) * (c[3] - c[1]) for c in cells])
    order = list(np.argsort(-areas))
    types = [""] * len(cells)
    pool = ["living", "bedroom", "bathroom", "kitchen", "bedroom", "bathroom"]
    # the smallest room is a bathroom, the largest the living room, the others in order
    types[order[0]] = "living"
    if len(cells) > 1:
        types[order[-1]] = "bathroom"
    rest = [i for i in order[1:-1]]
    others = ["bedroom", "kitchen", "bedroom", "bathroom"]
    rng.shuffle(others[:2])
    for i, t in zip(rest, others):
        types[i] = t
    return [t or pool[0] for t in types]


# ------------------------------------------------------------------------------------------------------------
# assembly helpers

class _Builder:
    def __init__(self):
        self.kind, self.center, self.half, self.yaw, self.mat, self.inst = [], [], [], [], [], []
        self.inst_cat = [0]
        self.footprints: List[Tuple[float, float, float, float, float]] = []  # x0, y0, x1, y1, z_max

    def prim(self, kind, center, half, yaw, mat, inst):
        self.kind.append(kind)
        self.center.append(center)
        self.half.append(half)
        self.yaw.append(yaw)
        self.mat.append(mat)
        self.inst.append(inst)

    def new_instance(self, category: Optional[str]) -> int:
        self.inst_cat.append(PAPER_15_CLASSES.index(category) + 1 if category else 0)
        return len(self.inst_cat) - 1

    def place(self, spec: ObjectSpec, x, y, z, yaw) -> Tuple[float, float, float, float]:
        """Add an object at (x, y, z) with heading yaw; returns its world AABB footprint."""
        inst = self.new_instance(spec.category)
        c, s = math.cos(yaw), math.sin(yaw)
        lo = np.array([np.inf, np.inf, np.inf])
        hi = -lo
        for p in spec.parts:
            px, py, pz = p.center
            wc = (x + c * px - s * py, y + s * px + c * py, z + pz)
            self.prim(p.kind, wc, p.half, yaw, p.material, inst if p.labelled else 0)
            r = abs(c) * p.half[0] + abs(s) * p.half[1], abs(s) * p.half[0] + abs(c) * p.half[1]
            lo = np.minimum(lo, [wc[0] - r[0], wc[1] - r[1], wc[2] - p.half[2]])
            hi = np.maximum(hi, [wc[0] + r[0], wc[1] + r[1], wc[2] + p.half[2]])
        self.footprints.append((lo[0], lo[1], hi[0], hi[1], hi[2], lo[2]))
        return lo[0], lo[1], hi[0], hi[1]


def _overlap(a, b, margin=0.0):
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin


class _Room:
    """A room's interior rectangle, its four wall sides and what already stands on the floor / hangs on walls."""

    def __init__(self, rect, walls: List[_Wall], ceiling):
        self.rect = rect
        x0, y0, x1, y1 = rect
        self.ceiling = ceiling
        self.floor_rects: List[Tuple[float, float, float, float]] = []
        # side: (origin point, direction along the wall, inward normal, length, yaw of objects facing in)
        self.sides = {
            "S": ((x0, y0), (1.0, 0.0), (0.0, 1.0), x1 - x0, math.pi / 2),
            "N": ((x1, y1), (-1.0, 0.0), (0.0, -1.0), x1 - x0, -math.pi / 2),
            "W": ((x0, y1), (0.0, -1.0), (1.0, 0.0), y1 - y0, 0.0),
            "E": ((x1, y0), (0.0, 1.0), (-1.0, 0.0), y1 - y0, math.pi),
        }
        self.side_items: Dict[str, List[Tuple[float, float, float, float]]] = {k: [] for k in self.sides}
        # doors and openings on each side block the side and their floor zone
        for w in walls:
            gaps = [(w.a, w.b)] if w.open else w.doors
            for side, (o, d, n, L, _) in self.sides.items():
                horizontal = side in ("S", "N")
                if (w.axis == "x") != horizontal:
                    continue
                line = o[1] if horizontal else o[0]
                if abs(abs(w.pos - line) - WALL_T / 2) > 1e-3:
                    continue
                for g0, g1 in gaps:
                    # gap coordinates -> distance along this side
                    if horizontal:
                        s_a, s_b = (g0 - o[0]) * d[0], (g1 - o[0]) * d[0]
                    else:
                        s_a, s_b = (g0 - o[1]) * d[1], (g1 - o[1]) * d[1]
                    s_a, s_b = min(s_a, s_b), max(s_a, s_b)
                    if s_b <= 0 or s_a >= L:
                        continue
                    self.side_items[side].append((s_a - 0.1, s_b + 0.1, 0.0, 10.0))
                    # keep the floor in front of the door clear
                    p0 = np.array(o) + np.array(d) * s_a
                    p1 = np.array(o) + np.array(d) * s_b + np.array(n) * 1.0
                    self.floor_rects.append((min(p0[0], p1[0]) - 0.1, min(p0[1], p1[1]) - 0.1,
                                             max(p0[0], p1[0]) + 0.1, max(p0[1], p1[1]) + 0.1))

    def area(self):
        return (self.rect[2] - self.rect[0]) * (self.rect[3] - self.rect[1])

    def free_rect(self, r, margin=0.05):
        x0, y0, x1, y1 = self.rect
        if r[0] < x0 - 1e-6 or r[1] < y0 - 1e-6 or r[2] > x1 + 1e-6 or r[3] > y1 + 1e-6:
            return False
        return not any(_overlap(r, f, margin) for f in self.floor_rects)

    def side_free(self, side, s0, s1, z0, z1):
        L = self.sides[side][3]
        if s0 < 0.02 or s1 > L - 0.02:
            return False
        return not any(s0 < b and a < s1 and z0 < d and c < z1 for a, b, c, d in self.side_items[side])

    def side_point(self, side, s, offset):
        o, d, n, L, yaw = self.sides[side]
        return o[0] + d[0] * s + n[0] * offset, o[1] + d[1] * s + n[1] * offset, yaw


def _place_against_wall(rng, room: _Room, B: _Builder, spec: ObjectSpec, sides=None, tries=30, z=0.0, gap=0.01):
    lo, hi = spec.extents()
    hx, hy, h = (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, hi[2]
    sides = sides or list(room.sides)
    for _ in range(tries):
        side = sides[rng.integers(len(sides))]
        L = room.sides[side][3]
        if L < 2 * hy + 0.1:
            continue
        s = float(rng.uniform(hy + 0.05, L - hy - 0.05))
        x, y, yaw = room.side_point(side, s, hx + gap)
        c, sn = abs(math.cos(yaw)), abs(math.sin(yaw))
        rx, ry = c * hx + sn * hy, sn * hx + c * hy
        rect = (x - rx, y - ry, x + rx, y + ry)
        zr = (z, z + h)
        if spec.mount == "wall":
            if not room.side_free(side, s - hy, s + hy, *zr):
                continue
        else:
            if not room.free_rect(rect) or not room.side_free(side, s - hy, s + hy, 0.0, h):
                continue
            room.floor_rects.append(rect)
        room.side_items[side].append((s - hy, s + hy, zr[0], zr[1]))
        B.place(spec, x, y, z, yaw)
        return (x, y, yaw, rect, side, s)
    return None


def _place_free(rng, room: _Room, B: _Builder, spec: ObjectSpec, x, y, yaw):
    lo, hi = spec.extents()
    hx, hy = (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    rx, ry = c * hx + s * hy, s * hx + c * hy
    rect = (x - rx, y - ry, x + rx, y + ry)
    if not room.free_rect(rect):
        return None
    room.floor_rects.append(rect)
    B.place(spec, x, y, 0.0, yaw)
    return rect


def _on_support(rng, B: _Builder, spec: ObjectSpec, base, support, yaw, along=0.0):
    """Put ``spec`` on a support surface of an object placed at base = (x, y, z, yaw)."""
    (cx, cy, cz), (sx, sy) = support
    bx, by, bz, byaw = base
    ly = float(np.clip(along, -1, 1)) * sy
    c, s = math.cos(byaw), math.sin(byaw)
    x = bx + c * cx - s * (cy + ly)
    y = by + s * cx + c * (cy + ly)
    B.place(spec, x, y, bz + cz, byaw + yaw)


# ------------------------------------------------------------------------------------------------------------
# furnishing

def _support_of(spec: ObjectSpec):
    return spec.supports[0] if spec.supports else None


def _floor_item(rng, room, B, style, mb, name, sides=None, **kw):
    spec = build_object(name, rng, style, mb, **kw)
    res = _place_against_wall(rng, room, B, spec, sides)
    if res is None:
        return None
    x, y, yaw, rect, side, s = res
    return spec, (x, y, 0.0, yaw), side, s


def _wall_item(rng, room, B, style, mb, name, z=None, **kw):
    spec = build_object(name, rng, style, mb, **kw)
    lo, hi = spec.extents()
    if z is None:
        z = float(rng.uniform(*spec.wall_z)) if spec.wall_z != (0.0, 0.0) else 0.0
    z = min(z, room.ceiling - (hi[2] - lo[2]) - 0.05)
    return _place_against_wall(rng, room, B, spec, z=z, gap=0.0)


def _window_with_curtains(rng, room, B, style, mb):
    W = float(rng.uniform(0.9, 1.6))
    bottom, top = float(rng.uniform(0.75, 0.95)), room.ceiling - float(rng.uniform(0.25, 0.4))
    glass = mb.add((0.62, 0.72, 0.85), emit=float(rng.uniform(0.25, 0.5)))
    sides = list(room.sides)
    rng.shuffle(sides)
    for side in sides:
        L = room.sides[side][3]
        if L < W + 1.2:
            continue
        s = float(rng.uniform(0.6 + W / 2, L - 0.6 - W / 2))
        if not room.side_free(side, s - W / 2 - 0.4, s + W / 2 + 0.4, bottom - 0.7, room.ceiling):
            continue
        x, y, yaw = room.side_point(side, s, 0.011)
        win = ObjectSpec(None, [])
        from .objects import Part

        win.parts = [Part(BOX, (0, 0, 0), (0.01, W / 2, (top - bottom) / 2), glass)]
        B.place(win, x, y, (top + bottom) / 2, yaw)
        room.side_items[side].append((s - W / 2 - 0.4, s + W / 2 + 0.4, bottom - 0.7, room.ceiling))
        if rng.random() < 0.85:
            h = room.ceiling - 0.05 - float(rng.uniform(0.02, 0.35))
            for sign in (-1, 1):
                cw = float(rng.uniform(0.35, 0.6))
                spec = build_object("curtain", rng, style, mb, width=cw, height=h)
                sc = s + sign * (W / 2 + 0.05 - cw * float(rng.uniform(0.2, 0.6)))
                cx, cy, cyaw = room.side_point(side, sc, 0.06)
                B.place(spec, cx, cy, room.ceiling - 0.05 - h, cyaw)
        return True
    return False


def _furnish(rng, room: _Room, rtype: str, B: _Builder, style: Style, mb: MaterialBank):
    def maybe(p):
        return rng.random() < p

    if rtype == "bedroom":
        r = _floor_item(rng, room, B, style, mb, "bed")
        if r:
            spec, base, side, s = r
            for k in range(int(rng.integers(1, 4))):
                _on_support(rng, B, build_object("cushion", rng, style, mb, lying=True), base, _support_of(spec),
                            0.0, along=-0.6 + 0.6 * k)
            # nightstands either side
            for sign in (-1, 1):
                if maybe(0.6):
                    lo, hi = spec.extents()
                    ns = build_object("table", rng, style, mb, variant=3)
                    nlo, nhi = ns.extents()
                    off = (hi[1] - lo[1]) / 2 + (nhi[1] - nlo[1]) / 2 + 0.05
                    x, y, yaw = room.side_point(side, s + sign * off, (nhi[0] - nlo[0]) / 2 + 0.01)
                    _place_free(rng, room, B, ns, x, y, yaw)
        if maybe(0.6):
            _floor_item(rng, room, B, style, mb, "chest_of_drawers")
        if maybe(0.5):
            _floor_item(rng, room, B, style, mb, "cabinet")
        if maybe(0.3):
            _floor_item(rng, room, B, style, mb, "chair")
        if maybe(0.3):
            _wall_item(rng, room, B, style, mb, "tv_monitor", variant=0)
    elif rtype == "living":
        r = _floor_item(rng, room, B, style, mb, "sofa")
        if r:
            spec, base, side, s = r
            for k in range(int(rng.integers(0, 4))):
                _on_support(rng, B, build_object("cushion", rng, style, mb), base, _support_of(spec),
                            float(rng.uniform(-0.3, 0.3)), along=-0.8 + 0.8 * k)
            if maybe(0.85):  # coffee table in front of the sofa
                lo, hi = spec.extents()
                ct = build_object("table", rng, style, mb, variant=2)
                clo, chi = ct.extents()
                x, y, yaw = room.side_point(side, s, (hi[0] - lo[0]) + float(rng.uniform(0.35, 0.6)) + (chi[0] - clo[0]) / 2)
                _place_free(rng, room, B, ct, x, y, yaw)
        for _ in range(int(rng.integers(0, 3))):
            x0, y0, x1, y1 = room.rect
            if x1 - x0 < 2.0 or y1 - y0 < 2.0:
                break
            ch = build_object("chair", rng, style, mb, variant=2 if maybe(0.6) else None)
            x, y = float(rng.uniform(x0 + 0.8, x1 - 0.8)), float(rng.uniform(y0 + 0.8, y1 - 0.8))
            yaw = math.atan2((y0 + y1) / 2 - y, (x0 + x1) / 2 - x) + float(rng.uniform(-0.5, 0.5))
            if _place_free(rng, room, B, ch, x, y, yaw) and ch.supports and maybe(0.4):
                _on_support(rng, B, build_object("cushion", rng, style, mb), (x, y, 0.0, yaw), ch.supports[0], 0.0)
        if maybe(0.75):
            if maybe(0.5):
                _wall_item(rng, room, B, style, mb, "tv_monitor", variant=0)
            else:
                r = _floor_item(rng, room, B, style, mb, "cabinet", low=True)
                if r:
                    spec, base, _, _ = r
                    _on_support(rng, B, build_object("tv_monitor", rng, style, mb, variant=1), base,
                                _support_of(spec), 0.0, along=float(rng.uniform(-0.3, 0.3)))
        if maybe(0.35):
            r = _floor_item(rng, room, B, style, mb, "fireplace")
            if r and maybe(0.5):
                spec, base, _, _ = r
                _on_support(rng, B, build_object("plant", rng, style, mb), base, _support_of(spec), 0.0, 0.8)
        if maybe(0.4):
            _floor_item(rng, room, B, style, mb, "cabinet")
        if maybe(0.5):
            _floor_item(rng, room, B, style, mb, "shelving")
        if maybe(0.5):
            _floor_item(rng, room, B, style, mb, "lamp")
        if maybe(0.4):
            _floor_item(rng, room, B, style, mb, "plant")
    elif rtype == "bathroom":
        _floor_item(rng, room, B, style, mb, "toilet")
        _floor_item(rng, room, B, style, mb, "sink")
        if maybe(0.7):
            _floor_item(rng, room, B, style, mb, "bathtub")
        for _ in range(int(rng.integers(1, 4))):
            _wall_item(rng, room, B, style, mb, "towel")
        if maybe(0.4):
            _floor_item(rng, room, B, style, mb, "cabinet")
        if maybe(0.6):
            _wall_item(rng, room, B, style, mb, "mirror")
    elif rtype == "kitchen":
        x0, y0, x1, y1 = room.rect
        t = build_object("table", rng, style, mb, variant=0 if maybe(0.6) else 1)
        cx, cy = (x0 + x1) / 2 + float(rng.uniform(-0.3, 0.3)), (y0 + y1) / 2 + float(rng.uniform(-0.3, 0.3))
        if _place_free(rng, room, B, t, cx, cy, float(rng.choice([0.0, math.pi / 2]))):
            lo, hi = t.extents()
            rad = max(hi[0] - lo[0], hi[1] - lo[1]) / 2 + 0.35
            for k in range(int(rng.integers(2, 5))):
                a = k * math.pi / 2 + float(rng.uniform(-0.2, 0.2))
                ch = build_object("chair", rng, style, mb, variant=int(rng.integers(0, 2)))
                _place_free(rng, room, B, ch, cx + rad * math.cos(a), cy + rad * math.sin(a), a + math.pi)
        for _ in range(int(rng.integers(1, 4))):
            _floor_item(rng, room, B, style, mb, "cabinet")
        if maybe(0.6):
            _floor_item(rng, room, B, style, mb, "sink", variant=0)
        if maybe(0.5):
            _floor_item(rng, room, B, style, mb, "stool")
    # everywhere: pictures, windows with curtains, clutter
    for _ in range(int(rng.integers(0, 3)) + (1 if rtype == "living" else 0)):
        _wall_item(rng, room, B, style, mb, "picture")
    if rtype != "bathroom" or maybe(0.3):
        if maybe(0.8):
            _window_with_curtains(rng, room, B, style, mb)
    if maybe(0.35):
        x0, y0, x1, y1 = room.rect
        rg = build_object("rug", rng, style, mb)
        lo, hi = rg.extents()
        if x1 - x0 > hi[0] - lo[0] + 0.4 and y1 - y0 > hi[1] - lo[1] + 0.4:
            B.place(rg, (x0 + x1) / 2, (y0 + y1) / 2, 0.0, 0.0)
    for _ in range(int(rng.integers(0, 3))):
        name = ["box", "stool", "plant"][rng.integers(3)]
        _floor_item(rng, room, B, style, mb, name)


# ------------------------------------------------------------------------------------------------------------

def _surface_material(rng, style: Style, mb: MaterialBank, kind: str) -> int:
    if kind == "floor":
        pat = style.floor_patterns[rng.integers(len(style.floor_patterns))]
        c = style.pick(rng, style.floor_colors, 0.08)
        scale = {Pattern.PLANKS: rng.uniform(0.12, 0.2), Pattern.TILES: rng.uniform(0.3, 0.6),
                 Pattern.CHECKER: rng.uniform(0.4, 0.6), Pattern.NOISE: rng.uniform(0.05, 0.15)}.get(pat, 0.3)
        return mb.add(c, c * rng.uniform(0.6, 0.85), pat, float(scale))
    if kind == "wall":
        c = style.pick(rng, style.paints, 0.04)
        if rng.random() < 0.2:
            return mb.add(c, c * 0.85, Pattern.STRIPES, float(rng.uniform(0.08, 0.3)))
        return mb.add(c, c * 0.93, Pattern.NOISE, 0.5)
    return mb.add(np.clip(style.pick(rng, style.ceramics, 0.02) * 0.97, 0, 1))


def build_scene(rng: np.random.Generator, style: Style) -> Scene:
    """A furnished apartment of a few rooms, drawn from ``style``."""
    X = float(rng.uniform(*style.footprint[0]))
    Y = float(rng.uniform(*style.footprint[1]))
    ceiling = float(rng.uniform(*style.ceiling))
    n_rooms = int(rng.integers(style.rooms[0], style.rooms[1] + 1))
    walls = [_Wall("x", 0.0, 0.0, X), _Wall("x", Y, 0.0, X), _Wall("y", 0.0, 0.0, Y), _Wall("y", X, 0.0, Y)]
    cells = _split(rng, [(0.0, 0.0, X, Y)], walls, n_rooms, style)

    mb = MaterialBank()
    B = _Builder()
    # L-shaped flats: one corner room becomes solid
    void = None
    if len(cells) >= 3 and rng.random() < style.l_shape_prob:
        corner = [i for i, c in enumerate(cells) if (c[0] == 0.0 or c[2] == X) and (c[1] == 0.0 or c[3] == Y)]
        if corner:
            void = corner[rng.integers(len(corner))]
            c = cells[void]
            B.prim(BOX, ((c[0] + c[2]) / 2, (c[1] + c[3]) / 2, ceiling / 2), ((c[2] - c[0]) / 2 + WALL_T / 2,
                   (c[3] - c[1]) / 2 + WALL_T / 2, ceiling / 2), 0.0, WALL_MATERIAL, 0)
            B.footprints.append((c[0] - WALL_T / 2, c[1] - WALL_T / 2, c[2] + WALL_T / 2, c[3] + WALL_T / 2, ceiling, 0.0))
    # wall primitives (solid spans between doors, lintels above doors)
    for w in walls:
        if w.open:
            continue
        spans, cur = [], w.a - WALL_T / 2
        for d0, d1 in sorted(w.doors):
            spans.append((cur, d0))
            cur = d1
        spans.append((cur, w.b + WALL_T / 2))
        pieces = [(a, b, 0.0, ceiling) for a, b in spans if b - a > 1e-3]
        pieces += [(d0, d1, DOOR_H, ceiling) for d0, d1 in w.doors]
        for a, b, z0, z1 in pieces:
            if w.axis == "x":
                center, half = ((a + b) / 2, w.pos, (z0 + z1) / 2), ((b - a) / 2, WALL_T / 2, (z1 - z0) / 2)
            else:
                center, half = (w.pos, (a + b) / 2, (z0 + z1) / 2), (WALL_T / 2, (b - a) / 2, (z1 - z0) / 2)
            B.prim(BOX, center, half, 0.0, WALL_MATERIAL, 0)
            if z0 == 0.0:
                B.footprints.append((center[0] - half[0], center[1] - half[1], center[0] + half[0],
                                     center[1] + half[1], z1, 0.0))

    rooms_idx = [i for i in range(len(cells)) if i != void]
    cells_used = [cells[i] for i in rooms_idx]
    types = _room_types(rng, cells_used)
    rooms = []
    for c, t in zip(cells_used, types):
        rect = (c[0] + WALL_T / 2, c[1] + WALL_T / 2, c[2] - WALL_T / 2, c[3] - WALL_T / 2)
        room = _Room(rect, walls, ceiling)
        # columns in big open rooms
        if rng.random() < style.column_prob and room.area() > 12:
            x = float(rng.uniform(rect[0] + 1.2, rect[2] - 1.2))
            y = float(rng.uniform(rect[1] + 1.2, rect[3] - 1.2))
            B.prim(BOX, (x, y, ceiling / 2), (0.15, 0.15, ceiling / 2), 0.0, WALL_MATERIAL, 0)
            B.footprints.append((x - 0.15, y - 0.15, x + 0.15, y + 0.15, ceiling, 0.0))
            room.floor_rects.append((x - 0.15, y - 0.15, x + 0.15, y + 0.15))
        _furnish(rng, room, t, B, style, mb)
        rooms.append(room)

    # per-room surfaces and lights
    R = len(rooms)
    floor_m = np.array([_surface_material(rng, style, mb, "floor") for _ in range(R)])
    wall_m = np.array([_surface_material(rng, style, mb, "wall") for _ in range(R)])
    ceil_m = np.array([_surface_material(rng, style, mb, "ceiling") for _ in range(R)])
    ambient = np.zeros(R)
    lpos = np.zeros((R, 2, 3))
    lcol = np.zeros((R, 2, 3))
    lamp_mat = mb.add((1.0, 0.97, 0.9), emit=1.0)
    for k, room in enumerate(rooms):
        x0, y0, x1, y1 = room.rect
        dim = rng.random() < style.dim_room_prob
        ambient[k] = rng.uniform(*style.ambient) * (rng.uniform(0.25, 0.45) if dim else 1.0)
        n_l = 2 if max(x1 - x0, y1 - y0) > 4.0 else 1
        for l in range(n_l):
            if n_l == 1:
                p = ((x0 + x1) / 2, (y0 + y1) / 2)
            elif x1 - x0 > y1 - y0:
                p = (x0 + (x1 - x0) * (0.27 + 0.46 * l), (y0 + y1) / 2)
            else:
                p = ((x0 + x1) / 2, y0 + (y1 - y0) * (0.27 + 0.46 * l))
            inten = rng.uniform(*style.light_intensity) * (rng.uniform(0.15, 0.35) if dim else 1.0)
            lpos[k, l] = (p[0], p[1], ceiling - 0.3)
            lcol[k, l] = np.asarray(style.light_color) * inten
            B.prim(CYLINDER, (p[0], p[1], ceiling - 0.02), (0.18, 0.18, 0.02), 0.0, lamp_mat, 0)

    # room-id grid; wall cells take a neighbouring room's id
    gx, gy = int(math.ceil(X / GRID_RES)) + 1, int(math.ceil(Y / GRID_RES)) + 1
    xs = (np.arange(gx) + 0.5) * GRID_RES
    ys = (np.arange(gy) + 0.5) * GRID_RES
    grid = -np.ones((gy, gx), dtype=np.int64)
    for k, room in enumerate(rooms):
        x0, y0, x1, y1 = room.rect
        grid[np.ix_((ys >= y0) & (ys < y1), (xs >= x0) & (xs < x1))] = k
    for _ in range(int(WALL_T / GRID_RES) + 4):
        if (grid >= 0).all():
            break
        for ax, sh in ((0, 1), (0, -1), (1, 1), (1, -1)):
            nb = np.roll(grid, sh, axis=ax)
            fill = (grid < 0) & (nb >= 0)
            grid[fill] = nb[fill]
    grid[grid < 0] = 0

    # navigation grid: cells whose centre is at least ROBOT_RADIUS from anything standing on the floor
    nx, ny = int(math.ceil(X / NAV_RES)), int(math.ceil(Y / NAV_RES))
    cx = (np.arange(nx) + 0.5) * NAV_RES
    cy = (np.arange(ny) + 0.5) * NAV_RES
    free = np.ones((ny, nx), dtype=bool)
    free[:, (cx < ROBOT_RADIUS + WALL_T / 2) | (cx > X - ROBOT_RADIUS - WALL_T / 2)] = False
    free[(cy < ROBOT_RADIUS + WALL_T / 2) | (cy > Y - ROBOT_RADIUS - WALL_T / 2), :] = False
    for (x0, y0, x1, y1, zmax, zmin) in B.footprints:
        if zmax < 0.02 or zmin > 1.6:  # rugs, things on walls above head height
            continue
        r = ROBOT_RADIUS
        free[np.ix_((cy > y0 - r) & (cy < y1 + r), (cx > x0 - r) & (cx < x1 + r))] = False

    return Scene(
        style=style.name, size=(X, Y), ceiling=ceiling,
        prim_kind=np.asarray(B.kind, dtype=np.int64),
        prim_center=np.asarray(B.center, dtype=np.float64).reshape(-1, 3),
        prim_half=np.asarray(B.half, dtype=np.float64).reshape(-1, 3),
        prim_yaw=np.asarray(B.yaw, dtype=np.float64),
        prim_material=np.asarray(B.mat, dtype=np.int64),
        prim_instance=np.asarray(B.inst, dtype=np.int64),
        materials=mb.arrays(),
        instance_category=np.asarray(B.inst_cat, dtype=np.int64),
        room_floor_mat=floor_m, room_wall_mat=wall_m, room_ceil_mat=ceil_m,
        room_ambient=ambient, light_pos=lpos, light_color=lcol, light_falloff=style.light_falloff,
        room_grid=grid, nav_free=free, room_types=types,
    )
