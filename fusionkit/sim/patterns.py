"""The motion patterns of the 2016 helmet study (its Table 5), on a cart or worn while walking.

Every pattern starts with ``still_s`` of standing exactly still, then ramps up smoothly (quintic
smoothstep, so velocity and acceleration are continuous).  The body is the helmet IMU frame
(REP-103: x forward, y left, z up) in the z-up world; a pattern is sampled at ``knot_hz`` and
becomes a :class:`~fusionkit.sim.motion.Motion` (quintic position spline, rotation spline), whose
exact derivatives are the ideal IMU.

Patterns (:data:`PATTERNS`):

* ``static``: standing (walking: slight postural sway) or a parked cart.
* ``linear``: back and forth along x over 4 m (a walker turns round at each end, a cart does not).
* ``rotation``: a short translation (1 m), then turning in place at about 1 rad/s.
* ``square_cw`` / ``square_ccw``: a square of ``square_side_m`` (4.2 m) with rounded corners.
* ``circle_in`` / ``circle_out``: a circle of ``circle_diameter_m`` (4.2 m), facing its centre or away.
* ``erratic``: random smooth wandering with quick yaw, pitch and roll.
* ``head_turns``: a slow walk with bursts of head turns peaking above 10 rad/s.
* ``jumping``: standing and jumping (ballistic flight: the accelerometer reads about zero).
* ``trail``: walking a straight trail (out 40 m and back; for the trail scenario).

Modes (:data:`MODES`): ``walk`` adds gait bob, sway and step impacts at ``step_hz`` (1.8 Hz) while
moving and a slow look-around; ``cart`` adds jolts from the floor (rolling over joints).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.errors import ConfigError
from fusionkit.sim.motion import GRAVITY_M_S2, Motion

__all__ = ["MODES", "PATTERNS", "PatternParams", "make_motion"]

F64 = NDArray[np.float64]

PATTERNS: tuple[str, ...] = ("static", "linear", "rotation", "square_cw", "square_ccw", "circle_in",
                             "circle_out", "erratic", "head_turns", "jumping", "trail")
MODES: tuple[str, ...] = ("walk", "cart")
Mode = Literal["walk", "cart"]


@dataclass(frozen=True)
class PatternParams:
    """Sizes and speeds of the patterns (metres, seconds, radians)."""

    square_side_m: float = 4.2
    circle_diameter_m: float = 4.2
    linear_half_m: float = 2.0
    walk_speed_m_s: float = 1.0
    cart_speed_m_s: float = 0.7
    turn_rate_rad_s: float = 1.0
    head_turn_peak_rad_s: float = 12.0
    jump_height_m: float = 0.25
    step_hz: float = 1.8
    bob_m: float = 0.025
    ramp_s: float = 2.0
    walk_height_m: float = 1.75
    cart_height_m: float = 1.1
    trail_length_m: float = 40.0


def _smoothstep(x: F64) -> F64:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


def _cumtrapz(y: F64, t: F64) -> F64:
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


class _Turtle:
    """A planar path of straight lines and arcs, sampled every ``ds`` metres with its heading."""

    def __init__(self, x: float, y: float, heading: float, ds: float = 0.005) -> None:
        self.pts = [(x, y, heading)]
        self.ds = ds

    def line(self, length: float) -> _Turtle:
        x, y, h = self.pts[-1]
        n = max(1, int(np.ceil(length / self.ds)))
        for k in range(1, n + 1):
            s = length * k / n
            self.pts.append((x + s * np.cos(h), y + s * np.sin(h), h))
        return self

    def arc(self, radius: float, angle: float) -> _Turtle:
        x, y, h = self.pts[-1]
        sign = np.sign(angle)
        cx, cy = x - sign * radius * np.sin(h), y + sign * radius * np.cos(h)
        n = max(1, int(np.ceil(abs(angle) * radius / self.ds)))
        for k in range(1, n + 1):
            hk = h + angle * k / n
            self.pts.append((cx + sign * radius * np.sin(hk), cy - sign * radius * np.cos(hk), hk))
        return self

    def arrays(self) -> tuple[F64, F64, F64, F64]:
        a = np.array(self.pts)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(a[:, 0]), np.diff(a[:, 1])))])
        return s, a[:, 0], a[:, 1], a[:, 2]


def _follow(build: Callable[[], _Turtle], s: F64) -> tuple[F64, F64, F64]:
    """Position and heading at arc lengths ``s``, repeating the (closed) path as often as needed."""
    ps, px, py, ph = build().arrays()
    length = ps[-1]
    lap = np.floor(s / length)
    sm = s - lap * length
    turn = ph[-1] - ph[0]
    return (np.interp(sm, ps, px), np.interp(sm, ps, py), np.interp(sm, ps, ph) + lap * turn)


def _square(side: float, ccw: bool, rc: float = 0.3) -> _Turtle:
    sgn = 1.0 if ccw else -1.0
    tr = _Turtle(0.0, -side / 2, 0.0 if ccw else np.pi)
    tr.line(side / 2 - rc)
    for k in range(4):
        tr.arc(rc, sgn * np.pi / 2)
        tr.line(side - 2 * rc if k < 3 else side / 2 - rc)
    return tr


def _bump(t: F64, centres: F64, sigma: float) -> F64:
    """Sum of unit Gaussian bumps at ``centres`` (only near ones are evaluated)."""
    out = np.zeros_like(t)
    for c in centres:
        lo, hi = np.searchsorted(t, [c - 5 * sigma, c + 5 * sigma])
        out[lo:hi] += np.exp(-0.5 * ((t[lo:hi] - c) / sigma) ** 2)
    return out


def _head_turn_profile(tau: F64) -> F64:
    """One quick look left and back on ``tau`` in [0, 1]: zero with two zero derivatives at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return np.sin(2 * np.pi * tau) * np.sin(np.pi * tau) ** 2


