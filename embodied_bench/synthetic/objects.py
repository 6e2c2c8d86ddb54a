"""Furniture of the 15 paper classes (and unlabelled look-alike clutter) built from primitives.

Each builder returns an :class:`ObjectSpec` in the object's local frame: origin at the centre of its footprint on
its base (floor, or the mounting height for wall objects), front facing local +x, local y across the object,
z up.  Every class has a shape family (a few variants chosen by the style, all sizes drawn per instance) and a
texture family; some details are only on the front (drawers, doors, screens, painted content, fireplace opening),
so that from the side or back some classes look alike (cabinet / chest of drawers / nightstand, picture / TV /
mirror, sofa / armchair / bed, towel / curtain, chair / stool).
"""
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from .styles import MaterialBank, Pattern, Style

__all__ = ["BOX", "CYLINDER", "ELLIPSOID", "Part", "ObjectSpec", "BUILDERS", "build_object"]

BOX, CYLINDER, ELLIPSOID = 0, 1, 2


@dataclass
class Part:
    kind: int  # BOX | CYLINDER (vertical axis; half = (r, r, hz)) | ELLIPSOID (semi-axes = half)
    center: Tuple[float, float, float]
    half: Tuple[float, float, float]
    material: int
    labelled: bool = True  # False: part of the object's surroundings (towel rail, curtain rod), not of the instance


@dataclass
class ObjectSpec:
    category: Optional[str]  # one of the paper's classes, or None for unlabelled clutter
    parts: List[Part]
    mount: str = "floor"  # "floor" | "wall" | "surface" (stands on a support surface)
    wall_z: Tuple[float, float] = (0.0, 0.0)  # for wall objects: range of the base height
    supports: List[Tuple[Tuple[float, float, float], Tuple[float, float]]] = field(default_factory=list)
    # supports: (local centre of a top surface, (half x, half y)) where cushions, screens, lamps can stand

    def extents(self) -> Tuple[np.ndarray, np.ndarray]:
        lo = np.array([np.inf] * 3)
        hi = -lo
        for p in self.parts:
            c, h = np.asarray(p.center), np.asarray(p.half)
            lo, hi = np.minimum(lo, c - h), np.maximum(hi, c + h)
        return lo, hi

    def recenter(self) -> "ObjectSpec":
        """Shift so that the footprint is centred at the origin and the lowest point is at z = 0."""
        lo, hi = self.extents()
        off = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        for p in self.parts:
            p.center = tuple(np.asarray(p.center) + off)
        self.supports = [(tuple(np.asarray(c) + off), h) for c, h in self.supports]
        return self


def _box(mat, cx, cy, cz, hx, hy, hz, labelled=True):
    return Part(BOX, (cx, cy, cz), (hx, hy, hz), mat, labelled)


def _cyl(mat, cx, cy, cz, r, hz, labelled=True):
    return Part(CYLINDER, (cx, cy, cz), (r, r, hz), mat, labelled)


def _ell(mat, cx, cy, cz, ax, ay, az, labelled=True):
    return Part(ELLIPSOID, (cx, cy, cz), (ax, ay, az), mat, labelled)


def _u(rng, a, b):
    return float(rng.uniform(a, b))


def _wood(rng, st: Style, mb: MaterialBank, front_pattern=None, scale=1.0):
    c = st.pick(rng, st.woods)
    if front_pattern is not None:
        return mb.add(c, c * 0.55, front_pattern, scale)
    pat = st.wood_patterns[rng.integers(len(st.wood_patterns))]
    return mb.add(c, c * 0.75, pat, _u(rng, 0.05, 0.12) if pat == Pattern.WOOD else _u(rng, 0.1, 0.2))


def _fabric(rng, st: Style, mb: MaterialBank):
    c = st.pick(rng, st.fabrics, 0.1)
    pat = st.fabric_patterns[rng.integers(len(st.fabric_patterns))]
    second = np.clip(c * _u(rng, 0.6, 0.85) + _u(rng, 0.0, 0.1), 0, 1)
    return mb.add(c, second, pat, _u(rng, 0.04, 0.12))


