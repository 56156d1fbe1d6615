"""Strapdown dead reckoning: attitude, gravity compensation, double integration, ZUPT.

State: ``R_world_imu``, velocity and position in the world (z up).  For each sample with
specific force ``f`` and rate ``w`` after bias removal:

    R_k+1 = R_k exp((w_k + w_k+1)/2 dt)                (gyro, midpoint)
    a_k   = R_k f_k + g                                (gravity compensation, g = (0, 0, -9.81))
    v_k+1 = v_k + (a_k + a_k+1)/2 dt                   (trapezoid)
    p_k+1 = p_k + (v_k + v_k+1)/2 dt
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import exp_so3

F = NDArray[np.float64]


class StrapdownState:
    """Position, velocity, attitude and a diagonal position/velocity variance."""

    def __init__(self, R: F, gravity: float) -> None:
        self.R = R
        self.v = np.zeros(3)
        self.p = np.zeros(3)
        self.g = np.array([0.0, 0.0, -gravity])
        self.var_p = 0.0
        self.var_v = 0.0
        self.var_th = 0.0
        self._a_prev: F | None = None
        self._w_prev: F | None = None

    def step(self, w: F, f: F, dt: float, accel_var: float, gyro_var: float) -> None:
        w_mid = w if self._w_prev is None else 0.5 * (w + self._w_prev)
        a_prev = self._a_prev if self._a_prev is not None else self.R @ f + self.g
        self.R = self.R @ exp_so3(w_mid * dt)
        a = self.R @ f + self.g
        v_new = self.v + 0.5 * (a_prev + a) * dt
        self.p = self.p + 0.5 * (self.v + v_new) * dt
        self.v = v_new
        self._a_prev, self._w_prev = a, w
        self.var_p += self.var_v * dt * dt
        self.var_v += accel_var * dt + (9.81**2) * self.var_th * dt * dt
        self.var_th += gyro_var * dt


def tilt_from_gravity(f_mean: F) -> F:
    """``R_world_imu`` with zero yaw whose z axis matches the measured up direction."""
    up = f_mean / np.linalg.norm(f_mean)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up, z)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3) if up[2] > 0 else np.diag([1.0, -1.0, -1.0])
    angle = np.arctan2(s, float(up @ z))
    return exp_so3(axis / s * angle)


class StillnessDetector:
    """Still when the accel-norm spread and the mean rate over a window are both small."""

    def __init__(self, window: int, accel_std: float, gyro_mean: float) -> None:
        self.acc: deque[float] = deque(maxlen=window)
        self.gyr: deque[float] = deque(maxlen=window)
        self.accel_std = accel_std
        self.gyro_mean = gyro_mean

    def update(self, w: F, f: F) -> bool:
        self.acc.append(float(np.linalg.norm(f)))
        self.gyr.append(float(np.linalg.norm(w)))
        if len(self.acc) < (self.acc.maxlen or 0):
            return False
        return float(np.std(self.acc)) < self.accel_std and float(np.mean(self.gyr)) < self.gyro_mean
