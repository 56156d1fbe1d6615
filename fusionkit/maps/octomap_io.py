"""OctoMap files through the real OctoMap library (its ``pyoctomap`` bindings).

* ``.bt``: OctoMap's compact binary format, occupancy only (what ROS ``octomap_server`` writes).
* ``.ot``: the full ``AbstractOcTree`` serialisation, with log-odds values.

The ``.bt`` format stores no sensor-model parameters: a tree read back has the library's defaults
(hit 0.7, miss 0.4, clamping 0.1192 / 0.971, threshold 0.5) unless :func:`apply_params` is called.
Every file is written atomically (the library serialises to bytes, :mod:`fusionkit.io.atomic`
replaces the file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_write_bytes

__all__ = [
    "BT_MAGIC",
    "OT_MAGIC",
    "MapStats",
    "OccupancyParams",
    "apply_params",
    "map_stats",
    "new_octree",
    "occupied_centers",
    "read_octree",
    "write_octree",
]

BT_MAGIC = b"# Octomap OcTree binary file"
OT_MAGIC = b"# Octomap OcTree file"


@dataclass(frozen=True)
class OccupancyParams:
    """OctoMap's sensor model and clamping; the defaults are the library's own."""

    resolution_m: float = 0.1
    prob_hit: float = 0.7
    prob_miss: float = 0.4
    clamping_min: float = 0.1192
    clamping_max: float = 0.971
    occupancy_threshold: float = 0.5


@dataclass(frozen=True)
class MapStats:
    """Counts of one tree, as the library reports them (leaves classified with ``isNodeOccupied``)."""

    resolution_m: float
    num_nodes: int
    num_leaves: int
    occupied_leaves: int
    free_leaves: int
    metric_min_m: tuple[float, float, float]
    metric_max_m: tuple[float, float, float]

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _pyoctomap() -> Any:
    import pyoctomap

    return pyoctomap


def new_octree(params: OccupancyParams | None = None) -> Any:
    """An empty ``pyoctomap.OcTree`` with ``params`` applied."""
    params = params or OccupancyParams()
    tree = _pyoctomap().OcTree(float(params.resolution_m))
    apply_params(tree, params)
    return tree


def apply_params(tree: Any, params: OccupancyParams) -> None:
    """Set OctoMap's hit / miss probabilities, clamping and occupancy threshold on ``tree``."""
    tree.setProbHit(float(params.prob_hit))
    tree.setProbMiss(float(params.prob_miss))
    tree.setClampingThresMin(float(params.clamping_min))
    tree.setClampingThresMax(float(params.clamping_max))
    tree.setOccupancyThres(float(params.occupancy_threshold))


def read_octree(path: str | Path) -> Any:
    """Read a ``.bt`` or ``.ot`` file with OctoMap; a file that is not one raises :class:`InputError`.

    The format is chosen by the file's first line, not its name, so a ``.bt`` that is really an
    ``.ot`` (or the other way round) still loads.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such OctoMap file")
    with path.open("rb") as f:
        head = f.read(64)
    if head.startswith(BT_MAGIC):
        tree = _pyoctomap().OcTree(0.1)
        if not tree.readBinary(str(path)):
            raise InputError(f"{path}: OctoMap could not read this binary tree (truncated or corrupt .bt data)")
        return tree
    if head.startswith(OT_MAGIC):
        tree = _pyoctomap().OcTree(0.1).read(str(path))
        if tree is None:
            raise InputError(f"{path}: OctoMap could not read this .ot tree (not an OcTree, or corrupt)")
        return tree
    first = head.split(b"\n", 1)[0][:40]
    raise InputError(f"{path}: not an OctoMap file: expected a first line {BT_MAGIC.decode()!r} (.bt) or "
                     f"{OT_MAGIC.decode()!r} (.ot), found {first!r}")


def write_octree(tree: Any, path: str | Path) -> Path:
    """Write ``tree`` as ``.bt`` (binary, occupancy only) or ``.ot`` (full), chosen by the suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bt":
        data = tree.writeBinary()
    elif suffix == ".ot":
        data = tree.write()
    else:
        raise InputError(f"{path}: unknown OctoMap suffix {path.suffix!r}; expected '.bt' or '.ot'")
    if not isinstance(data, bytes) or not data:
        raise InputError(f"{path}: OctoMap failed to serialise the tree")
    atomic_write_bytes(path, data)
    return path


def map_stats(tree: Any) -> MapStats:
    """Nodes, leaves and occupied / free leaves of ``tree`` (one pass of OctoMap's leaf iterator)."""
    occupied = 0
    leaves = 0
    for leaf in tree.begin_leafs():
        leaves += 1
        if tree.isNodeOccupied(leaf):
            occupied += 1
    if leaves:
        lo = tuple(float(v) for v in tree.getMetricMin())
        hi = tuple(float(v) for v in tree.getMetricMax())
    else:
        lo = hi = (0.0, 0.0, 0.0)
    return MapStats(
        resolution_m=float(tree.getResolution()),
        num_nodes=int(tree.size()),
        num_leaves=int(tree.getNumLeafNodes()),
        occupied_leaves=occupied,
        free_leaves=leaves - occupied,
        metric_min_m=lo,  # type: ignore[arg-type]
        metric_max_m=hi,  # type: ignore[arg-type]
    )


def occupied_centers(tree: Any) -> np.ndarray:
    """Centres (N, 3) of the occupied leaves, in metres (coarse leaves give one centre each)."""
    pts = [leaf.getCoordinate() for leaf in tree.begin_leafs() if tree.isNodeOccupied(leaf)]
    return np.asarray(pts, dtype=float).reshape(-1, 3)