def _ceramic(rng, st, mb):
    return mb.add(st.pick(rng, st.ceramics, 0.02))


def _metal(rng, st, mb):
    return mb.add(st.pick(rng, st.metals, 0.05))


def _legs(mat, hx, hy, h, r, inset, round_legs=False):
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx, cy = sx * (hx - inset), sy * (hy - inset)
            out.append(_cyl(mat, cx, cy, h / 2, r, h / 2) if round_legs else _box(mat, cx, cy, h / 2, r, r, h / 2))
    return out


# --- the 15 classes -----------------------------------------------------------------------------------------

def bed(rng, st, mb, variant=None):
    L, W = _u(rng, 1.9, 2.15), float(rng.choice([0.95, 1.4, 1.6, 1.8])) * _u(rng, 0.97, 1.03)
    h = _u(rng, 0.22, 0.34)
    wood = _wood(rng, st, mb)
    mattress = mb.add(np.clip(st.pick(rng, st.ceramics, 0.03) * 0.95, 0, 1))
    blanket = _fabric(rng, st, mb)
    hb = _u(rng, 0.85, 1.2)
    parts = [
        _box(wood, 0, 0, h / 2, L / 2, W / 2, h / 2),
        _box(mattress, 0, 0, h + 0.1, L / 2 - 0.02, W / 2 - 0.02, 0.1),
        _box(blanket, L * 0.175, 0, h + 0.12, L * 0.325, W / 2 + 0.01, 0.1),
        _box(wood, -L / 2 - 0.04, 0, hb / 2, 0.04, W / 2 + 0.03, hb / 2),
    ]
    if rng.random() < 0.5:  # footboard
        parts.append(_box(wood, L / 2 + 0.03, 0, (h + 0.25) / 2, 0.03, W / 2 + 0.03, (h + 0.25) / 2))
    return ObjectSpec("bed", parts, supports=[((-L / 2 + 0.3, 0, h + 0.2), (0.12, W / 2 - 0.25))])


def sofa(rng, st, mb, variant=None):
    v = st.variant(rng, "sofa", 2) if variant is None else variant
    D, W = _u(rng, 0.8, 1.0), _u(rng, 1.5, 2.4)
    fab = _fabric(rng, st, mb)
    seat_fab = fab if rng.random() < 0.6 else _fabric(rng, st, mb)
    seat_h = _u(rng, 0.4, 0.46)
    back_h = _u(rng, 0.75, 0.9) if v == 0 else _u(rng, 0.62, 0.72)
    arm = 0.09 if v == 0 else 0.0
    parts = [
        _box(seat_fab, 0.1, 0, seat_h / 2, D / 2 - 0.1, W / 2 - 2 * arm, seat_h / 2),
        _box(fab, -D / 2 + 0.1, 0, back_h / 2, 0.1, W / 2, back_h / 2),
    ]
    if v == 0:
        arm_h = _u(rng, 0.55, 0.65)
        parts += [_box(fab, 0, s * (W / 2 - arm), arm_h / 2, D / 2, arm, arm_h / 2) for s in (-1, 1)]
    else:  # low legs
        parts = [_box(p.material, p.center[0], p.center[1], p.center[2] + 0.08, *p.half[:2], p.half[2]) for p in parts]
        parts += _legs(_metal(rng, st, mb), D / 2, W / 2, 0.08, 0.02, 0.06)
    top = seat_h + (0.08 if v == 1 else 0.0)
    return ObjectSpec("sofa", parts, supports=[((-D / 2 + 0.3, 0, top), (0.06, W / 2 - 2 * arm - 0.25))])