def _jump_profile(tau: F64, height: float) -> F64:
    """Height change over one jump cycle (s since the cycle start): crouch, push, flight, land, rise."""
    g = GRAVITY_M_S2
    v0 = np.sqrt(2 * g * height)
    tf = 2 * v0 / g
    crouch, tc, tp, tl, tr = 0.12, 0.35, 0.22, 0.18, 0.45
    z = np.zeros_like(tau)
    # crouch
    m = tau < tc
    z[m] = -crouch * _smoothstep(tau[m] / tc)
    # push off: cubic Hermite from (-crouch, 0) to (0, v0)
    t1 = tc
    m = (tau >= t1) & (tau < t1 + tp)
    s = (tau[m] - t1) / tp
    h00, h01, h11 = 2 * s**3 - 3 * s**2 + 1, -2 * s**3 + 3 * s**2, s**3 - s**2
    z[m] = -crouch * h00 + 0.0 * h01 + v0 * tp * h11
    # flight: ballistic
    t2 = t1 + tp
    m = (tau >= t2) & (tau < t2 + tf)
    q = tau[m] - t2
    z[m] = v0 * q - 0.5 * g * q**2
    # landing: Hermite from (0, -v0) to (-crouch, 0)
    t3 = t2 + tf
    m = (tau >= t3) & (tau < t3 + tl)
    s = (tau[m] - t3) / tl
    h00, h10, h01 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2
    z[m] = -v0 * tl * h10 - crouch * h01
    # rise back to standing
    t4 = t3 + tl
    m = (tau >= t4) & (tau < t4 + tr)
    z[m] = -crouch * (1 - _smoothstep((tau[m] - t4) / tr))
    return z


@dataclass
class _Clock:
    """The sampling of one pattern: knot times, time since the motion started, its smooth ramp."""

    t: F64
    u: F64
    ramp: F64
    seconds: float
    still_s: float
    speed_m_s: float
    walk: bool
    P: PatternParams
    rng: np.random.Generator


@dataclass
class _Track:
    """Body position, ZYX Euler angles and arc length ``s`` walked, at the knot times."""

    x: F64
    y: F64
    z: F64
    yaw: F64
    pitch: F64
    roll: F64
    s: F64

    @staticmethod
    def still(c: _Clock) -> _Track:
        zero = np.zeros_like(c.t)
        return _Track(zero.copy(), zero.copy(), zero.copy(), zero.copy(), zero.copy(), zero.copy(),
                      c.speed_m_s * _cumtrapz(c.ramp, c.t))


def _base_static(c: _Clock) -> _Track:
    return _Track.still(c)


def _base_linear(c: _Clock) -> _Track:
    tr = _Track.still(c)
    A = c.P.linear_half_m
    if c.walk:  # a walker turns round at each end
        def build() -> _Turtle:
            return _Turtle(-A, 0.0, 0.0).line(2 * A).arc(0.3, np.pi).line(2 * A).arc(0.3, np.pi)
        tr.x, tr.y, tr.yaw = _follow(build, tr.s)
    else:       # a cart is pushed and pulled
        tr.x = -A * np.cos(tr.s / A)
    return tr


