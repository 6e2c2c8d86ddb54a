"""Vectorised ray casting of a :class:`~.scene.Scene` with a pinhole camera (NumPy, float32).

Per frame: one ray per pixel centre; the floor and ceiling planes are intersected analytically for all rays,
then every primitive whose screen-space bounding rectangle (near-plane clipped) is non-empty is intersected
with the rays of that rectangle only, keeping the nearest hit (a z-buffer).  Shading is deferred: the hit
point, the primitive's local frame, its texture family and the lights of the room the point belongs to give the
colour.  Depth is the camera z of the hit (metric, what an RGB-D sensor reports).

Camera conventions: OpenCV (x right, y down, z forward); ``pose`` is 4x4 camera-to-world; world z up.
"""
import math
from typing import Dict, Optional

import numpy as np
import torch

from detic_memory.geometry import intrinsics_from_fov

from .objects import BOX, CYLINDER, ELLIPSOID
from .scene import WALL_MATERIAL, Scene
from .styles import Pattern

__all__ = ["Renderer"]

FLOOR, CEILING, NOTHING = -1, -2, -3
_BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]])


def _hash2(i, j):
    """Deterministic pseudo-random value in [0, 1) per integer lattice point."""
    h = np.sin(i * 12.9898 + j * 78.233) * 43758.5453
    return h - np.floor(h)


def _frac(x):
    return x - np.floor(x)