def chair(rng, st, mb, variant=None):
    v = st.variant(rng, "chair", 3) if variant is None else variant
    if v == 2:  # armchair: a small upholstered sofa
        D, W = _u(rng, 0.75, 0.9), _u(rng, 0.75, 0.95)
        fab = _fabric(rng, st, mb)
        seat_h, back_h, arm_h = _u(rng, 0.4, 0.46), _u(rng, 0.8, 1.0), _u(rng, 0.55, 0.65)
        parts = [
            _box(fab, 0.08, 0, seat_h / 2, D / 2 - 0.08, W / 2 - 0.2, seat_h / 2),
            _box(fab, -D / 2 + 0.08, 0, back_h / 2, 0.08, W / 2, back_h / 2),
            _box(fab, 0, -W / 2 + 0.1, arm_h / 2, D / 2, 0.1, arm_h / 2),
            _box(fab, 0, W / 2 - 0.1, arm_h / 2, D / 2, 0.1, arm_h / 2),
        ]
        return ObjectSpec("chair", parts, supports=[((-D / 2 + 0.25, 0, seat_h), (0.05, 0.1))])
    D, W = _u(rng, 0.42, 0.5), _u(rng, 0.42, 0.5)
    seat_h, top = _u(rng, 0.43, 0.48), _u(rng, 0.82, 1.0)
    frame = _wood(rng, st, mb) if rng.random() < 0.7 else _metal(rng, st, mb)
    seat = frame if rng.random() < 0.5 else _fabric(rng, st, mb)
    round_legs = v == 1
    parts = _legs(frame, D / 2, W / 2, seat_h - 0.03, 0.02, 0.03, round_legs)
    if round_legs and rng.random() < 0.5:
        parts.append(_cyl(seat, 0, 0, seat_h - 0.015, min(D, W) / 2, 0.025))
    else:
        parts.append(_box(seat, 0, 0, seat_h - 0.015, D / 2, W / 2, 0.025))
    parts.append(_box(frame, -D / 2 + 0.02, 0, (seat_h + top) / 2 + 0.05, 0.02, W / 2, (top - seat_h) / 2 - 0.05))
    parts += [_box(frame, -D / 2 + 0.02, s * (W / 2 - 0.02), (seat_h + top) / 2, 0.02, 0.02, (top - seat_h) / 2)
              for s in (-1, 1)]
    return ObjectSpec("chair", parts)


def table(rng, st, mb, variant=None):
    v = st.variant(rng, "table", 3) if variant is None else variant
    wood = _wood(rng, st, mb)
    if v == 3:  # nightstand: a box with one drawer (Replica maps nightstands to "table")
        s, h = _u(rng, 0.4, 0.5), _u(rng, 0.5, 0.62)
        body = _wood(rng, st, mb, Pattern.DRAWERS, float(rng.integers(1, 3)))
        return ObjectSpec("table", [_box(body, 0, 0, h / 2, s / 2, s / 2, h / 2)], supports=[((0, 0, h), (0.1, 0.1))])
    if v == 1:  # round table on a pedestal
        r, h = _u(rng, 0.4, 0.6), _u(rng, 0.72, 0.77)
        parts = [_cyl(wood, 0, 0, h - 0.02, r, 0.02), _cyl(wood, 0, 0, h / 2, 0.05, h / 2), _cyl(wood, 0, 0, 0.02, r * 0.5, 0.02)]
        return ObjectSpec("table", parts, supports=[((0, 0, h), (r * 0.5, r * 0.5))])
    if v == 2:  # coffee table with a lower shelf
        L, W, h = _u(rng, 0.5, 0.7), _u(rng, 0.9, 1.3), _u(rng, 0.38, 0.48)
        parts = [_box(wood, 0, 0, h - 0.02, L / 2, W / 2, 0.02), _box(wood, 0, 0, 0.12, L / 2 - 0.04, W / 2 - 0.04, 0.01)]
        parts += _legs(wood, L / 2, W / 2, h - 0.04, 0.025, 0.03)
        return ObjectSpec("table", parts, supports=[((0, 0, h), (L / 2 - 0.1, W / 2 - 0.15))])
    L, W, h = _u(rng, 0.75, 1.0), _u(rng, 0.9, 1.8), _u(rng, 0.72, 0.78)
    parts = [_box(wood, 0, 0, h - 0.02, L / 2, W / 2, 0.02)] + _legs(wood, L / 2, W / 2, h - 0.04, 0.03, 0.05)
    return ObjectSpec("table", parts, supports=[((0, 0, h), (L / 2 - 0.15, W / 2 - 0.2))])


