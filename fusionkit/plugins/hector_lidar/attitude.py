"""Attitude compensation: scans projected into the horizontal plane with the IMU's roll and pitch.

A scanner on a walking head or on a slope is not level: its beams sweep a tilted plane, and matching
their raw (x, y) against a level map bends the map.  Each beam end point is rotated by the body's tilt
``R_tilt = R_world_body`` with its yaw removed, the horizontal part is kept, and a point that drops
below the ground (``z < -(sensor_height - ground_margin)``) is discarded: that beam hit the floor
(likewise, optionally, one above ``max_height`` that hit a ceiling).

``TiltFilter`` estimates roll and pitch from raw gyro + accelerometer samples when the IMU gives no
attitude of its own (a Mahony-style complementary filter on the gravity direction).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

__all__ = ["TiltFilter", "level_points", "tilt_only"]

FloatArray = NDArray[np.float64]


def tilt_only(R_world_body: FloatArray) -> FloatArray:
    """``R_world_body`` with its yaw removed: ``Rz(-yaw) @ R`` where yaw is of the body's x axis."""
    yaw = np.arctan2(R_world_body[1, 0], R_world_body[0, 0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R_world_body


def level_points(pts_body: FloatArray, R_tilt: FloatArray | None, sensor_height_m: float,
                 ground_margin_m: float, max_height_m: float | None = None) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Project body-frame points (N, 3) into the level plane; return ``(xy (M, 2), kept mask (N,))``.

    Points below ``-(sensor_height_m - ground_margin_m)`` (the ground) and, if given, above
    ``max_height_m`` (a ceiling), both relative to the scanner, are dropped.
    """
    if R_tilt is None:
        return pts_body[:, :2].copy(), np.ones(len(pts_body), bool)
    p = pts_body @ R_tilt.T
    keep = p[:, 2] > -(sensor_height_m - ground_margin_m)
    if max_height_m is not None:
        keep &= p[:, 2] < max_height_m
    return p[keep, :2], keep


class TiltFilter:
    """Roll and pitch from gyro and accelerometer: integrate the gyro, pull towards measured gravity."""

    def __init__(self, gain: float = 0.02, accel_tolerance_m_s2: float = 1.5, gravity_m_s2: float = 9.81) -> None:
        self.gain = gain
        self.tol = accel_tolerance_m_s2
        self.g = gravity_m_s2
        self.R: FloatArray | None = None  # R_world_imu, yaw arbitrary
        self.t_ns: int | None = None

    def update(self, t_ns: int, gyro_rad_s: FloatArray, accel_m_s2: FloatArray) -> None:
        f = np.asarray(accel_m_s2, dtype=np.float64)
        norm = float(np.linalg.norm(f))
        if self.R is None:
            if norm < 1e-6:
                return
            z = f / norm  # specific force points up at rest: the world z axis seen in the IMU frame
            self.R = Rotation.align_vectors([[0.0, 0.0, 1.0]], [z])[0].as_matrix()
            self.t_ns = t_ns
            return
        dt = (t_ns - (self.t_ns or t_ns)) / 1e9
        self.t_ns = t_ns
        if dt <= 0 or dt > 1.0:
            return
        w = np.asarray(gyro_rad_s, dtype=np.float64).copy()
        if abs(norm - self.g) < self.tol:
            up_meas = f / norm
            up_pred = self.R.T @ np.array([0.0, 0.0, 1.0])
            w += (self.gain / dt) * np.cross(up_meas, up_pred)  # turns up_pred towards up_meas
        self.R = self.R @ Rotation.from_rotvec(w * dt).as_matrix()
