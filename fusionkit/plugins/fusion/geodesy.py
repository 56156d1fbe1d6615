"""WGS-84 latitude/longitude/altitude to a local east-north-up frame (through ECEF)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]

_A = 6378137.0  # WGS-84 semi-major axis, m
_E2 = 6.69437999014e-3  # first eccentricity squared


def ecef_from_lla(lat_deg: float, lon_deg: float, alt_m: float) -> F:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    return np.array([(n + alt_m) * np.cos(lat) * np.cos(lon),
                     (n + alt_m) * np.cos(lat) * np.sin(lon),
                     (n * (1.0 - _E2) + alt_m) * np.sin(lat)])


class EnuOrigin:
    """A local tangent plane at ``(lat_deg, lon_deg, alt_m)``: ``enu(lat, lon, alt)`` in metres."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        lat, lon = np.radians(lat_deg), np.radians(lon_deg)
        self.origin = ecef_from_lla(lat_deg, lon_deg, alt_m)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        self.R_enu_ecef = np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> F:
        return np.asarray(self.R_enu_ecef @ (ecef_from_lla(lat_deg, lon_deg, alt_m) - self.origin))
