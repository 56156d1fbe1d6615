"""Occupancy-grid export: a ROS map_server pair (PGM + YAML) and a PNG preview, written atomically.

map_server reads a grey image (``negate: 0``) as occupancy ``p = (255 - v) / 255``: a cell is occupied
above ``occupied_thresh``, free below ``free_thresh``, unknown between.  We write trinary images:
occupied 0, free 254, unknown 205, as ``map_saver`` does.  The image's first row is the map's top
(largest y); ``origin`` is the world pose of the lower-left pixel.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from fusionkit.io.atomic import atomic_write_bytes, atomic_write_text
from fusionkit.plugins.hector_lidar.grid import GridLevel

__all__ = ["grid_image", "read_map_yaml", "write_map"]

OCCUPIED, FREE, UNKNOWN = 0, 254, 205


def grid_image(level: GridLevel, occupied_thresh: float = 0.65, free_thresh: float = 0.196,
               crop: bool = True) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """The trinary image of ``level`` (top row = largest y) and the world (x, y) of its lower-left corner."""
    p = level.prob()
    img = np.full(p.shape, UNKNOWN, np.uint8)
    img[p > occupied_thresh] = OCCUPIED
    img[p < free_thresh] = FREE
    origin = level.origin.copy()
    ny, nx = p.shape[0], p.shape[1]
    if crop:
        known = np.argwhere(img != UNKNOWN)
        if len(known):
            lo, hi = known.min(axis=0), known.max(axis=0) + 1
            y0, x0 = max(int(lo[0]) - 2, 0), max(int(lo[1]) - 2, 0)
            y1, x1 = min(int(hi[0]) + 2, ny), min(int(hi[1]) + 2, nx)
            img = img[y0:y1, x0:x1]
            origin = origin + np.array([x0, y0]) * level.res
    return np.ascontiguousarray(img[::-1]), origin


def write_map(level: GridLevel, out_dir: str | Path, name: str = "map", png: bool = True,
              occupied_thresh: float = 0.65, free_thresh: float = 0.196) -> list[Path]:
    """Write ``name.pgm`` + ``name.yaml`` (+ ``name.png``) into ``out_dir``; return the paths written."""
    out = Path(out_dir)
    img, origin = grid_image(level, occupied_thresh, free_thresh)
    h, w = img.shape
    pgm = f"P5\n# fusionkit hector_lidar occupancy grid, {level.res} m/cell\n{w} {h}\n255\n".encode() + img.tobytes()
    paths = [out / f"{name}.pgm", out / f"{name}.yaml"]
    atomic_write_bytes(paths[0], pgm)
    yaml_text = (f"image: {name}.pgm\nresolution: {level.res:.6f}\n"
                 f"origin: [{origin[0]:.6f}, {origin[1]:.6f}, 0.0]\n"
                 f"negate: 0\noccupied_thresh: {occupied_thresh}\nfree_thresh: {free_thresh}\n"
                 "mode: trinary\n")
    atomic_write_text(paths[1], yaml_text)
    if png:
        ok, buf = cv2.imencode(".png", img)
        if ok:
            atomic_write_bytes(out / f"{name}.png", buf.tobytes())
            paths.append(out / f"{name}.png")
    return paths


def read_map_yaml(path: str | Path) -> tuple[dict[str, object], NDArray[np.uint8]]:
    """Read a map_server pair back: the YAML's fields and the image (for tests and tools)."""
    import yaml

    p = Path(path)
    meta = yaml.safe_load(p.read_text())
    img = cv2.imread(str(p.parent / str(meta["image"])), cv2.IMREAD_UNCHANGED)
    if img is None:
        from fusionkit.errors import InputError

        raise InputError(f"{p}: image {meta['image']!r} cannot be read")
    return meta, np.asarray(img, dtype=np.uint8)