def cabinet(rng, st, mb, variant=None, low=False):
    v = st.variant(rng, "cabinet", 2) if variant is None else variant
    D, W = _u(rng, 0.4, 0.6), _u(rng, 0.5, 1.6)
    H = _u(rng, 0.45, 0.6) if low else (_u(rng, 0.8, 1.0) if rng.random() < 0.5 else _u(rng, 1.6, 2.1))
    body = _wood(rng, st, mb, Pattern.DOORS, 2.0)
    lift = 0.12 if v == 1 else 0.0
    parts = [_box(body, 0, 0, lift + (H - lift) / 2, D / 2, W / 2, (H - lift) / 2)]
    if v == 1:
        parts += _legs(_metal(rng, st, mb), D / 2, W / 2, lift, 0.02, 0.05)
    return ObjectSpec("cabinet", parts, supports=[((0, 0, H), (D / 2 - 0.1, W / 2 - 0.15))])


def chest_of_drawers(rng, st, mb, variant=None):
    D, W, H = _u(rng, 0.42, 0.55), _u(rng, 0.7, 1.3), _u(rng, 0.75, 1.25)
    body = _wood(rng, st, mb, Pattern.DRAWERS, float(rng.integers(3, 6)))
    lift = 0.08 if rng.random() < 0.4 else 0.0
    parts = [_box(body, 0, 0, lift + (H - lift) / 2, D / 2, W / 2, (H - lift) / 2)]
    if lift:
        parts += _legs(_wood(rng, st, mb), D / 2, W / 2, lift, 0.025, 0.04)
    return ObjectSpec("chest_of_drawers", parts, supports=[((0, 0, H), (D / 2 - 0.1, W / 2 - 0.15))])


def toilet(rng, st, mb, variant=None):
    cer = _ceramic(rng, st, mb)
    r = _u(rng, 0.17, 0.21)
    parts = [
        _cyl(cer, 0.05, 0, 0.19, r * 0.8, 0.19),
        _ell(cer, 0.08, 0, 0.34, r * 1.25, r, 0.07),
        _box(cer, -0.2, 0, 0.6, 0.09, _u(rng, 0.18, 0.22), _u(rng, 0.16, 0.22)),
    ]
    if rng.random() < 0.5:
        parts.append(_ell(mb.add(st.pick(rng, st.ceramics) * 0.9), 0.08, 0, 0.41, r * 1.2, r * 0.95, 0.015))
    return ObjectSpec("toilet", parts)


def sink(rng, st, mb, variant=None):
    v = st.variant(rng, "sink", 2) if variant is None else variant
    cer = _ceramic(rng, st, mb)
    basin_in = mb.add(st.pick(rng, st.ceramics) * 0.75)
    tap = _metal(rng, st, mb)
    if v == 0:  # vanity unit (a cabinet below, hence look-alike from the side)
        D, W, H = _u(rng, 0.45, 0.55), _u(rng, 0.6, 1.0), _u(rng, 0.8, 0.88)
        parts = [
            _box(_wood(rng, st, mb, Pattern.DOORS, 2.0), 0, 0, (H - 0.04) / 2, D / 2, W / 2, (H - 0.04) / 2),
            _box(cer, 0, 0, H - 0.02, D / 2 + 0.02, W / 2 + 0.02, 0.02),
            _ell(basin_in, 0.03, 0, H, D * 0.32, min(W * 0.3, 0.25), 0.012),
            _cyl(tap, -D / 2 + 0.06, 0, H + 0.08, 0.015, 0.08),
        ]
    else:  # pedestal basin
        D, W, H = _u(rng, 0.4, 0.5), _u(rng, 0.45, 0.6), _u(rng, 0.8, 0.88)
        parts = [
            _cyl(cer, -0.02, 0, (H - 0.15) / 2, 0.08, (H - 0.15) / 2),
            _box(cer, 0, 0, H - 0.075, D / 2, W / 2, 0.075),
            _ell(basin_in, 0.02, 0, H, D * 0.35, W * 0.35, 0.012),
            _cyl(tap, -D / 2 + 0.05, 0, H + 0.07, 0.015, 0.07),
        ]
    return ObjectSpec("sink", parts)


