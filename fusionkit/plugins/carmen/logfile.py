"""Parse a CARMEN log (plain text or gzip) into arrays: no records, no pipeline, just the file.

CARMEN logs hold one message per line: ``NAME fields... ipc_timestamp ipc_hostname logger_timestamp``.
The lines read here:

* ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_t host logger_t``: a front laser scan; the
  field of view is not stored (180 degrees by convention).
* ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n m e_1..e_m
  laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis
  ipc_t host logger_t``: a laser scan with its geometry.
* ``ODOM x y theta tv rv accel ipc_t host logger_t``: the robot's pose.

Other lines (PARAM, NEFF, SYNC, RLASER, comments) are counted and ignored.  A malformed line is skipped
with one warning naming the file and line, and counted.
"""

from __future__ import annotations

import gzip
import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fusionkit.errors import InputError

__all__ = ["CarmenLog", "LaserLine", "OdomLine", "is_carmen_log", "parse_carmen_log"]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: How many bytes :func:`is_carmen_log` reads to recognise a log.
_PROBE_BYTES = 65536
_KNOWN = ("FLASER", "ROBOTLASER1", "ODOM", "PARAM", "NEFF", "SYNC", "RLASER", "TRUEPOS", "RAWLASER1")


@dataclass(frozen=True)
class LaserLine:
    """One laser scan line, in the log's own terms (angles in radians, ranges in metres)."""

    line_no: int
    message: str
    t_ipc_s: float
    t_logger_s: float
    ranges_m: FloatArray
    angle_min_rad: float | None  # None: FLASER, the reader applies its field-of-view convention
    angle_increment_rad: float | None
    max_range_m: float | None
    pose_xyt: FloatArray  # robot pose (x, y, theta) stored with the scan
    laser_pose_xyt: FloatArray | None  # ROBOTLASER1: the laser's own pose in the same frame


@dataclass(frozen=True)
class OdomLine:
    line_no: int
    t_ipc_s: float
    t_logger_s: float
    pose_xyt: FloatArray


@dataclass
class CarmenLog:
    """Everything read from one log, in file order."""

    path: Path
    flaser: list[LaserLine] = field(default_factory=list)
    robotlaser: list[LaserLine] = field(default_factory=list)
    odom: list[OdomLine] = field(default_factory=list)
    params: dict[str, str] = field(default_factory=dict)
    line_counts: Counter[str] = field(default_factory=Counter)
    malformed: int = 0


def _open_text(path: Path) -> list[str]:
    try:
        with path.open("rb") as f:
            magic = f.read(2)
        if magic == b"\x1f\x8b":
            with gzip.open(path, "rt", encoding="latin-1") as g:
                return g.read().splitlines()
        return path.read_text(encoding="latin-1").splitlines()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (expected a CARMEN log, .log or .log.gz)") from None
    except (OSError, EOFError) as exc:
        raise InputError(f"{path}: cannot read as a CARMEN log (plain or gzip): {exc}") from None


def is_carmen_log(path: str | Path) -> bool:
    """Whether ``path`` looks like a CARMEN log: a file whose first lines start with CARMEN message names."""
    p = Path(path)
    if not p.is_file():
        return False
    try:
        with p.open("rb") as f:
            magic = f.read(2)
        if magic == b"\x1f\x8b":
            with gzip.open(p, "rb") as g:
                head = g.read(_PROBE_BYTES)
        else:
            with p.open("rb") as f:
                head = f.read(_PROBE_BYTES)
    except (OSError, EOFError):
        return False
    words = [ln.split(maxsplit=1)[0] for ln in head.decode("latin-1").splitlines()[:200] if ln.strip()]
    words = [w for w in words if not w.startswith("#")]
    return bool(words) and sum(w in _KNOWN for w in words) >= 0.8 * len(words) and any(
        w in ("FLASER", "ROBOTLASER1") for w in words)


def _floats(tokens: list[str]) -> FloatArray:
    return np.array(tokens, dtype=np.float64)


def _parse_flaser(tok: list[str], line_no: int) -> LaserLine:
    n = int(tok[1])
    if n < 0 or len(tok) != 2 + n + 6 + 3:
        raise ValueError(f"FLASER with {n} beams needs {2 + n + 9} fields, found {len(tok)}")
    ranges = _floats(tok[2:2 + n])
    rest = _floats(tok[2 + n:2 + n + 6])
    return LaserLine(line_no, "FLASER", float(tok[-3]), float(tok[-1]), ranges, None, None, None,
                     rest[0:3].copy(), None)


def _parse_robotlaser1(tok: list[str], line_no: int) -> LaserLine:
    head = _floats(tok[2:8])  # start_angle fov resolution max_range accuracy remission_mode
    n = int(tok[8])
    k = 9 + n
    if n < 0 or len(tok) < k + 1:
        raise ValueError(f"ROBOTLASER1 with {n} beams is cut short ({len(tok)} fields)")
    ranges = _floats(tok[9:k])
    m = int(float(tok[k]))
    k += 1 + m
    if m < 0 or len(tok) != k + 6 + 5 + 3:
        raise ValueError(f"ROBOTLASER1 with {n} beams and {m} remissions needs {k + 14} fields, found {len(tok)}")
    poses = _floats(tok[k:k + 6])
    return LaserLine(line_no, "ROBOTLASER1", float(tok[-3]), float(tok[-1]), ranges, float(head[0]),
                     float(head[2]), float(head[3]), poses[3:6].copy(), poses[0:3].copy())


def _parse_odom(tok: list[str], line_no: int) -> OdomLine:
    if len(tok) != 1 + 6 + 3:
        raise ValueError(f"ODOM needs 10 fields, found {len(tok)}")
    vals = _floats(tok[1:4])
    return OdomLine(line_no, float(tok[-3]), float(tok[-1]), vals)


def parse_carmen_log(path: str | Path) -> CarmenLog:
    """Read every FLASER, ROBOTLASER1, ODOM and PARAM line of the log at ``path``.

    :raises InputError: the file is missing or unreadable, or holds no laser line at all.
    """
    p = Path(path)
    out = CarmenLog(p)
    first_bad: tuple[int, str] | None = None
    for i, line in enumerate(_open_text(p), start=1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        name = tok[0]
        out.line_counts[name] += 1
        try:
            if name == "FLASER":
                out.flaser.append(_parse_flaser(tok, i))
            elif name == "ROBOTLASER1":
                out.robotlaser.append(_parse_robotlaser1(tok, i))
            elif name == "ODOM":
                out.odom.append(_parse_odom(tok, i))
            elif name == "PARAM" and len(tok) >= 3:
                out.params[tok[1]] = tok[2]
        except (ValueError, IndexError) as exc:
            out.malformed += 1
            if first_bad is None:
                first_bad = (i, str(exc))
    if first_bad is not None:
        log.warning("%s:%d: malformed %s line skipped (%s); %d malformed line(s) in all", p, first_bad[0],
                    "CARMEN", first_bad[1], out.malformed)
    if not out.flaser and not out.robotlaser:
        raise InputError(f"{p}: no FLASER or ROBOTLASER1 line found (expected a CARMEN log with laser scans)")
    return out
