"""An OctoMap's leaves as numpy arrays, read once (one pass of the library's leaf iterator).

OctoMap addresses a voxel by a key per axis: ``key = floor(coord / resolution) + 2**15`` at the
finest depth (16).  A node at depth ``d`` covers the finest keys sharing ``key >> (16 - d)``; that
is how :mod:`fusionkit.hud.lod` forms coarser levels without asking the library again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["KEY_OFFSET", "TREE_DEPTH", "LeafArrays", "extract_leaves"]

TREE_DEPTH = 16
KEY_OFFSET = 1 << 15


@dataclass(frozen=True)
class LeafArrays:
    """Every leaf of a tree: centre (N, 3) in metres, depth (N,), log-odds (N,), and the tree's facts."""

    centers_m: NDArray[np.float64]
    depth: NDArray[np.int8]
    log_odds: NDArray[np.float32]
    resolution_m: float
    occupancy_threshold_log: float

    @property
    def occupied(self) -> NDArray[np.bool_]:
        """Occupied as OctoMap decides it: log-odds at or above the threshold."""
        return self.log_odds >= self.occupancy_threshold_log

    @property
    def size_m(self) -> NDArray[np.float64]:
        """Edge length of every leaf, metres."""
        return self.resolution_m * np.exp2(TREE_DEPTH - self.depth.astype(np.float64))

    def keys(self) -> NDArray[np.int64]:
        """Finest-depth keys (N, 3) of a point inside every leaf (its centre)."""
        return np.floor(self.centers_m / self.resolution_m).astype(np.int64) + KEY_OFFSET

    def __len__(self) -> int:
        return int(self.depth.shape[0])


def extract_leaves(tree: Any) -> LeafArrays:
    """Read centre, depth and log-odds of every leaf of a ``pyoctomap.OcTree``."""
    n = int(tree.getNumLeafNodes())
    centers = np.empty((n, 3), dtype=np.float64)
    depth = np.empty(n, dtype=np.int8)
    log_odds = np.empty(n, dtype=np.float32)
    i = 0
    for leaf in tree.begin_leafs():
        if i == n:  # the iterator and the count disagree only for a corrupt tree; keep what is counted
            break
        centers[i] = leaf.getCoordinate()
        depth[i] = leaf.getDepth()
        log_odds[i] = leaf.current_node.getLogOdds()
        i += 1
    return LeafArrays(centers[:i], depth[:i], log_odds[:i], float(tree.getResolution()),
                      float(tree.getOccupancyThresLog()))
