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
    """Every leaf of a tree: centre (N, 3) in metres, depth (N,), occupied (N,) as OctoMap decides it
    (``isNodeOccupied``), and optionally the log-odds (N,)."""

    centers_m: NDArray[np.float64]
    depth: NDArray[np.int8]
    occupied: NDArray[np.bool_]
    resolution_m: float
    log_odds: NDArray[np.float32] | None = None

    @property
    def size_m(self) -> NDArray[np.float64]:
        """Edge length of every leaf, metres."""
        return self.resolution_m * np.exp2(TREE_DEPTH - self.depth.astype(np.float64))

    def keys(self) -> NDArray[np.int64]:
        """Finest-depth keys (N, 3) of a point inside every leaf (its centre)."""
        return np.floor(self.centers_m / self.resolution_m).astype(np.int64) + KEY_OFFSET

    def __len__(self) -> int:
        return int(self.depth.shape[0])


def extract_leaves(tree: Any, *, with_log_odds: bool = False) -> LeafArrays:
    """Read centre, depth and occupancy of every leaf of a ``pyoctomap.OcTree``.

    ``with_log_odds`` also reads each leaf's log-odds value (about three times slower through the
    bindings, so the HUD does without it).
    """
    n = int(tree.getNumLeafNodes())
    centers = np.empty((n, 3), dtype=np.float64)
    depth = np.empty(n, dtype=np.int8)
    occupied = np.empty(n, dtype=bool)
    log_odds = np.empty(n, dtype=np.float32) if with_log_odds else None
    is_occupied = tree.isNodeOccupied
    i = 0
    for leaf in tree.begin_leafs():
        if i == n:  # the iterator and the count disagree only for a corrupt tree; keep what is counted
            break
        centers[i] = leaf.getCoordinate()
        depth[i] = leaf.getDepth()
        occupied[i] = is_occupied(leaf)
        if log_odds is not None:
            log_odds[i] = leaf.current_node.getLogOdds()
        i += 1
    return LeafArrays(centers[:i], depth[:i], occupied[:i], float(tree.getResolution()),
                      None if log_odds is None else log_odds[:i])
