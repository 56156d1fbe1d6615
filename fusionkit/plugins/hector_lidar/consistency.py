"""A truth-free check of a 2D trajectory: does the map agree with itself where the run came back?

A scan's end point says "there is something here"; every beam says "there is nothing between me and
my end point".  When a trajectory is globally wrong (a wrong loop closure, a wrong step that was never
closed back, drift along a corridor), the scans of one visit put walls where another visit saw free
space.  :func:`map_conflict` measures exactly that, and only between visits far apart along the path,
so how finely each visit is aligned on its own does not count (a scan-to-map matcher is always locally
consistent with its own map; that says nothing about the whole run):

* the path is cut into blocks of ``block_m`` metres driven;
* for each block, the cells its beams passed (free) and the cells its end points hit, on a ``res_m``
  lattice, each block voting once per cell;
* an end point of block ``b`` *conflicts* when, among the blocks more than one block away from ``b``,
  more passed its cell than hit a cell within ``tolerance_m`` of it (the tolerance forgives small
  misalignment and grazing beams; what is left is a wall standing in other visits' free space; a
  vote, so that a ghost wall seen by several blocks of one wrongly placed visit still conflicts);
* the result is the fraction of conflicting end points among those the other blocks observed.

Lower is better.  It is used to choose, without any reference, between two trajectories of the same
scans (the streamed Hector poses and the loop-closed graph): the one whose map conflicts less.

Limits, measured on the CARMEN logs: it leans towards a scan-to-map matcher's own poses (Hector aligns
every scan to one global map, which is what the check rewards).  On MIT CSAIL even the reference
poses score worse than Hector's (0.0345 against 0.0329), so a graph with half Hector's error there
(0.144 m against 0.274 m ATE) is not recognised and the streamed poses are kept; on the first 200
Intel scans likewise (graph 0.251 m, streamed 0.803 m).  Where it chose, it never chose a trajectory
worse than the other: its misses keep the streamed poses.  The
idea of scoring a map by its own free-space contradictions is old (e.g. the "free space violations"
of scan-matching verification, and map-quality measures in the SLAM evaluation literature); the code
is ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.hector_lidar.grid import ray_cells
from fusionkit.plugins.hector_lidar.matcher import transform_points

__all__ = ["MapConflict", "map_conflict"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class MapConflict:
    """The result of :func:`map_conflict`."""

    fraction: float  # conflicting end points / end points the other blocks observed (0..1)
    conflicting: int
    observed: int
    blocks: int


def map_conflict(poses: FloatArray, points: list[FloatArray], sensor_xy: FloatArray | None = None,
                 res_m: float = 0.1, block_m: float = 10.0, tolerance_m: float = 0.2) -> MapConflict:
    """How much the scans at ``poses`` (N, 3: x, y, yaw) contradict each other across visits.

    :param points: per pose, the scan's end points in the body frame (M_i, 2), metres.
    :param sensor_xy: the scanner's position in the body frame (rays start there), metres.
    :param res_m: cell size of the lattice, metres.
    :param block_m: path length per block, metres; end points are only checked against blocks that are
        not the same or a neighbouring one.
    :param tolerance_m: an end point within this of a cell the other blocks hit does not conflict, metres.
    """
    P = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(P) != len(points):
        raise ValueError(f"{len(P)} poses but {len(points)} scans")
    if len(P) < 2:
        return MapConflict(0.0, 0, 0, len(P))
    sensor = np.zeros(2) if sensor_xy is None else np.asarray(sensor_xy, dtype=np.float64)[:2]
    ends = [transform_points(xi, np.asarray(p, dtype=np.float64)) for xi, p in zip(P, points, strict=True)]
    origins = np.array([transform_points(xi, sensor[None, :])[0] for xi in P])
    every = np.vstack([*ends, origins])
    lo = every.min(axis=0) - 1.0
    nx = int(np.ceil((every[:, 0].max() + 1.0 - lo[0]) / res_m)) + 1
    ny = int(np.ceil((every[:, 1].max() + 1.0 - lo[1]) / res_m)) + 1
    driven = np.r_[0.0, np.cumsum(np.hypot(*np.diff(P[:, :2], axis=0).T))]
    block = (driven // block_m).astype(np.intp)
    nb = int(block.max()) + 1
    passed: list[IntArray] = []
    hit: list[IntArray] = []
    end_cells: list[IntArray] = []
    for b in range(nb):
        free_b, hit_b = [], []
        for i in np.flatnonzero(block == b):
            if len(ends[i]) == 0:
                continue
            f, h = ray_cells((origins[i] - lo) / res_m, (ends[i] - lo) / res_m, nx)
            free_b.append(f)
            hit_b.append(h)
        h_all = np.concatenate(hit_b) if hit_b else np.zeros(0, np.intp)
        hits = np.unique(h_all)
        frees = np.setdiff1d(np.unique(np.concatenate(free_b)), hits) if free_b else np.zeros(0, np.intp)
        passed.append(frees)
        hit.append(hits)
        end_cells.append(h_all)
    tol = round(tolerance_m / res_m)
    r = np.arange(-tol, tol + 1)
    offsets = (r[:, None] * nx + r[None, :]).reshape(-1)  # a (2 tol + 1)^2 neighbourhood
    size = nx * ny
    near_hit = [np.unique(np.clip(h[:, None] + offsets[None, :], 0, size - 1)) for h in hit]
    free_votes = np.zeros(size, np.int32)
    hit_votes = np.zeros(size, np.int32)
    for b in range(nb):
        free_votes[passed[b]] += 1
        hit_votes[near_hit[b]] += 1
    conflicting = observed = 0
    for b in range(nb):
        cells = end_cells[b]
        if len(cells) == 0:
            continue
        free_far = free_votes[cells]
        hit_far = hit_votes[cells]
        for b2 in range(max(0, b - 1), min(nb, b + 2)):  # the block itself and its neighbours do not vote
            free_far = free_far - np.isin(cells, passed[b2])
            hit_far = hit_far - np.isin(cells, near_hit[b2])
        observed += int(np.count_nonzero((free_far + hit_far) > 0))
        conflicting += int(np.count_nonzero(free_far > hit_far))
    return MapConflict(conflicting / max(observed, 1), conflicting, observed, nb)