def _base_rotation(c: _Clock) -> _Track:
    tr = _Track.still(c)
    tr.x = -0.5 + 1.0 * _smoothstep(c.u / 2.5)
    tr.yaw = c.P.turn_rate_rad_s * _cumtrapz(_smoothstep((c.u - 3.0) / c.P.ramp_s), c.t)
    tr.s = tr.x - tr.x[0]
    return tr


def _base_square(ccw: bool) -> Callable[[_Clock], _Track]:
    def base(c: _Clock) -> _Track:
        tr = _Track.still(c)
        tr.x, tr.y, tr.yaw = _follow(lambda: _square(c.P.square_side_m, ccw), tr.s)
        return tr
    return base


def _circle(c: _Clock) -> _Turtle:
    R = c.P.circle_diameter_m / 2
    return _Turtle(0.0, -R, 0.0).arc(R, 2 * np.pi)


def _base_circle(facing_in: bool) -> Callable[[_Clock], _Track]:
    def base(c: _Clock) -> _Track:
        tr = _Track.still(c)
        tr.x, tr.y, tr.yaw = _follow(lambda: _circle(c), tr.s)
        tr.yaw = tr.yaw + (np.pi / 2 if facing_in else -np.pi / 2)
        return tr
    return base


def _base_erratic(c: _Clock) -> _Track:
    def wander(amp: float, fmin: float, fmax: float, n: int = 3) -> F64:
        f = c.rng.uniform(fmin, fmax, n)
        ph = c.rng.uniform(0, 2 * np.pi, n)
        a = c.rng.uniform(0.5, 1.0, n)
        a = amp * a / a.sum()
        return c.ramp * sum(ai * (np.sin(2 * np.pi * fi * c.u + pi) - np.sin(pi))
                            for ai, fi, pi in zip(a, f, ph, strict=True))
    tr = _Track.still(c)
    tr.x, tr.y = wander(1.5, 0.05, 0.25), wander(1.5, 0.05, 0.25)
    tr.yaw, tr.pitch, tr.roll = wander(1.6, 0.15, 0.7), wander(0.35, 0.2, 0.9), wander(0.25, 0.2, 0.9)
    tr.s = _cumtrapz(np.hypot(np.gradient(tr.x, c.t), np.gradient(tr.y, c.t)), c.t)
    return tr


def _base_head_turns(c: _Clock) -> _Track:
    tr = _Track.still(c)
    tr.s = 0.4 * _cumtrapz(c.ramp, c.t)  # a slow walk round the circle
    tr.x, tr.y, tr.yaw = _follow(lambda: _circle(c), tr.s)
    period, dur = 2.5, 0.55
    prof = _head_turn_profile(np.linspace(0, 1, 2001))
    amp = c.P.head_turn_peak_rad_s / np.max(np.abs(np.gradient(prof, dur / 2000)))
    for k in range(int(c.seconds / period) + 1):
        t0 = c.still_s + c.P.ramp_s + k * period
        tr.yaw = tr.yaw + amp * (1 if k % 2 == 0 else -1) * _head_turn_profile((c.t - t0) / dur)
    return tr


def _base_jumping(c: _Clock) -> _Track:
    tr = _Track.still(c)
    tr.s = np.zeros_like(c.t)
    period = 2.2
    for k in range(int(c.seconds / period) + 1):
        t0 = c.still_s + 0.5 + k * period
        m = (c.t >= t0) & (c.t < t0 + period)
        tr.z[m] += _jump_profile(c.t[m] - t0, c.P.jump_height_m)
    return tr


def _base_trail(c: _Clock) -> _Track:
    tr = _Track.still(c)
    L = c.P.trail_length_m
    tr.x, tr.y, tr.yaw = _follow(lambda: _Turtle(0.0, -1.0, 0.0).line(L).arc(1.0, np.pi).line(L).arc(1.0, np.pi),
                                 tr.s)
    return tr


_BASES: dict[str, Callable[[_Clock], _Track]] = {
    "static": _base_static, "linear": _base_linear, "rotation": _base_rotation,
    "square_cw": _base_square(False), "square_ccw": _base_square(True),
    "circle_in": _base_circle(True), "circle_out": _base_circle(False), "erratic": _base_erratic,
    "head_turns": _base_head_turns, "jumping": _base_jumping, "trail": _base_trail,
}


