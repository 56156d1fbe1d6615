"""The map's anchor on the earth: an ENU datum written beside the map file.

When GPS gave a fix, ``<map>.datum.json`` records where the map's frame sits on the WGS-84 ellipsoid:
the latitude, longitude and ellipsoidal altitude of its origin and the heading of its x axis
(degrees clockwise from north; 90 means x points east, as in an ENU frame).  Maps of several people
and robots with datums can then be put in one frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_write_text

__all__ = ["DATUM_SUFFIX", "EnuDatum", "datum_path", "read_datum", "write_datum"]

DATUM_SUFFIX = ".datum.json"
_FORMAT = "fusionkit-enu-datum/1"


@dataclass(frozen=True)
class EnuDatum:
    """Origin and orientation of a map frame: WGS-84 degrees, metres, heading of x (deg from north)."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    heading_deg: float = 90.0
    frame: str = "world"

    def __post_init__(self) -> None:
        if not (-90.0 <= self.latitude_deg <= 90.0 and -180.0 <= self.longitude_deg <= 180.0):
            raise InputError(f"datum: latitude/longitude out of range: {self.latitude_deg!r}, {self.longitude_deg!r}")
        for v in (self.altitude_m, self.heading_deg):
            if not math.isfinite(v):
                raise InputError(f"datum: expected finite altitude and heading, got {v!r}")

    def R_enu_map(self) -> np.ndarray:
        """Rotation taking map coordinates into the datum's east-north-up axes (z stays up)."""
        yaw = math.radians(90.0 - self.heading_deg)  # angle of the map's x axis from east, counter-clockwise
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def datum_path(map_path: str | Path) -> Path:
    """``map.bt`` -> ``map.bt.datum.json``."""
    p = Path(map_path)
    return p.with_name(p.name + DATUM_SUFFIX)


def write_datum(map_path: str | Path, datum: EnuDatum) -> Path:
    path = datum_path(map_path)
    atomic_write_text(path, json.dumps({"format": _FORMAT, **asdict(datum)}, indent=2) + "\n")
    return path


def read_datum(map_path: str | Path) -> EnuDatum | None:
    """The datum beside ``map_path``, or None when there is none."""
    path = datum_path(map_path)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a datum file ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise InputError(f"{path}: expected a JSON object with format {_FORMAT!r}")
    try:
        return EnuDatum(float(data["latitude_deg"]), float(data["longitude_deg"]), float(data["altitude_m"]),
                        float(data.get("heading_deg", 90.0)), str(data.get("frame", "world")))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: missing or bad datum field ({exc})") from None