def bathtub(rng, st, mb, variant=None):
    L, W, H, t = _u(rng, 1.5, 1.8), _u(rng, 0.7, 0.82), _u(rng, 0.5, 0.6), 0.07
    cer, inner = _ceramic(rng, st, mb), mb.add(st.pick(rng, st.ceramics) * np.array([0.85, 0.9, 0.95]))
    parts = [
        _box(inner, 0, 0, 0.08, L / 2 - t, W / 2 - t, 0.08),
        _box(cer, 0, -W / 2 + t / 2, H / 2, L / 2, t / 2, H / 2),
        _box(cer, 0, W / 2 - t / 2, H / 2, L / 2, t / 2, H / 2),
        _box(cer, -L / 2 + t / 2, 0, H / 2, t / 2, W / 2 - t, H / 2),
        _box(cer, L / 2 - t / 2, 0, H / 2, t / 2, W / 2 - t, H / 2),
    ]
    # tubs stand along a wall with their long side: local x is the depth, so swap x and y
    parts = [Part(p.kind, (p.center[1], p.center[0], p.center[2]), (p.half[1], p.half[0], p.half[2]), p.material)
             for p in parts]
    return ObjectSpec("bathtub", parts)


def towel(rng, st, mb, variant=None):
    W, H = _u(rng, 0.35, 0.7), _u(rng, 0.5, 0.9)
    c = st.pick(rng, st.fabrics, 0.15)
    mat = mb.add(c, np.clip(c * 0.6 + 0.25, 0, 1), Pattern.STRIPES if rng.random() < 0.6 else Pattern.NOISE,
                 _u(rng, 0.05, 0.15))
    rail = _metal(rng, st, mb)
    parts = [
        _box(mat, 0.03, 0, H / 2, 0.012, W / 2, H / 2),
        _box(rail, 0.03, 0, H + 0.01, 0.015, W / 2 + 0.08, 0.012, labelled=False),
        _box(rail, 0.0, 0, H + 0.01, 0.015, 0.02, 0.02, labelled=False),
    ]
    return ObjectSpec("towel", parts, mount="wall", wall_z=(1.6 - H, 1.75 - H))


def curtain(rng, st, mb, variant=None, width=None, height=2.2):
    W = width if width is not None else _u(rng, 0.5, 1.2)
    c = st.pick(rng, st.fabrics, 0.12)
    mat = mb.add(c, c * 0.55, Pattern.FOLDS, _u(rng, 0.1, 0.2))
    return ObjectSpec("curtain", [_box(mat, 0.0, 0, height / 2, 0.035, W / 2, height / 2)], mount="wall")


def picture(rng, st, mb, variant=None):
    W, H = _u(rng, 0.3, 1.0), _u(rng, 0.3, 0.8)
    frame = st.pick(rng, st.woods + st.metals)
    art = st.pick(rng, st.fabrics + st.paints, 0.3)
    mat = mb.add(frame, art, Pattern.PICTURE, float(rng.integers(1, 10_000)))
    return ObjectSpec("picture", [_box(mat, 0, 0, H / 2, 0.015, W / 2, H / 2)], mount="wall",
                      wall_z=(1.45 - H / 2, 1.7 - H / 2))


