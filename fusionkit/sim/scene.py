"""Scenes the simulated rig moves through, and exact ray casting into them.

Both scenes answer one question for a bundle of rays from a common origin (a camera centre or a
LIDAR): how far along each ray is the first surface, which surface it is, and what grey level its
texture has there.  The world is z-up (``world`` frame of :mod:`fusionkit.core.frames`).

* :class:`RoomScene`: the inside of an axis-aligned box (walls, floor, ceiling) plus furniture-like
  boxes, intersected analytically per axis (slab method).  The default :func:`room_scene` is the
  8 x 8 x 3 m motion-capture room, centred on the origin with the floor at ``z = 0``.
* :class:`TrailScene`: uneven ground ``z = h(x, y)`` (a smooth height field, solved per ray by a
  few Newton steps), vertical tree trunks (ray-cylinder quadrics) along a trail, and open sky.

Textures are functions of the surface coordinates (see :mod:`fusionkit.sim.texture`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fusionkit.sim.texture import TextureAtlas, texture_atlas

__all__ = ["Box", "Hit", "Marker", "RoomScene", "TrailScene", "Tree", "room_scene", "trail_scene"]

F32 = NDArray[np.float32]
SKY = -1  # surface id of rays that hit nothing


@dataclass(frozen=True)
class Hit:
    """Where each ray ends: distance ``t_m`` along the (unit) ray, surface id, surface coordinates."""

    t_m: F32
    surface: NDArray[np.int32]
    u_m: F32
    v_m: F32
    cos_incidence: F32


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``lo..hi`` (metres, world frame)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass(frozen=True)
class Marker:
    """A checkerboard drawn on a surface: ``squares`` (cols, rows) of ``square_m``, lower-left ``origin_uv``."""

    surface: int
    origin_uv_m: tuple[float, float]
    squares: tuple[int, int] = (6, 5)
    square_m: float = 0.08

    def inner_corners_uv(self) -> NDArray[np.float64]:
        """Surface coordinates of the inner corners, row by row."""
        cols, rows = self.squares
        iu, iv = np.meshgrid(np.arange(1, cols), np.arange(1, rows))
        return np.stack([self.origin_uv_m[0] + iu.ravel() * self.square_m,
                         self.origin_uv_m[1] + iv.ravel() * self.square_m], axis=1)


def _face_axes(axis: int) -> tuple[int, int]:
    """The two world axes that are a face's surface coordinates (u, v)."""
    return {0: (1, 2), 1: (0, 2), 2: (0, 1)}[axis]


