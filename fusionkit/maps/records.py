"""The record a map builder takes besides laser scans: a 3D point cloud, with the sensor origin when the
points are the ends of rays (a depth image, a 3D LIDAR sweep, a tracker's map points seen from a
camera centre).  Registered as the stream type ``points`` by the ``octomap_export`` plugin."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.types import Record

__all__ = ["PointCloud"]


@dataclass(frozen=True, slots=True)
class PointCloud(Record):
    """Points (N, 3) in metres in ``frame_id``; ``origin_m`` (3,) in the same frame is where the rays
    start (free space along each), or None for points seen from nowhere in particular (hits only)."""

    points_m: NDArray[np.float64]
    origin_m: NDArray[np.float64] | None = None
    frame_id: str = "world"

    type_name: ClassVar[str] = "points"
