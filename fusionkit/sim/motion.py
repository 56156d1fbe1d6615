"""Smooth rigid-body motion with exact derivatives, and the ideal IMU that measures it.

A :class:`Motion` is a quintic spline through body positions in the world and a rotation spline
through orientations ``R_world_body``.  Velocity, acceleration and body angular rate are the
splines' exact derivatives, so integrating the ideal IMU reproduces the truth.  The world is z-up
with gravity ``(0, 0, -9.81)``; the accelerometer reads specific force ``R^T (a - g)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial.transform import Rotation, RotationSpline

__all__ = ["GRAVITY_M_S2", "Motion", "helmet_walk"]

GRAVITY_M_S2 = 9.81
_G = np.array([0.0, 0.0, -GRAVITY_M_S2])


@dataclass(frozen=True)
class Motion:
    """Body motion on ``[t0_s, t1_s]`` with exact derivatives (times in seconds)."""

    pos: BSpline
    rot: RotationSpline
    t0_s: float
    t1_s: float

    @staticmethod
    def from_knots(t_s: ArrayLike, p_world_body: ArrayLike, R_world_body: Rotation) -> Motion:
        t = np.asarray(t_s, dtype=float)
        return Motion(make_interp_spline(t, np.asarray(p_world_body, dtype=float), k=5),
                      RotationSpline(t, R_world_body), float(t[0]), float(t[-1]))

    def position(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.pos(t_s))

    def velocity(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.pos(t_s, 1))

    def acceleration(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(self.pos(t_s, 2))

    def rotation(self, t_s: ArrayLike) -> Rotation:
        return self.rot(t_s)

    def gyro(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Angular rate of the body in the body frame, rad/s."""
        return np.asarray(self.rot(t_s, 1))

    def specific_force(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """What an ideal accelerometer in the body frame reads, m/s^2."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        f_world = self.acceleration(t) - _G
        return np.asarray(self.rotation(t).inv().apply(f_world))


def _smoothstep(x: NDArray[np.float64]) -> NDArray[np.float64]:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


def helmet_walk(seconds: float = 30.0, *, still_s: float = 3.0, radius_m: float = 2.1,
                speed_m_s: float = 1.0, step_hz: float = 1.8, bob_m: float = 0.02,
                head_yaw_rad: float = 0.25, seed: int = 0, knot_hz: float = 20.0) -> Motion:
    """A person with a helmet standing still, then walking circles of ``radius_m`` at ``speed_m_s``.

    The head bobs at the step frequency and looks around (slow yaw sway).  Random phases come from
    ``seed`` so different seeds give different but equally smooth walks.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds + 1e-9, 1.0 / knot_hz)
    ramp_s = 2.0
    # arc length: zero while standing, then a smooth speed ramp
    x = (t - still_s) / ramp_s
    speed = speed_m_s * _smoothstep(x)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    theta = arc / radius_m
    walking = _smoothstep(x)
    ph = rng.uniform(0, 2 * np.pi, 3)
    p = np.stack([radius_m * np.sin(theta), radius_m * (1 - np.cos(theta)),
                  1.7 + walking * bob_m * np.sin(2 * np.pi * step_hz * t + ph[0])], axis=1)
    yaw = theta + walking * head_yaw_rad * np.sin(2 * np.pi * 0.2 * t + ph[1])
    pitch = walking * 0.03 * np.sin(2 * np.pi * step_hz * t + ph[2])
    roll = walking * 0.02 * np.sin(np.pi * step_hz * t + ph[2])
    R = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1))
    return Motion.from_knots(t, p, R)
