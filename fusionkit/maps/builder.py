"""Build an occupancy OcTree with OctoMap from range data: free space along each ray, a hit at its end.

Sources of rays: LIDAR scans and depth images (sensor origin known), and a visual tracker's map
points (each seen from a camera centre).  Points without an origin (``insert_points``) only mark
occupied voxels.  OctoMap's own ``insertPointCloud`` does the ray casting and the log-odds updates
with the configured hit / miss probabilities and clamping.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fusionkit.core.types import LaserScan
from fusionkit.maps.octomap_io import OccupancyParams, new_octree

__all__ = ["OctoMapBuilder", "scan_points"]


def scan_points(scan: LaserScan, *, max_range_m: float | None = None) -> np.ndarray:
    """Ray endpoints (N, 3) of a planar scan, in the scan's own frame.

    Beams with a return in ``[range_min, range_max)`` end at the return.  When ``max_range_m`` is
    given, a beam with no return (range_max or beyond, or inf) is kept with its end past
    ``max_range_m``: OctoMap then clears free space up to ``max_range_m`` and marks no hit.  Other
    beams (NaN, below range_min, or no return without ``max_range_m``) are dropped.
    """
    r = np.asarray(scan.ranges_m, dtype=float)
    a = scan.angles_rad()
    hit = np.isfinite(r) & (r >= scan.range_min_m) & (r < scan.range_max_m)
    if max_range_m is not None:
        miss = ~np.isnan(r) & (r >= scan.range_max_m)
        r = np.where(miss, 2.0 * max_range_m + 1.0, r)
        keep = hit | miss
    else:
        keep = hit
    r, a = r[keep], a[keep]
    return np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)


class OctoMapBuilder:
    """An OcTree being filled; :meth:`tree` returns it with inner nodes up to date."""

    def __init__(self, params: OccupancyParams | None = None, *, max_range_m: float | None = None) -> None:
        self.params = params or OccupancyParams()
        self.max_range_m = max_range_m
        self._tree = new_octree(self.params)
        self._dirty = False
        self.rays_inserted = 0
        self.points_inserted = 0
        self.points_rejected = 0

    def _finite(self, points: ArrayLike) -> np.ndarray:
        P = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        ok = np.isfinite(P).all(axis=1)
        self.points_rejected += int((~ok).sum())
        return P[ok] if not ok.all() else P

    def insert_rays(self, endpoints_world: ArrayLike, origin_world: ArrayLike) -> int:
        """Cast a ray from ``origin_world`` to every endpoint: free space along it, a hit at its end."""
        P = self._finite(endpoints_world)
        o = np.asarray(origin_world, dtype=np.float64).reshape(3)
        if not len(P) or not np.isfinite(o).all():
            return 0
        rng = -1.0 if self.max_range_m is None else float(self.max_range_m)
        self._tree.insertPointCloud(P, o, max_range=rng, lazy_eval=True)
        self._dirty = True
        self.rays_inserted += len(P)
        return len(P)

    def insert_points(self, points_world: ArrayLike) -> int:
        """Occupied-only updates (points seen from an unknown place, e.g. imported clouds)."""
        P = self._finite(points_world)
        if len(P):
            self._tree.updateNodes(P, True, True)
            self._dirty = True
            self.points_inserted += len(P)
        return len(P)

    def tree(self) -> Any:
        """The ``pyoctomap.OcTree``, with inner-node occupancy updated."""
        if self._dirty:
            self._tree.updateInnerOccupancy()
            self._dirty = False
        return self._tree