@dataclass
class RoomScene:
    """The inside of ``room`` plus solid ``furniture`` boxes.

    Surface ids: ``6 * k + 2 * axis + side`` where ``k = 0`` is the room and ``k >= 1`` furniture
    box ``k - 1``; ``side`` 0 is the face at ``lo``, 1 at ``hi``.  The surface coordinates of a face
    normal to ``axis`` are the other two world coordinates in increasing axis order.
    """

    room: Box
    furniture: list[Box]
    seed: int = 0
    markers: list[Marker] = field(default_factory=list)
    atlas: TextureAtlas = field(init=False)

    def __post_init__(self) -> None:
        self.atlas = texture_atlas(self.seed)
        rng = np.random.default_rng(self.seed + 7)
        n = 6 * (1 + len(self.furniture))
        self.offset_u = rng.uniform(0, 8.0, n).astype(np.float32)
        self.offset_v = rng.uniform(0, 8.0, n).astype(np.float32)
        self.gain = rng.uniform(0.75, 1.1, n).astype(np.float32)
        self.gain[4] = 0.7  # floor a little darker, ceiling a little brighter
        self.gain[5] = 1.05
        self.axis = np.array([(s % 6) // 2 for s in range(n)], np.int32)
        self.boxes = [self.room, *self.furniture]

    def surface_point(self, surface: int, uv_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """World point of surface coordinates ``uv_m`` (N, 2) on ``surface``."""
        k, rem = divmod(surface, 6)
        axis, side = divmod(rem, 2)
        box = self.boxes[k]
        a, b = _face_axes(axis)
        out = np.zeros((len(uv_m), 3))
        out[:, axis] = (box.hi if side else box.lo)[axis]
        out[:, a] = uv_m[:, 0]
        out[:, b] = uv_m[:, 1]
        return out

    def intersect(self, origin: NDArray[np.float64], D: F32, max_range_m: float | None = None) -> Hit:
        """First surface along unit rays ``D`` (N, 3) from ``origin`` (3,) (a closed room: always one)."""
        o = [np.float32(x) for x in origin]
        # (np.where is slow on random masks: selections below are min/max and mask arithmetic)
        tiny = np.float32(1e-12)
        Dc = []
        for a in range(3):
            d = np.array(D[:, a], dtype=np.float32)  # contiguous copy
            small = np.abs(d) < tiny
            if small.any():  # parallel to a plane: a huge but finite inverse, the hit is "far away"
                d[small] = tiny
            Dc.append(d)
        inv = [np.float32(1.0) / Dc[a] for a in range(3)]
        lo, hi = self.room.lo, self.room.hi
        # inside the room: each axis is left through one of its two planes (the positive distance)
        ts = [np.maximum((lo[a] - o[a]) * inv[a], (hi[a] - o[a]) * inv[a]) for a in range(3)]
        t = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
        is1 = t == ts[1]
        is2 = (t == ts[2]) & ~is1
        is0 = ~(is1 | is2)
        side = (is0 & (Dc[0] > 0)) | (is1 & (Dc[1] > 0)) | (is2 & (Dc[2] > 0))
        surface = 2 * (is1.astype(np.int32) + 2 * is2.astype(np.int32)) + side
        # the cone that holds every ray: a box whose bounding sphere lies outside it is skipped, and
        # only the rays inside the sphere's own cone are tested against the box (exact, no misses)
        mean = np.array([float(Dc[a].mean()) for a in range(3)])
        axis_d = mean / max(float(np.linalg.norm(mean)), 1e-12)
        cos_bundle = float((Dc[0] * np.float32(axis_d[0]) + Dc[1] * np.float32(axis_d[1])
                            + Dc[2] * np.float32(axis_d[2])).min())
        half_bundle = float(np.arccos(np.clip(cos_bundle, -1.0, 1.0)))
        origin_v = np.asarray(origin, float)
        for k, box in enumerate(self.furniture, start=1):
            centre = 0.5 * (np.asarray(box.lo) + np.asarray(box.hi))
            radius = 0.5 * float(np.linalg.norm(np.asarray(box.hi) - np.asarray(box.lo))) * 1.001
            rel = centre - origin_v
            dist = float(np.linalg.norm(rel))
            if dist > radius:
                half_box = float(np.arcsin(radius / dist))
                to_box = float(np.arccos(np.clip(rel @ axis_d / dist, -1.0, 1.0)))
                if to_box > half_bundle + half_box:
                    continue  # the box is out of view
                c = (rel / dist).astype(np.float32)
                near = Dc[0] * c[0] + Dc[1] * c[1] + Dc[2] * c[2] >= np.float32(np.cos(half_box))
                cand = np.flatnonzero(near)
                Dk = [Dc[a][cand] for a in range(3)]
                invk = [inv[a][cand] for a in range(3)]
            else:
                cand = np.arange(len(t))
                Dk, invk = Dc, inv
            if not len(cand):
                continue
            t1 = [(box.lo[a] - o[a]) * invk[a] for a in range(3)]
            t2 = [(box.hi[a] - o[a]) * invk[a] for a in range(3)]
            tmin = [np.minimum(t1[a], t2[a]) for a in range(3)]
            tnear = np.maximum(np.maximum(tmin[0], tmin[1]), tmin[2])
            tfar = np.minimum(np.minimum(np.maximum(t1[0], t2[0]), np.maximum(t1[1], t2[1])),
                              np.maximum(t1[2], t2[2]))
            hit = (tnear <= tfar) & (tnear > 0) & (tnear < t[cand])
            sel = np.flatnonzero(hit)
            if not len(sel):
                continue
            idx = cand[sel]
            tn = tnear[sel]
            ax = np.where(tn == tmin[0][sel], 0, np.where(tn == tmin[1][sel], 1, 2))
            d_ax = np.choose(ax, [Dk[0][sel], Dk[1][sel], Dk[2][sel]])
            entering_hi = (d_ax < 0).astype(np.int32)  # moving towards -axis enters through the hi face
            t[idx] = tn
            surface[idx] = 6 * k + 2 * ax + entering_hi
        axis = self.axis[surface]
        m0 = (axis == 0).astype(np.float32)
        m1 = (axis == 1).astype(np.float32)
        m2 = (axis == 2).astype(np.float32)
        px, py, pz = (o[a] + t * Dc[a] for a in range(3))
        u = px + m0 * (py - px)
        v = pz + m2 * (py - pz)
        cos = np.abs(Dc[0] * m0 + Dc[1] * m1 + Dc[2] * m2)
        return Hit(t, surface.astype(np.int32), u, v, cos)

    def shade(self, hit: Hit, footprint_m: F32) -> F32:
        """Grey level (0..255, before exposure) of each hit."""
        s = hit.surface
        g = self.atlas.sample(hit.u_m + self.offset_u[s], hit.v_m + self.offset_v[s], footprint_m)
        g *= self.gain[s]
        for m in self.markers:
            g = _draw_marker(g, hit, m)
        return g


def _draw_marker(g: F32, hit: Hit, m: Marker) -> F32:
    cols, rows = m.squares
    du = (hit.u_m - np.float32(m.origin_uv_m[0])) / np.float32(m.square_m)
    dv = (hit.v_m - np.float32(m.origin_uv_m[1])) / np.float32(m.square_m)
    inside = (hit.surface == m.surface) & (du >= -0.5) & (du < cols + 0.5) & (dv >= -0.5) & (dv < rows + 0.5)
    if not inside.any():
        return g
    idx = np.nonzero(inside)[0]
    u, v = du[idx], dv[idx]
    board = (u >= 0) & (u < cols) & (v >= 0) & (v < rows)
    black = (np.floor(u).astype(np.int64) + np.floor(v).astype(np.int64)) % 2 == 0
    val = np.where(board, np.where(black, 20.0, 235.0), 235.0).astype(np.float32)  # white margin
    out = g.copy()
    out[idx] = val
    return out


def room_scene(seed: int = 0, *, size_m: tuple[float, float, float] = (8.0, 8.0, 3.0),
               furniture: bool = True, markers: list[Marker] | None = None) -> RoomScene:
    """The motion-capture room: ``size_m`` centred on the origin, floor at z = 0, boxes by the walls.

    The furniture stands outside the central 5.6 m square, so every motion pattern (circle of
    4.2 m diameter, square of 4.2 m side) stays clear of it while it still gives parallax.
    """
    sx, sy, sz = size_m
    room = Box((-sx / 2, -sy / 2, 0.0), (sx / 2, sy / 2, sz))
    boxes: list[Box] = []
    if furniture:
        hx, hy = sx / 2, sy / 2
        boxes = [
            Box((hx - 0.9, hy - 1.6, 0.0), (hx - 0.1, hy - 0.2, 0.9)),       # cabinet in a corner
            Box((-hx + 0.1, -1.0, 0.0), (-hx + 0.7, 1.2, 0.75)),              # long table by a wall
            Box((-1.2, -hy + 0.1, 0.0), (0.3, -hy + 0.6, 1.8)),               # shelf
            Box((hx - 0.7, -hy + 0.3, 0.0), (hx - 0.2, -hy + 0.8, 0.5)),      # crate
            Box((0.8, hy - 0.8, 0.0), (1.6, hy - 0.1, 1.2)),                  # desk
        ]
    return RoomScene(room, boxes, seed, list(markers or []))


# ----------------------------------------------------------------------------------------- trail


@dataclass(frozen=True)
class Tree:
    """A vertical trunk of ``radius_m`` at ``(x_m, y_m)``."""

    x_m: float
    y_m: float
    radius_m: float


@dataclass
class TrailScene:
    """A forest trail: uneven ground ``z = h(x, y)``, textured trunks, open sky.

    Surface ids: 0 ground (coordinates x, y), ``1 + i`` trunk ``i`` (coordinates: arc length
    around the trunk, height), :data:`SKY` for rays that hit nothing within ``max_range_m``.
    """

    trees: list[Tree]
    seed: int = 0
    bump_m: float = 0.12
    max_range_m: float = 60.0
    trunk_height_m: float = 12.0

    def __post_init__(self) -> None:
        self.atlas = texture_atlas(self.seed + 100)
        self.bark = texture_atlas(self.seed + 200, elongation=3.0)
        rng = np.random.default_rng(self.seed + 11)
        self._k = rng.uniform(0.15, 0.6, (4, 2))
        self._ph = rng.uniform(0, 2 * np.pi, 4)
        self._amp = self.bump_m * np.array([0.5, 0.25, 0.15, 0.1])
        self.tree_xy = np.array([[t.x_m, t.y_m] for t in self.trees], np.float64).reshape(-1, 2)
        self.tree_r = np.array([t.radius_m for t in self.trees], np.float64)

    def height(self, x: NDArray[np.floating], y: NDArray[np.floating]) -> NDArray[np.floating]:
        """Ground height at (x, y), metres."""
        h = np.zeros_like(x)
        for (kx, ky), ph, a in zip(self._k, self._ph, self._amp, strict=True):
            h = h + a * np.sin(kx * x + ky * y + ph)
        return h

    def height_grad(self, x: NDArray[np.floating], y: NDArray[np.floating]) -> tuple[NDArray[np.floating], ...]:
        """Height and its gradient (dh/dx, dh/dy) at (x, y)."""
        h = np.zeros_like(x)
        gx = np.zeros_like(x)
        gy = np.zeros_like(x)
        dt = x.dtype.type  # keep float32 rays in float32 (numpy float64 scalars would promote them)
        for (kx, ky), ph, a in zip(self._k, self._ph, self._amp, strict=True):
            arg = dt(kx) * x + dt(ky) * y + dt(ph)
            h += dt(a) * np.sin(arg)
            c = dt(a) * np.cos(arg)
            gx += dt(kx) * c
            gy += dt(ky) * c
        return h, gx, gy

    def intersect(self, origin: NDArray[np.float64], D: F32, max_range_m: float | None = None) -> Hit:
        """First surface along unit rays ``D`` from ``origin``; nothing (sky) beyond ``max_range_m``."""
        reach = self.max_range_m if max_range_m is None else min(max_range_m, self.max_range_m)
        o = np.asarray(origin, np.float64)
        Dd = D.astype(np.float64)
        n = len(D)
        t = np.full(n, np.inf)
        surface = np.full(n, SKY, np.int32)
        # ground: f(t) = o_z + t d_z - h(o_xy + t d_xy) = 0, Newton from the flat-plane hit
        # (float32: millimetres at 60 m; rays whose flat-ground hit is far beyond reach are sky)
        h0 = float(self.height(np.array([o[0]]), np.array([o[1]]))[0])
        dz_max = -(o[2] - h0 + 2 * float(np.sum(self._amp))) / (1.5 * reach)
        idx = np.flatnonzero(Dd[:, 2] < min(-1e-3, dz_max))
        if len(idx):
            d = D[idx].astype(np.float32)
            o32 = o.astype(np.float32)
            tg = np.float32(h0 - o[2]) / d[:, 2]
            for _ in range(3):
                x = o32[0] + tg * d[:, 0]
                y = o32[1] + tg * d[:, 1]
                h, gx, gy = self.height_grad(x, y)
                f = o32[2] + tg * d[:, 2] - h
                df = d[:, 2] - gx * d[:, 0] - gy * d[:, 1]
                tg = tg - f / np.minimum(df, np.float32(-1e-3))
            ok = (tg > 0) & (tg < reach)
            t[idx[ok]] = tg[ok]
            surface[idx[ok]] = 0
        # trunks: |o_xy + t d_xy - c|^2 = r^2
        dxy = Dd[:, :2]
        a = np.einsum("ij,ij->i", dxy, dxy)
        rel_all = o[:2] - self.tree_xy
        dist_all = np.hypot(rel_all[:, 0], rel_all[:, 1])
        near = np.flatnonzero((dist_all > self.tree_r) & (dist_all <= reach + self.tree_r))
        if n * len(near) <= 2_000_000:  # few rays (a LIDAR scan): every ray against every trunk at once
            self._trunks_dense(o, Dd, a, near, t, surface)
            near = near[:0]
        # many rays (an image): sorted by azimuth, the rays that can meet a trunk are one or two slices
        az = np.arctan2(dxy[:, 1], dxy[:, 0])
        order = np.argsort(az, kind="stable")
        az_sorted = az[order]
        for i in near:
            c, r = self.tree_xy[i], float(self.tree_r[i])
            rel = o[:2] - c
            dist = float(dist_all[i])
            half = np.arcsin(min(1.0, r / dist)) + 1e-3
            caz = float(np.arctan2(-rel[1], -rel[0]))
            parts = []
            for lo_az, hi_az in _azimuth_ranges(caz - half, caz + half):
                i0, i1 = np.searchsorted(az_sorted, [lo_az, hi_az])
                parts.append(order[i0:i1])
            cand = np.concatenate(parts)
            if not len(cand):
                continue
            dd = dxy[cand]
            b = dd @ rel
            disc = b * b - a[cand] * (rel @ rel - r * r)
            ok = disc >= 0
            tc = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.maximum(a[cand], 1e-12)
            z = o[2] + tc * Dd[cand, 2]
            ok &= (tc > 0) & (tc < t[cand]) & (z < self.trunk_height_m) & (z > -1.0)
            sel = cand[ok]
            t[sel] = tc[ok]
            surface[sel] = 1 + i
        tt = np.where(np.isfinite(t), t, 0.0)
        p = o + tt[:, None] * Dd
        u = np.where(surface == 0, p[:, 0], 0.0)
        v = np.where(surface == 0, p[:, 1], p[:, 2])
        cos = np.where(surface == 0, np.abs(Dd[:, 2]), 1.0)
        trunk = surface > 0
        if trunk.any():
            k = surface[trunk] - 1
            rel = p[trunk, :2] - self.tree_xy[k]
            ang = np.arctan2(rel[:, 1], rel[:, 0])
            u[trunk] = ang * self.tree_r[k] + 3.1 * k
            nrm = rel / self.tree_r[k, None]
            cos[trunk] = np.abs(np.einsum("ij,ij->i", nrm, Dd[trunk, :2]))
        return Hit(t.astype(np.float32), surface, u.astype(np.float32), v.astype(np.float32),
                   cos.astype(np.float32))

    def _trunks_dense(self, o: NDArray[np.float64], Dd: NDArray[np.float64], a: NDArray[np.float64],
                      near: NDArray[np.intp], t: NDArray[np.float64], surface: NDArray[np.int32]) -> None:
        """Nearest trunk hit of every ray against every trunk in ``near`` (updates ``t``, ``surface``)."""
        if not len(near):
            return
        rel = o[:2] - self.tree_xy[near]                                  # (T, 2)
        b = Dd[:, :2] @ rel.T                                             # (N, T)
        cc = np.sum(rel * rel, axis=1) - self.tree_r[near] ** 2           # (T,)
        disc = b * b - a[:, None] * cc[None, :]
        ok = disc >= 0
        tc = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.maximum(a, 1e-12)[:, None]
        z = o[2] + tc * Dd[:, 2:3]
        ok &= (tc > 0) & (z < self.trunk_height_m) & (z > -1.0)
        tc = np.where(ok, tc, np.inf)
        j = np.argmin(tc, axis=1)
        best = tc[np.arange(len(tc)), j]
        closer = best < t
        t[closer] = best[closer]
        surface[closer] = 1 + near[j[closer]]

    def shade(self, hit: Hit, footprint_m: F32) -> F32:
        s = hit.surface
        g = np.empty(len(s), np.float32)
        ground = s == 0
        trunk = s > 0
        sky = s == SKY
        if ground.any():
            g[ground] = 0.8 * self.atlas.sample(hit.u_m[ground], hit.v_m[ground], footprint_m[ground])
        if trunk.any():
            g[trunk] = 0.6 * self.bark.sample(hit.u_m[trunk], hit.v_m[trunk], footprint_m[trunk])
        if sky.any():
            g[sky] = 235.0
        return g


def _azimuth_ranges(lo: float, hi: float) -> list[tuple[float, float]]:
    """``[lo, hi]`` as ranges within ``[-pi, pi]`` (split where it wraps)."""
    if lo < -np.pi:
        return [(lo + 2 * np.pi, np.pi), (-np.pi, hi)]
    if hi > np.pi:
        return [(lo, np.pi), (-np.pi, hi - 2 * np.pi)]
    return [(lo, hi)]


def trail_scene(seed: int = 0, *, length_m: float = 60.0, spacing_m: float = 2.0,
                trail_half_width_m: float = 1.5) -> TrailScene:
    """A straight trail along +x through woods: trunks on both sides, none on the trail itself."""
    rng = np.random.default_rng(seed + 5)
    trees: list[Tree] = []
    x = -10.0
    while x < length_m + 10.0:
        for side in (-1, 1):
            y = side * (trail_half_width_m + 0.5 + rng.exponential(4.0))
            trees.append(Tree(float(x + rng.uniform(-1, 1)), float(y), float(rng.uniform(0.12, 0.35))))
        x += spacing_m * rng.uniform(0.6, 1.4)
    return TrailScene(trees, seed)