def tv_monitor(rng, st, mb, variant=None):
    v = st.variant(rng, "tv_monitor", 2) if variant is None else variant
    W = _u(rng, 0.8, 1.3) if v == 0 else _u(rng, 0.6, 1.1)
    H = W * _u(rng, 0.56, 0.62)
    case = mb.add(st.pick(rng, [(0.05, 0.05, 0.06), (0.2, 0.2, 0.22), (0.7, 0.7, 0.72)]))
    screen = mb.add((0.05, 0.05, 0.06), (0.02, 0.025, 0.035), Pattern.SCREEN, float(rng.integers(1, 10_000)),
                    emit=float(rng.choice([0.0, 0.0, 0.35])))
    if v == 0:
        parts = [_box(screen, 0, 0, H / 2, 0.03, W / 2, H / 2)]
        return ObjectSpec("tv_monitor", parts, mount="wall", wall_z=(1.15 - H / 2, 1.4 - H / 2))
    parts = [
        _box(screen, 0, 0, 0.08 + H / 2, 0.025, W / 2, H / 2),
        _box(case, 0, 0, 0.045, 0.02, 0.03, 0.045),
        _box(case, 0, 0, 0.005, 0.1, W * 0.2, 0.005),
    ]
    return ObjectSpec("tv_monitor", parts, mount="surface")


def fireplace(rng, st, mb, variant=None):
    D, W, H = _u(rng, 0.35, 0.5), _u(rng, 1.2, 1.7), _u(rng, 1.0, 1.2)
    brick = st.pick(rng, [(0.55, 0.25, 0.18), (0.6, 0.58, 0.55), (0.75, 0.72, 0.65), (0.3, 0.3, 0.32)])
    body = mb.add(brick, brick * 0.55, Pattern.FIREPLACE, 1.0, emit=float(rng.choice([0.0, 0.6])))
    mantel = _wood(rng, st, mb)
    parts = [_box(body, 0, 0, H / 2, D / 2, W / 2, H / 2), _box(mantel, 0.03, 0, H + 0.03, D / 2 + 0.05, W / 2 + 0.08, 0.03)]
    return ObjectSpec("fireplace", parts, supports=[((0.03, 0, H + 0.06), (0.05, W / 2 - 0.1))])


def cushion(rng, st, mb, variant=None, lying=False):
    mat = _fabric(rng, st, mb)
    s = _u(rng, 0.18, 0.26)
    if lying:  # pillow on a bed
        return ObjectSpec("cushion", [_ell(mat, 0, 0, 0.07, s * 1.1, s * 1.6, 0.075)], mount="surface")
    if rng.random() < 0.5:
        return ObjectSpec("cushion", [_ell(mat, 0, 0, s, 0.08, s * 1.05, s)], mount="surface")
    return ObjectSpec("cushion", [_box(mat, 0, 0, s * 0.95, 0.06, s, s * 0.95)], mount="surface")


# --- unlabelled clutter (look-alikes and context) --------------------------------------------------------------

def stool(rng, st, mb, variant=None):
    h, r = _u(rng, 0.45, 0.75), _u(rng, 0.15, 0.2)
    m = _wood(rng, st, mb) if rng.random() < 0.6 else _metal(rng, st, mb)
    parts = [_cyl(m, 0, 0, h - 0.02, r, 0.02)]
    parts += [_cyl(m, 0.7 * r * np.cos(a), 0.7 * r * np.sin(a), (h - 0.04) / 2, 0.015, (h - 0.04) / 2)
              for a in (0.3, 2.4, 4.5)]
    return ObjectSpec(None, parts)


def shelving(rng, st, mb, variant=None):
    D, W, H = _u(rng, 0.3, 0.4), _u(rng, 0.6, 1.2), _u(rng, 1.2, 2.0)
    m = _wood(rng, st, mb)
    parts = [_box(m, 0, s * (W / 2 - 0.015), H / 2, D / 2, 0.015, H / 2) for s in (-1, 1)]
    parts.append(_box(m, -D / 2 + 0.01, 0, H / 2, 0.01, W / 2, H / 2))
    n = int(rng.integers(3, 6))
    for k in range(n + 1):
        z = 0.02 + k * (H - 0.04) / n
        parts.append(_box(m, 0, 0, z, D / 2, W / 2 - 0.03, 0.015))
        if k < n:  # books / boxes on the shelf
            y = -W / 2 + 0.05
            while y < W / 2 - 0.1 and rng.random() < 0.85:
                bw, bh = _u(rng, 0.03, 0.12), _u(rng, 0.12, min(0.3, (H - 0.04) / n - 0.05))
                col = mb.add(rng.uniform(0.1, 0.8, 3))
                parts.append(_box(col, 0, y + bw / 2, z + 0.015 + bh / 2, D / 2 - 0.05, bw / 2, bh / 2))
                y += bw + _u(rng, 0.0, 0.08)
    return ObjectSpec(None, parts)


