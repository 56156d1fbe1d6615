"""Trajectory files: TUM text (``t x y z qx qy qz qw``), streamed as poses are produced.

Times are written exactly from integer nanoseconds (``seconds.nanoseconds``), so a file written
and read back gives the same ``t_ns``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.types import PoseEstimate
from fusionkit.errors import InputError

__all__ = ["Trajectory", "TumStreamWriter", "format_tum_line", "read_tum", "t_ns_to_str"]

TUM_HEADER = "# timestamp tx ty tz qx qy qz qw\n"


def t_ns_to_str(t_ns: int) -> str:
    """Seconds with nine exact decimals (negative times keep their sign)."""
    sign = "-" if t_ns < 0 else ""
    t = abs(int(t_ns))
    return f"{sign}{t // 1_000_000_000}.{t % 1_000_000_000:09d}"


def format_tum_line(t_ns: int, p: NDArray[np.float64], quat_xyzw: NDArray[np.float64]) -> str:
    """One TUM line; floats are written with ``repr`` precision (round-trips exactly)."""
    vals = [*map(float, p), *map(float, quat_xyzw)]
    return t_ns_to_str(t_ns) + " " + " ".join(repr(v) for v in vals) + "\n"


class TumStreamWriter:
    """Appends each pose as one line and flushes it, so a killed run keeps every pose written."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        self._f.write(TUM_HEADER)
        self._f.flush()
        self.count = 0

    def write(self, pose: PoseEstimate) -> None:
        if self._f is None:
            raise ValueError(f"{self.path}: writer is closed")
        # one write call per line: a kill between calls never leaves half a line
        self._f.write(format_tum_line(pose.t_ns, pose.p_m, pose.quat_xyzw))
        self._f.flush()
        self.count += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TumStreamWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class Trajectory:
    """Poses of one frame in another: ``t_ns`` (N,), positions (N, 3), quaternions x y z w (N, 4)."""

    t_ns: NDArray[np.int64]
    p_m: NDArray[np.float64]
    quat_xyzw: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.t_ns)


def _parse_time_ns(token: str) -> int:
    if "e" in token.lower():
        return round(float(token) * 1e9)
    sign = -1 if token.startswith("-") else 1
    token = token.lstrip("+-")
    whole, _, frac = token.partition(".")
    frac = (frac + "000000000")[:9]
    return sign * (int(whole or "0") * 1_000_000_000 + int(frac))


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory; a malformed line is an InputError naming file and line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    ts: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines, 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(f"{path}:{lineno}: expected 8 columns (t x y z qx qy qz qw), got {len(parts)}")
        try:
            t = _parse_time_ns(parts[0])
            vals = [float(v) for v in parts[1:]]
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected numbers, got {s!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"{path}:{lineno}: non-finite value in {s!r}")
        ts.append(t)
        rows.append(vals)
    arr = np.array(rows, dtype=float).reshape(-1, 7)
    return Trajectory(np.array(ts, dtype=np.int64), arr[:, :3], arr[:, 3:])
