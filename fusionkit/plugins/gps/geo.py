"""Geodetic, ECEF and local east-north-up coordinates (WGS-84, through pymap3d), and the rotation
between a local odometry frame and ENU (what robot_localization's navsat_transform finds).

No I/O.  Angles in degrees where they are latitude/longitude, radians otherwise; metres throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

F = NDArray[np.float64]

__all__ = ["EnuFrame", "OdomEnuAlignment", "align_odom_to_enu"]


@dataclass(frozen=True)
class EnuFrame:
    """A local tangent frame: x east, y north, z up, origin at the datum (WGS-84 ellipsoid)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float

    def from_geodetic(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> F:
        e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, self.latitude_deg, self.longitude_deg,
                                       self.altitude_m)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    def to_geodetic(self, enu_m: ArrayLike) -> F:
        p = np.asarray(enu_m, dtype=float)
        lat, lon, alt = pymap3d.enu2geodetic(p[..., 0], p[..., 1], p[..., 2], self.latitude_deg,
                                             self.longitude_deg, self.altitude_m)
        return np.stack(np.broadcast_arrays(lat, lon, alt), axis=-1).astype(float)

    def from_ecef(self, ecef_m: ArrayLike) -> F:
        p = np.asarray(ecef_m, dtype=float)
        e, n, u = pymap3d.ecef2enu(p[..., 0], p[..., 1], p[..., 2], self.latitude_deg, self.longitude_deg,
                                   self.altitude_m)
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    def to_ecef(self, enu_m: ArrayLike) -> F:
        p = np.asarray(enu_m, dtype=float)
        x, y, z = pymap3d.enu2ecef(p[..., 0], p[..., 1], p[..., 2], self.latitude_deg, self.longitude_deg,
                                   self.altitude_m)
        return np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)

    @staticmethod
    def at_ecef(ecef_m: ArrayLike) -> EnuFrame:
        """The ENU frame whose datum is this ECEF point."""
        x, y, z = (float(v) for v in np.asarray(ecef_m, dtype=float))
        lat, lon, alt = pymap3d.ecef2geodetic(x, y, z)
        return EnuFrame(float(lat), float(lon), float(alt))


@dataclass(frozen=True)
class OdomEnuAlignment:
    """``T_enu_odom`` (a yaw about z and a translation) and how well it fits."""

    T_enu_odom: F
    yaw_rad: float
    rms_m: float
    n: int


def align_odom_to_enu(p_odom: ArrayLike, p_enu: ArrayLike, *, min_travel_m: float = 10.0) -> OdomEnuAlignment:
    """Least-squares yaw and translation mapping odometry positions onto ENU positions.

    Both frames are taken as gravity aligned (z up), so only the heading between them is unknown:
    with the centred horizontal tracks ``a`` (odometry) and ``b`` (ENU), the yaw is
    ``atan2(sum(a x b), sum(a . b))``.  Raises ValueError until the track spans ``min_travel_m``
    (before that the heading is not observable).
    """
    a = np.asarray(p_odom, dtype=float).reshape(-1, 3)
    b = np.asarray(p_enu, dtype=float).reshape(-1, 3)
    if len(a) != len(b):
        raise ValueError(f"need paired positions, got {len(a)} odometry and {len(b)} ENU")
    if len(a) < 3:
        raise ValueError("need at least 3 paired positions")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a[:, :2] - ca[:2], b[:, :2] - cb[:2]
    span = float(np.max(np.linalg.norm(da, axis=1))) * 2.0
    if span < min_travel_m:
        raise ValueError(f"the track spans {span:.1f} m, less than min_travel_m={min_travel_m} m")
    cross = float(np.sum(da[:, 0] * db[:, 1] - da[:, 1] * db[:, 0]))
    dot = float(np.sum(da[:, 0] * db[:, 0] + da[:, 1] * db[:, 1]))
    yaw = float(np.arctan2(cross, dot))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = cb - R @ ca
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    res = b - (a @ R.T + t)
    return OdomEnuAlignment(T, yaw, float(np.sqrt(np.mean(np.sum(res**2, axis=1)))), len(a))