class Renderer:
    def __init__(self, scene: Scene, width: int, height: int, hfov_deg: float = 90.0, near: float = 0.05):
        self.scene = scene
        self.width, self.height = int(width), int(height)
        self.K = intrinsics_from_fov(hfov_deg, width, height, dtype=torch.float64).numpy()
        self.near = near
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        self.d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).astype(np.float32)
        s = scene
        self.n_prims = len(s.prim_kind)
        yaw = s.prim_yaw
        self.cos, self.sin = np.cos(yaw), np.sin(yaw)
        quarter = np.round(yaw / (math.pi / 2))
        self.axis_aligned = np.abs(yaw - quarter * math.pi / 2) < 1e-6
        swap = (quarter.astype(np.int64) % 2) == 1
        self.world_half = s.prim_half.copy()
        self.world_half[swap, 0], self.world_half[swap, 1] = s.prim_half[swap, 1], s.prim_half[swap, 0]
        # bounding-box corners in world (P, 8, 3)
        sgn = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = sgn[None] * s.prim_half[:, None, :]
        c, sn = self.cos[:, None], self.sin[:, None]
        self.corners = np.stack([c * local[..., 0] - sn * local[..., 1], sn * local[..., 0] + c * local[..., 1],
                                 local[..., 2]], -1) + s.prim_center[:, None, :]
        extra = np.array([[0, 0, 0, 1, 1, 1, 1, 0, -1, 0]] * 3, dtype=np.float64)  # floor, ceiling, nothing
        self.table = np.concatenate([np.concatenate([s.prim_center, s.prim_half, self.cos[:, None], self.sin[:, None],
                                                     s.prim_kind[:, None], s.prim_material[:, None]], 1), extra],
                                    0).astype(np.float32)
        self.light_pos = s.light_pos.astype(np.float32)
        self.light_color = s.light_color.astype(np.float32)
        # display transform: soft highlight roll-off and gamma, as a lookup table on 12-bit linear values
        lin = np.arange(4096, dtype=np.float64) / 4095.0 * 4.0
        self.lut = np.clip(np.power(lin / (1.0 + 0.25 * lin), 1 / 2.2) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        m = s.materials
        self.mat_base, self.mat_second = m["base"], m["second"]
        self.mat_pattern, self.mat_scale, self.mat_emit = m["pattern"], m["scale"], m["emit"]

    # --------------------------------------------------------------------------------------------------------
    def _screen_rects(self, R, o):
        """Per primitive: (x0, y0, x1, y1) pixel rectangle that may contain it, or x1 <= x0 when invisible."""
        K, near, W, H = self.K, self.near, self.width, self.height
        pc = (self.corners - o) @ R  # camera coordinates (P, 8, 3)
        z = pc[..., 2]
        a, b = pc[:, _BOX_EDGES[:, 0]], pc[:, _BOX_EDGES[:, 1]]
        za, zb = a[..., 2], b[..., 2]
        cross = (za - near) * (zb - near) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = np.where(cross, (near - za) / (zb - za), 0.0)
        xp = a + tt[..., None] * (b - a)
        pts = np.concatenate([pc, xp], 1)
        valid = np.concatenate([z >= near, cross], 1)
        zz = np.where(valid, pts[..., 2], 1.0)
        u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
        v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
        inf = np.inf
        x0 = np.where(valid, u, inf).min(1)
        x1 = np.where(valid, u, -inf).max(1)
        y0 = np.where(valid, v, inf).min(1)
        y1 = np.where(valid, v, -inf).max(1)
        anyv = valid.any(1)
        x0 = np.clip(np.floor(x0 + 0.5), 0, W).astype(np.int64)
        x1 = np.clip(np.ceil(x1 + 0.5) + 1, 0, W).astype(np.int64)
        y0 = np.clip(np.floor(y0 + 0.5), 0, H).astype(np.int64)
        y1 = np.clip(np.ceil(y1 + 0.5) + 1, 0, H).astype(np.int64)
        x1 = np.where(anyv, x1, 0)
        return x0, y0, x1, y1

    def _intersect(self, k, o, D, inv, a2):
        """Hit distance (camera z) of primitive k for a block of rays D (h, w, 3); inf where missed."""
        s = self.scene
        kind, c, near = s.prim_kind[k], s.prim_center[k], self.near
        oc = o - c
        dx, dy, dz = D[..., 0], D[..., 1], D[..., 2]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            if kind == BOX:
                if self.axis_aligned[k]:
                    h = self.world_half[k]
                    ix, iy, iz = inv[..., 0], inv[..., 1], inv[..., 2]
                    ox, oy, oz = oc
                else:
                    h = s.prim_half[k]
                    cs, sn = self.cos[k], self.sin[k]
                    ldx, ldy = cs * dx + sn * dy, -sn * dx + cs * dy
                    ix, iy, iz = 1.0 / ldx, 1.0 / ldy, inv[..., 2]
                    ox, oy, oz = cs * oc[0] + sn * oc[1], -sn * oc[0] + cs * oc[1], oc[2]
                t1 = (-h[0] - ox) * ix
                t2 = (h[0] - ox) * ix
                tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
                t1 = (-h[1] - oy) * iy
                t2 = (h[1] - oy) * iy
                tmin = np.maximum(tmin, np.minimum(t1, t2))
                tmax = np.minimum(tmax, np.maximum(t1, t2))
                t1 = (-h[2] - oz) * iz
                t2 = (h[2] - oz) * iz
                tmin = np.maximum(tmin, np.minimum(t1, t2))
                tmax = np.minimum(tmax, np.maximum(t1, t2))
                return np.where((tmax >= tmin) & (tmin > near), tmin, np.inf)
            if kind == CYLINDER:
                r, hz = s.prim_half[k, 0], s.prim_half[k, 2]
                ox, oy, oz = oc
                b = 2.0 * (ox * dx + oy * dy)
                cc = ox * ox + oy * oy - r * r
                disc = b * b - 4.0 * a2 * cc
                ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a2)
                zs = oz + ts * dz
                t = np.where((disc >= 0) & (ts > near) & (np.abs(zs) <= hz), ts, np.inf)
                if abs(oz) > hz:  # one cap faces the camera
                    zc = hz if oz > hz else -hz
                    tc = (zc - oz) * inv[..., 2]
                    px, py = ox + tc * dx, oy + tc * dy
                    t = np.minimum(t, np.where((tc > near) & (px * px + py * py <= r * r), tc, np.inf))
                return t
            # ELLIPSOID
            h = s.prim_half[k]
            cs, sn = self.cos[k], self.sin[k]
            ldx, ldy = (cs * dx + sn * dy) / h[0], (-sn * dx + cs * dy) / h[1]
            ldz = dz / h[2]
            ox, oy, oz = (cs * oc[0] + sn * oc[1]) / h[0], (-sn * oc[0] + cs * oc[1]) / h[1], oc[2] / h[2]
            A = ldx * ldx + ldy * ldy + ldz * ldz
            Bq = 2.0 * (ox * ldx + oy * ldy + oz * ldz)
            C = ox * ox + oy * oy + oz * oz - 1.0
            disc = Bq * Bq - 4.0 * A * C
            t = (-Bq - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * A)
            return np.where((disc >= 0) & (t > near), t, np.inf)

    # --------------------------------------------------------------------------------------------------------
    def render(self, pose: np.ndarray, rng: Optional[np.random.Generator] = None, noise: float = 0.012) -> Dict:
        """Render one view.  Returns ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres (0 = no return),
        ``instance`` (H, W) int32 instance id (0 = background) and ``K`` (3, 3)."""
        s = self.scene
        pose = np.asarray(pose, dtype=np.float64)
        R, o = pose[:3, :3], pose[:3, 3]
        D = self.d_cam @ R.T.astype(np.float32)  # world ray directions scaled so that t = camera z
        with np.errstate(divide="ignore"):
            inv = (1.0 / D).astype(np.float32)
        a2 = D[..., 0] * D[..., 0] + D[..., 1] * D[..., 1]
        dz = D[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(dz < 0, -o[2] * inv[..., 2], np.inf)
            t_ceil = np.where(dz > 0, (s.ceiling - o[2]) * inv[..., 2], np.inf)
        zbuf = np.minimum(t_floor, t_ceil).astype(np.float32)
        pid = np.where(t_floor <= t_ceil, FLOOR, CEILING).astype(np.int64)
        pid[~np.isfinite(zbuf)] = NOTHING

        x0, y0, x1, y1 = self._screen_rects(R, o)
        for k in np.flatnonzero((x1 > x0) & (y1 > y0)):
            sl = (slice(y0[k], y1[k]), slice(x0[k], x1[k]))
            t = self._intersect(k, o, D[sl], inv[sl], a2[sl])
            zb = zbuf[sl]
            closer = t < zb
            if closer.any():
                np.copyto(zb, t, where=closer, casting="unsafe")
                np.copyto(pid[sl], k, where=closer)

        hit = pid != NOTHING
        depth = np.where(hit, zbuf, 0.0).astype(np.float32)
        P = o.astype(np.float32)[None, None, :] + depth[..., None] * D
        lin = self._shade(P, pid, D)
        if rng is not None and noise > 0:  # sensor noise, stronger in the dark as on a real camera
            lin = lin + rng.standard_normal(lin.shape, dtype=np.float32) * (noise * (0.3 + np.sqrt(np.maximum(lin, 0))))
        rgb8 = self.lut[np.clip(lin * (4095.0 / 4.0), 0, 4095).astype(np.int64)]
        inst = np.where(pid >= 0, s.prim_instance[np.maximum(pid, 0)], 0).astype(np.int32)
        return {"rgb": rgb8, "depth": depth, "instance": inst, "K": self.K.copy()}

    # --------------------------------------------------------------------------------------------------------
    def _shade(self, P, pid, D):
        s = self.scene
        H, W = pid.shape
        N = H * W
        P = P.reshape(N, 3)
        pid = pid.reshape(N)
        # one gather of a packed per-primitive table; rows n_prims.. are floor, ceiling, nothing
        row = np.where(pid >= 0, pid, self.n_prims - 1 - pid)
        T = self.table[row]
        c, half, cs, sn = T[:, 0:3], T[:, 3:6], T[:, 6], T[:, 7]
        kind, mat = T[:, 8].astype(np.int64), T[:, 9].astype(np.int64)
        rel = P - c
        pl = np.empty_like(rel)
        pl[:, 0] = cs * rel[:, 0] + sn * rel[:, 1]
        pl[:, 1] = cs * rel[:, 1] - sn * rel[:, 0]
        pl[:, 2] = rel[:, 2]
        pn = pl / half
        nl = np.zeros((N, 3), dtype=np.float32)
        nl[pid == FLOOR, 2] = 1.0
        nl[pid == CEILING, 2] = -1.0
        m = np.flatnonzero(kind == BOX)
        if m.size:
            q = pn[m]
            ax = np.abs(q).argmax(1)
            nl[m, ax] = np.sign(q[np.arange(len(ax)), ax])
        m = np.flatnonzero(kind == CYLINDER)
        if m.size:
            q = pn[m]
            rr = np.sqrt(q[:, 0] ** 2 + q[:, 1] ** 2) + 1e-9
            cap = np.abs(q[:, 2]) > rr
            nl[m, 0] = np.where(cap, 0.0, q[:, 0] / rr)
            nl[m, 1] = np.where(cap, 0.0, q[:, 1] / rr)
            nl[m, 2] = np.where(cap, np.sign(q[:, 2]), 0.0)
        m = np.flatnonzero(kind == ELLIPSOID)
        if m.size:
            g = pl[m] / half[m] ** 2
            nl[m] = g / (np.linalg.norm(g, axis=1, keepdims=True) + 1e-12)
        nw = np.empty_like(nl)
        nw[:, 0] = cs * nl[:, 0] - sn * nl[:, 1]
        nw[:, 1] = sn * nl[:, 0] + cs * nl[:, 1]
        nw[:, 2] = nl[:, 2]
        # room of the hit point (a little in front of the surface): lights, wall / floor / ceiling materials
        room = s.room_at(P[:, :2] + 0.06 * nw[:, :2])
        wall = mat == WALL_MATERIAL
        stuff = wall | (pid < 0)
        mat = np.where(wall, s.room_wall_mat[room], mat)
        mat = np.where(pid == FLOOR, s.room_floor_mat[room], mat)
        mat = np.where(pid < FLOOR, s.room_ceil_mat[room], mat)
        # walls and floors are textured in world coordinates so that their pieces line up
        pl[stuff] = P[stuff]
        albedo, emit = self._albedo(mat, pl, pn, nl, stuff)
        # lighting: the room's hemispherical ambient + its point lights with distance falloff
        amb = (s.room_ambient[room] * (0.8 + 0.2 * nw[:, 2])).astype(np.float32)
        light = np.repeat(amb[:, None], 3, 1)
        for l in range(s.light_pos.shape[1]):
            Lv = self.light_pos[room, l] - P
            dist = np.sqrt((Lv * Lv).sum(1)) + 1e-6
            ndl = np.maximum((nw * Lv).sum(1) / dist, 0.0)
            light += self.light_color[room, l] * (ndl / (1.0 + (dist * (1.0 / s.light_falloff)) ** 2))[:, None]
        col = albedo * (light + 1.5 * emit[:, None])
        return col.reshape(H, W, 3)

    def _albedo(self, mat, pl, pn, nl, stuff):
        base, second = self.mat_base[mat], self.mat_second[mat]
        pat, scale, emit = self.mat_pattern[mat], self.mat_scale[mat], self.mat_emit[mat].copy()
        N = len(mat)
        # planar surface coordinates (metres) on the hit face, and normalised ones in [-1, 1]
        axis = np.abs(nl).argmax(1)
        a = np.where(axis == 0, pl[:, 1], pl[:, 0])
        b = np.where(axis == 2, pl[:, 1], pl[:, 2])
        an = np.where(axis == 0, pn[:, 1], pn[:, 0])
        bn = np.where(axis == 2, pn[:, 1], pn[:, 2])
        front = (nl[:, 0] > 0.5) & ~stuff
        mix = np.zeros(N, dtype=np.float32)
        shade = np.ones(N, dtype=np.float32)
        sc = np.maximum(scale, 1e-3)

        def sel(p):
            return np.flatnonzero(pat == p)

        i = sel(Pattern.STRIPES)
        mix[i] = np.sin(2 * np.pi * a[i] / sc[i]) > 0
        i = sel(Pattern.CHECKER)
        mix[i] = ((np.floor(a[i] / sc[i]) + np.floor(b[i] / sc[i]) + np.floor(pl[i, 2] / sc[i] + 1e-3)) % 2)
        i = sel(Pattern.WOOD)
        g = np.sin(2 * np.pi * a[i] / sc[i] + 1.5 * np.sin(b[i] * 2.1) + 0.7 * np.sin(a[i] * 0.7 + b[i] * 5.0))
        mix[i] = ((0.5 + 0.5 * g) ** 3) * 0.7
        i = sel(Pattern.NOISE)
        ia, ib = np.floor(a[i] / sc[i]), np.floor(b[i] / sc[i])
        mix[i] = 0.45 * _hash2(ia, ib) + 0.25 * _hash2(np.floor(a[i] / sc[i] * 3.1), np.floor(b[i] / sc[i] * 3.1))
        i = sel(Pattern.DRAWERS)
        f = front[i]
        n = np.maximum(np.round(sc[i]), 1)
        v = (bn[i] + 1) / 2 * n
        fv = _frac(v)
        groove = (fv < 0.03) | (fv > 0.97) | (np.abs(an[i]) > 0.96)
        knob = (np.abs(fv - 0.55) < 0.08) & (np.abs(an[i]) < 0.05 + 0.02 * (n < 2))
        mix[i] = np.where(f & (groove | knob), 1.0, 0.0)
        i = sel(Pattern.DOORS)
        f = front[i]
        split = np.abs(an[i]) < 0.012
        handle = (np.abs(np.abs(an[i]) - 0.07) < 0.02) & (np.abs(bn[i] - 0.15) < 0.12)
        border = (np.abs(an[i]) > 0.97) | (np.abs(bn[i]) > 0.97)
        mix[i] = np.where(f & (split | handle), 1.0, np.where(f & border, 0.6, 0.0))
        albedo = base * (1 - mix[:, None]) + second * mix[:, None]

        i = sel(Pattern.SCREEN)
        if i.size:
            inside = front[i] & (np.abs(an[i]) < 0.93) & (np.abs(bn[i]) < 0.9)
            seed = sc[i]
            glow = emit[i][:, None] * (0.5 + 0.5 * np.sin(an[i] * (2 + _frac(seed * 0.13) * 5) + seed)[:, None]) * \
                np.array([0.35, 0.55, 0.9])
            albedo[i] = np.where(inside[:, None], second[i] + glow + 0.06 * (bn[i][:, None] + 1), base[i])
            emit[i] = np.where(inside, emit[i] * 0.5, 0.0)
        i = sel(Pattern.PICTURE)
        if i.size:
            inside = front[i] & (np.abs(an[i]) < 0.82) & (np.abs(bn[i]) < 0.82)
            mat_ring = front[i] & ~inside & (np.abs(an[i]) < 0.88) & (np.abs(bn[i]) < 0.88)
            seed = sc[i]
            fa, fb, fc = 2 + 6 * _frac(seed * 0.371), 2 + 6 * _frac(seed * 0.733), 3 + 5 * _frac(seed * 0.917)
            val = np.sin(fa * an[i] + seed) * np.sin(fb * bn[i] + 2 * seed) + 0.6 * np.sin(fc * (an[i] - bn[i]) + seed * 3)
            w = 1 / (1 + np.exp(-3 * val))
            c1, c2 = second[i], np.clip(1.0 - 0.8 * second[i][:, ::-1], 0, 1)
            content = c1 * w[:, None] + c2 * (1 - w[:, None])
            albedo[i] = np.where(inside[:, None], content, np.where(mat_ring[:, None], 0.9, base[i]))
        i = sel(Pattern.FIREPLACE)
        if i.size:
            f = front[i]
            opening = f & (np.abs(an[i]) < 0.55) & (bn[i] < 0.35)
            row = np.floor(b[i] / 0.075)
            mortar = (_frac(b[i] / 0.075) < 0.12) | (_frac(a[i] / 0.22 + 0.5 * (row % 2)) < 0.06)
            brick = np.where(mortar[:, None], np.array([0.72, 0.7, 0.66]), base[i])
            heat = np.clip(1.0 - (bn[i] + 1) / 1.35, 0, 1)
            fire = np.array([0.03, 0.025, 0.02]) + (emit[i] * heat)[:, None] * np.array([1.0, 0.45, 0.1])
            albedo[i] = np.where(opening[:, None], fire, brick)
            emit[i] = np.where(opening, emit[i] * heat, 0.0)
        i = sel(Pattern.FOLDS)
        shade[i] = 0.72 + 0.28 * np.sin(2 * np.pi * a[i] / sc[i])
        i = sel(Pattern.TILES)
        if i.size:
            grout = (_frac(a[i] / sc[i]) < 0.03) | (_frac(b[i] / sc[i]) < 0.03)
            var = 0.08 * _hash2(np.floor(a[i] / sc[i]), np.floor(b[i] / sc[i]))[:, None]
            albedo[i] = np.where(grout[:, None], second[i], base[i] * (1 - var))
        i = sel(Pattern.PLANKS)
        if i.size:
            j = np.floor(b[i] / sc[i])
            off = _hash2(j, 3.0) * 1.3
            seg = np.floor((a[i] + off) / 1.2)
            tone = 0.25 * _hash2(j, seg) + 0.1 * (0.5 + 0.5 * np.sin(a[i] * 9.0 + j))
            gap = _frac(b[i] / sc[i]) < 0.04
            albedo[i] = np.where(gap[:, None], second[i] * 0.6, base[i] * (1 - tone[:, None]) + second[i] * tone[:, None])
        return albedo * shade[:, None], emit
