"""Point clouds as ``.ply`` and ``.pcd`` through open3d, written atomically."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fusionkit.errors import InputError

__all__ = ["POINT_CLOUD_SUFFIXES", "read_point_cloud", "write_point_cloud"]

POINT_CLOUD_SUFFIXES = (".ply", ".pcd")


def _suffix(path: Path) -> str:
    s = path.suffix.lower()
    if s not in POINT_CLOUD_SUFFIXES:
        raise InputError(f"{path}: unknown point cloud suffix {path.suffix!r}; expected '.ply' or '.pcd'")
    return s


def write_point_cloud(path: str | Path, points_m: ArrayLike, colors: ArrayLike | None = None,
                      *, binary: bool = True) -> Path:
    """Write points (N, 3) in metres (and optional RGB colours in [0, 1]) with open3d."""
    import open3d as o3d

    path = Path(path)
    suffix = _suffix(path)
    P = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64).reshape(-1, 3))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        if not o3d.io.write_point_cloud(Path(tmp), pcd, write_ascii=not binary):
            raise InputError(f"{path}: open3d could not write the point cloud")
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    return path


def read_point_cloud(path: str | Path) -> np.ndarray:
    """Points (N, 3) of a ``.ply`` / ``.pcd`` file; a missing or unreadable file raises InputError."""
    import open3d as o3d

    path = Path(path)
    _suffix(path)
    if not path.is_file():
        raise InputError(f"{path}: no such point cloud file")
    pcd = o3d.io.read_point_cloud(path)
    pts = np.asarray(pcd.points)
    if len(pts) == 0 and path.stat().st_size > 0:
        with path.open("rb") as f:
            head = f.read(16)
        if not (head.startswith(b"ply") or head.startswith(b"#") or head.startswith(b"VERSION")):
            raise InputError(f"{path}: not a {path.suffix} point cloud (open3d read no points; starts {head!r})")
    return pts