def _add_gait(tr: _Track, c: _Clock, pattern: str, moving: F64, ph: F64) -> None:
    """Walking: bob and heel strikes at the step rate, sway at half of it, nodding, looking around."""
    t, u, fs = c.t, c.u, c.P.step_hz
    tr.z += moving * c.P.bob_m * np.sin(2 * np.pi * fs * t + ph[0])
    strikes = (np.arange(0, c.seconds * fs + 2) - ph[0] / (2 * np.pi) - 0.25) / fs  # at the bob's low points
    tr.z -= moving * 0.003 * _bump(t, strikes[strikes > c.still_s], 0.03)
    lat = moving * 0.02 * np.sin(np.pi * fs * t + ph[1])
    tr.x += -np.sin(tr.yaw) * lat
    tr.y += np.cos(tr.yaw) * lat
    tr.pitch += moving * 0.03 * np.sin(2 * np.pi * fs * t + ph[2])
    tr.roll += moving * 0.02 * np.sin(np.pi * fs * t + ph[3])
    look = _smoothstep(u / c.P.ramp_s)
    if pattern not in ("rotation", "head_turns", "jumping", "erratic"):
        tr.yaw += look * 0.2 * np.sin(2 * np.pi * 0.17 * u + ph[4]) - look * 0.2 * np.sin(ph[4])
    if pattern in ("static", "jumping"):  # standing: postural sway
        tr.x += look * 0.006 * np.sin(2 * np.pi * 0.3 * u)
        tr.y += look * 0.004 * np.sin(2 * np.pi * 0.21 * u + 1.0)


def _add_jolts(tr: _Track, c: _Clock, moving: F64) -> None:
    """A cart: millimetre bumps (floor joints) at random times while it rolls."""
    n_jolts = c.rng.poisson(0.8 * c.seconds)
    when = np.sort(c.rng.uniform(min(c.still_s, c.seconds), c.seconds, n_jolts))
    sizes = c.rng.uniform(-1, 1, n_jolts)
    jolt = np.zeros_like(c.t)
    for centre, a in zip(when, sizes, strict=True):
        jolt += a * _bump(c.t, np.array([centre]), 0.025)
    tr.z += moving * 0.0015 * jolt
    tr.roll += moving * 0.004 * jolt
    tr.pitch += moving * 0.002 * np.roll(jolt, 3)


def make_motion(pattern: str, mode: Mode = "walk", *, seconds: float = 30.0, still_s: float = 3.0,
                seed: int = 0, params: PatternParams | None = None, knot_hz: float = 100.0,
                ground: Callable[[F64, F64], NDArray[np.floating]] | None = None) -> Motion:
    """The helmet motion of ``pattern`` in ``mode`` (see the module docstring).

    ``ground(x, y)`` is the floor height (uneven outdoors); the body rides ``walk_height_m`` or
    ``cart_height_m`` above it.
    """
    if pattern not in PATTERNS:
        raise ConfigError(f"pattern: unknown motion pattern {pattern!r}; expected one of {', '.join(PATTERNS)}")
    if mode not in MODES:
        raise ConfigError(f"mode: unknown mode {mode!r}; expected one of {', '.join(MODES)}")
    if seconds <= 0 or still_s < 0:
        raise ConfigError(f"seconds must be > 0 and still_s >= 0, got {seconds!r} and {still_s!r}")
    P = params or PatternParams()
    # knots a little past the end (blur and interpolation look ahead), at least 10 for the quintic spline
    t = np.arange(0.0, max(seconds + 2.0 / knot_hz, 10.0 / knot_hz), 1.0 / knot_hz)
    u = np.maximum(t - still_s, 0.0)  # time since the start of the motion
    walk = mode == "walk"
    c = _Clock(t, u, _smoothstep(u / P.ramp_s), seconds, still_s,
               P.walk_speed_m_s if walk else P.cart_speed_m_s, walk, P, np.random.default_rng(seed))
    tr = _BASES[pattern](c)
    # what the mode adds, scaled by how fast the base moves
    moving = (np.clip(np.gradient(tr.s, t) / max(c.speed_m_s, 1e-6), 0.0, 1.0)
              if pattern not in ("static", "jumping") else np.zeros_like(t))
    ph = c.rng.uniform(0, 2 * np.pi, 6)
    if walk:
        _add_gait(tr, c, pattern, moving, ph)
    else:
        _add_jolts(tr, c, moving)
    height = P.walk_height_m if walk else P.cart_height_m
    tr.z += height + (ground(tr.x, tr.y) if ground is not None else 0.0)
    rot = Rotation.from_euler("ZYX", np.stack([tr.yaw, tr.pitch, tr.roll], axis=1))
    return Motion.from_knots(t, np.stack([tr.x, tr.y, tr.z], axis=1), rot)
