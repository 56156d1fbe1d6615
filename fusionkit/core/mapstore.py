"""Map sessions: how each visual map of a run is tied to the world, saved with the run and loaded later.

A *map tie* says where a tracker's map frame sits in the fusion world and at what scale::

    p_world = p_world_map + R_world_map @ (p_map / scale)        (scale: visual units per metre)

A *session* is the ties of one run (plus optional keyframe positions in each map, visual units).
Sessions are written atomically as JSON; loading checks every field and names the file and the key
on a mistake.  :func:`align_points` estimates the similarity between two maps from corresponding
points (Umeyama: rotation from scipy's Kabsch solver, then scale and translation), and
:func:`merge_ties` re-expresses one map's tie through another's when the tracker relocalizes an old
map in a new one, so that both describe the same world.

A session may also name *occupancy grids* (a 2D LIDAR's map, :class:`OccupancyGrid`): each is its own
compressed ``.npz`` file (:func:`save_grid` / :func:`load_grid`), and ``MapSession.grids`` maps the
grid's frame id to that file's path relative to the session file.  Sessions without grids are written
exactly as before.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import Sim3
from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_write_bytes, atomic_write_text

__all__ = [
    "MapSession",
    "MapTie",
    "OccupancyGrid",
    "align_points",
    "load_grid",
    "load_session",
    "merge_ties",
    "save_grid",
    "save_session",
]

F = NDArray[np.float64]

FORMAT = "fusionkit-map-session"
VERSION = 1
GRID_FORMAT = "fusionkit-occupancy-grid"
GRID_VERSION = 1


@dataclass
class MapTie:
    """The pose and scale of one tracker map in the world, with its 7x7 covariance over
    ``(p_world_map, rotation tangent, scale)`` and optional keyframe positions in the map."""

    frame_id: str
    p_world_map: F
    R_world_map: F
    scale: float
    covariance: F = field(default_factory=lambda: np.zeros((7, 7)))
    keyframes_map: F = field(default_factory=lambda: np.zeros((0, 3)))

    def to_world(self, p_map: ArrayLike) -> F:
        """Map points (visual units, (N, 3) or (3,)) in metres in the world."""
        P = np.asarray(p_map, dtype=float)
        return np.asarray(self.p_world_map + (P / self.scale) @ self.R_world_map.T)


@dataclass
class MapSession:
    """Every map tie of one run, by the tracker's frame id."""

    world_frame: str = "world"
    maps: dict[str, MapTie] = field(default_factory=dict)
    aliases: dict[str, str] = field(default_factory=dict)  #: merged map -> the map it was merged into
    grids: dict[str, str] = field(default_factory=dict)  #: grid frame id -> its .npz, relative to the session

    def tie(self, frame_id: str) -> MapTie | None:
        return self.maps.get(self.aliases.get(frame_id, frame_id))


@dataclass
class OccupancyGrid:
    """A 2D occupancy grid in the x-y plane of frame ``frame_id``.

    ``probability[row, col]`` is the occupancy probability (0..1, 0.5 unknown) of the cell whose
    lower-left corner is ``origin_xy_m + (col, row) * resolution_m``: row 0 is the smallest y.
    """

    frame_id: str
    resolution_m: float
    origin_xy_m: F
    probability: NDArray[np.float32]

    def cell_of(self, xy: ArrayLike) -> NDArray[np.intp]:
        """``(row, col)`` of the cells holding the points ``xy`` ((N, 2) or (2,), metres)."""
        P = np.asarray(xy, dtype=float)
        return np.floor((P[..., ::-1] - self.origin_xy_m[::-1]) / self.resolution_m).astype(np.intp)


def align_points(p_a: ArrayLike, p_b: ArrayLike) -> Sim3:
    """The similarity ``p_a ≈ s R p_b + t`` from corresponding points (least squares, Umeyama)."""
    A = np.asarray(p_a, dtype=float)
    B = np.asarray(p_b, dtype=float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3 or len(A) < 3:
        raise ValueError(f"align_points needs two (N, 3) arrays with N >= 3, got {A.shape} and {B.shape}")
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    A0, B0 = A - ca, B - cb
    rot, _ = Rotation.align_vectors(A0, B0)
    R = rot.as_matrix()
    var_b = float(np.sum(B0 * B0))
    if var_b <= 0:
        raise ValueError("align_points: the points of the second map are all the same")
    s = float(np.sum(A0 * (B0 @ R.T))) / var_b
    return Sim3(s, R, ca - s * R @ cb)


def merge_ties(tie_a: MapTie, sim_a_b: Sim3, frame_id_b: str) -> MapTie:
    """Map ``b``'s tie implied by map ``a``'s tie and ``p_a = s R p_b + t`` (``sim_a_b``)."""
    R_wb = tie_a.R_world_map @ sim_a_b.R
    p_wb = tie_a.p_world_map + tie_a.R_world_map @ sim_a_b.t / tie_a.scale
    return MapTie(frame_id_b, p_wb, R_wb, tie_a.scale / sim_a_b.s, tie_a.covariance.copy())


# -- files ---------------------------------------------------------------------------------------------


def save_session(path: str | Path, session: MapSession) -> None:
    """Write ``session`` as JSON, atomically."""
    doc: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "world_frame": session.world_frame,
        "aliases": dict(session.aliases),
        "maps": {
            fid: {
                "p_world_map_m": t.p_world_map.tolist(),
                "quat_xyzw_world_map": Rotation.from_matrix(t.R_world_map).as_quat().tolist(),
                "scale_units_per_m": t.scale,
                "covariance": t.covariance.tolist(),
                "keyframes_map": t.keyframes_map.tolist(),
            }
            for fid, t in session.maps.items()
        },
    }
    if session.grids:
        doc["grids"] = dict(session.grids)
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def save_grid(path: str | Path, grid: OccupancyGrid) -> None:
    """Write ``grid`` as a compressed ``.npz`` (with a format tag and version), atomically."""
    p = np.asarray(grid.probability, dtype=np.float32)
    if p.ndim != 2 or not np.all(np.isfinite(p)) or (p.size and (p.min() < 0 or p.max() > 1)):
        raise ValueError(f"save_grid: probability must be a finite 2-D array within 0..1, got shape {p.shape}")
    buf = io.BytesIO()
    np.savez_compressed(buf, format=np.array(GRID_FORMAT), version=np.array(GRID_VERSION),
                        frame_id=np.array(grid.frame_id), resolution_m=np.array(float(grid.resolution_m)),
                        origin_xy_m=np.asarray(grid.origin_xy_m, dtype=float), probability=p)
    atomic_write_bytes(path, buf.getvalue())