def lamp(rng, st, mb, variant=None):
    h = _u(rng, 1.3, 1.7)
    m = _metal(rng, st, mb)
    shade = mb.add(st.pick(rng, st.fabrics + st.ceramics, 0.05), emit=0.5)
    parts = [_cyl(m, 0, 0, 0.015, 0.14, 0.015), _cyl(m, 0, 0, h / 2, 0.012, h / 2), _cyl(shade, 0, 0, h, 0.18, 0.13)]
    return ObjectSpec(None, parts)


def plant(rng, st, mb, variant=None):
    pot = mb.add(st.pick(rng, st.ceramics + st.metals))
    leaves = mb.add(np.array([0.12, 0.35, 0.1]) * _u(rng, 0.7, 1.2), np.array([0.05, 0.2, 0.05]), Pattern.NOISE, 0.04)
    r, h = _u(rng, 0.12, 0.2), _u(rng, 0.25, 0.4)
    fol = _u(rng, 0.25, 0.45)
    return ObjectSpec(None, [_cyl(pot, 0, 0, h / 2, r, h / 2), _ell(leaves, 0, 0, h + fol * 0.8, fol, fol, fol * 1.2)])


def mirror(rng, st, mb, variant=None):
    W, H = _u(rng, 0.4, 0.8), _u(rng, 0.6, 1.0)
    mat = mb.add((0.25, 0.25, 0.27), (0.55, 0.6, 0.65), Pattern.SCREEN, float(rng.integers(1, 10_000)))
    return ObjectSpec(None, [_box(mat, 0, 0, H / 2, 0.015, W / 2, H / 2)], mount="wall", wall_z=(1.5 - H / 2, 1.7 - H / 2))


def rug(rng, st, mb, variant=None):
    L, W = _u(rng, 1.2, 2.4), _u(rng, 0.8, 1.8)
    c = st.pick(rng, st.fabrics, 0.15)
    mat = mb.add(c, c * 0.6, [Pattern.STRIPES, Pattern.CHECKER, Pattern.NOISE][rng.integers(3)], _u(rng, 0.1, 0.3))
    return ObjectSpec(None, [_box(mat, 0, 0, 0.006, L / 2, W / 2, 0.006)])


def clutter_box(rng, st, mb, variant=None):
    s = rng.uniform(0.15, 0.45, 3)
    mat = mb.add(rng.uniform(0.2, 0.75, 3))
    return ObjectSpec(None, [_box(mat, 0, 0, s[2] / 2, s[0] / 2, s[1] / 2, s[2] / 2)])


BUILDERS: Dict[str, Callable] = {
    "bed": bed, "towel": towel, "fireplace": fireplace, "picture": picture, "cabinet": cabinet, "toilet": toilet,
    "curtain": curtain, "table": table, "sofa": sofa, "cushion": cushion, "bathtub": bathtub, "chair": chair,
    "chest_of_drawers": chest_of_drawers, "sink": sink, "tv_monitor": tv_monitor,
    # unlabelled
    "stool": stool, "shelving": shelving, "lamp": lamp, "plant": plant, "mirror": mirror, "rug": rug,
    "box": clutter_box,
}


def build_object(name: str, rng: np.random.Generator, style: Style, mb: MaterialBank, **kw) -> ObjectSpec:
    spec = BUILDERS[name](rng, style, mb, **kw)
    return spec.recenter()