def load_grid(path: str | Path) -> OccupancyGrid:
    """Read a grid written by :func:`save_grid`; a mistake raises an InputError naming the file and key."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            doc = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(f"{path}: no such occupancy grid file") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not an occupancy grid .npz ({exc})") from None
    if str(doc.get("format", "")) != GRID_FORMAT:
        raise InputError(f"{path}: format: expected {GRID_FORMAT!r}, got {str(doc.get('format'))!r}")
    if int(doc.get("version", -1)) != GRID_VERSION:
        raise InputError(f"{path}: version: expected {GRID_VERSION}, got {doc.get('version')!r}")
    for key in ("frame_id", "resolution_m", "origin_xy_m", "probability"):
        if key not in doc:
            raise InputError(f"{path}: {key}: missing")
    res = float(doc["resolution_m"])
    if not math.isfinite(res) or res <= 0:
        raise InputError(f"{path}: resolution_m: expected a positive number, got {res!r}")
    origin = _vec(path, "origin_xy_m", doc["origin_xy_m"], (2,))
    prob = np.asarray(doc["probability"])
    if prob.ndim != 2 or prob.dtype.kind != "f" or not np.all(np.isfinite(prob)):
        raise InputError(f"{path}: probability: expected a finite 2-D float array, got {prob.dtype} {prob.shape}")
    return OccupancyGrid(str(doc["frame_id"]), res, origin, prob.astype(np.float32))


def _vec(path: Path, key: str, value: Any, shape: tuple[int, ...]) -> F:
    """``value`` as a float array of ``shape`` (-1: any length), or an InputError naming ``key``."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {key}: expected numbers, got {value!r}") from None
    if shape == (-1, 3) and a.size == 0:
        return np.zeros((0, 3))
    fits = a.ndim == len(shape) and all(s in (-1, n) for s, n in zip(shape, a.shape, strict=True))
    if not fits or not np.all(np.isfinite(a)):
        raise InputError(f"{path}: {key}: expected finite numbers of shape {shape}, got shape {a.shape}")
    return a


def load_session(path: str | Path) -> MapSession:
    """Read a session written by :func:`save_session`; a mistake raises an InputError naming the key."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such map session file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a JSON map session ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else doc
        raise InputError(f"{path}: format: expected {FORMAT!r}, got {got!r}")
    if doc.get("version") != VERSION:
        raise InputError(f"{path}: version: expected {VERSION}, got {doc.get('version')!r}")
    maps = doc.get("maps")
    if not isinstance(maps, dict):
        raise InputError(f"{path}: maps: expected a mapping of frame id -> tie, got {type(maps).__name__}")
    grids = doc.get("grids", {})
    if not isinstance(grids, dict) or not all(isinstance(v, str) for v in grids.values()):
        raise InputError(f"{path}: grids: expected a mapping of frame id -> grid file name, got {grids!r}")
    session = MapSession(str(doc.get("world_frame", "world")), {}, dict(doc.get("aliases") or {}), dict(grids))
    for fid, m in maps.items():
        where = f"maps.{fid}"
        if not isinstance(m, dict):
            raise InputError(f"{path}: {where}: expected a mapping, got {type(m).__name__}")
        for key in ("p_world_map_m", "quat_xyzw_world_map", "scale_units_per_m"):
            if key not in m:
                raise InputError(f"{path}: {where}.{key}: missing")
        q = _vec(path, f"{where}.quat_xyzw_world_map", m["quat_xyzw_world_map"], (4,))
        if not 0.99 < float(np.linalg.norm(q)) < 1.01:
            raise InputError(f"{path}: {where}.quat_xyzw_world_map: norm {np.linalg.norm(q):.4f}, expected 1")
        s = m["scale_units_per_m"]
        if not isinstance(s, int | float) or not math.isfinite(s) or s <= 0:
            raise InputError(f"{path}: {where}.scale_units_per_m: expected a positive number, got {s!r}")
        session.maps[fid] = MapTie(
            fid,
            _vec(path, f"{where}.p_world_map_m", m["p_world_map_m"], (3,)),
            Rotation.from_quat(q).as_matrix(),
            float(s),
            _vec(path, f"{where}.covariance", m.get("covariance", np.zeros((7, 7)).tolist()), (7, 7)),
            _vec(path, f"{where}.keyframes_map", m.get("keyframes_map", []), (-1, 3)),
        )
    return session
