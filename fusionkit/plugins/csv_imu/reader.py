"""Accelerometer / IMU CSV files (phone walks), with the columns named in ``input.params.columns``.

Example, the Oxford step-counter walks (no header; t ns, accel x y z m/s^2, then three cumulative step
counters, the sixth column from a separate ground-truth device)::

    input:
      reader: csv_imu
      params:
        columns: {t: 0, accel_x: 1, accel_y: 2, accel_z: 3}
        steps: {steps_truth: {column: 5, truth: true}}

Streams:

* ``imu`` (``imu``): one ``ImuSample`` per row.  Files without gyro columns give ``gyro_rad_s`` as NaN
  (the stream's description says so), so a node that needs rates cannot mistake it for zero rotation.
* one ``step`` stream per entry of ``steps``: a ``StepEvent`` each time the cumulative counter goes up
  (n events when it goes up by n); the stride is not known (``stride_m`` is NaN).

Bad input: an unreadable file, a column name not in the header, a row with too few columns or a value
that is not a number is an ``InputError`` naming the file and line (and the columns there are).  A
NaN/infinite accelerometer or gyro value, a time older than the previous row, or a step counter that
goes down is skipped with a warning and counted (``on_bad_record: skip``, the default), or is an
``InputError`` naming file and line (``error``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import ImuSample, Record, StepEvent
from fusionkit.errors import InputError
from fusionkit.io.recording import RecordGuard
from fusionkit.plugins.csv_imu.config import Column, CsvImuConfig

_TIME_SCALE = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}
_G = 9.80665


@dataclass
class _Table:
    t_ns: NDArray[np.int64]
    accel: NDArray[np.float64]
    gyro: NDArray[np.float64] | None
    steps: dict[str, NDArray[np.float64]]
    lines: NDArray[np.int64]


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


class CsvImuReader:
    """Reader protocol implementation for IMU / accelerometer CSV files."""

    reader_name: ClassVar[str] = "csv_imu"
    Config: ClassVar[type[CsvImuConfig]] = CsvImuConfig
    priority: ClassVar[int] = 0

    @classmethod
    def probe(cls, source: str) -> bool:
        p = Path(source)
        return p.is_file() and p.suffix.lower() in (".csv", ".txt")

    def __init__(self, source: str, config: CsvImuConfig) -> None:
        self.source = source
        self.path = Path(source)
        self.config = config
        self.guard = RecordGuard(config.on_bad_record)
        self._table = self._parse()

    def _parse(self) -> _Table:
        c = self.config
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        except UnicodeDecodeError:
            raise InputError(f"{self.path}: not a text file") from None
        first = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
        if first is None:
            raise InputError(f"{self.path}: no rows")
        head = [h.strip() for h in lines[first].split(c.delimiter)]
        has_header = c.header == "yes" or (c.header == "auto" and not all(_is_number(h) for h in head))
        names = head if has_header else []

        def index(field: str, col: Column) -> int:
            if isinstance(col, int):
                return col
            if col.isdigit() and not has_header:
                return int(col)
            if col not in names:
                have = ", ".join(repr(n) for n in names) if names else "none: the file has no header row"
                raise InputError(f"{self.path}:{first + 1}: input.params.columns.{field} = {col!r} is not a "
                                 f"column (columns: {have})")
            return names.index(col)

        cols = c.columns
        idx = {f: index(f, getattr(cols, f)) for f in ("t", "accel_x", "accel_y", "accel_z")}
        if cols.gyro_x is not None:
            idx.update({f: index(f, getattr(cols, f)) for f in ("gyro_x", "gyro_y", "gyro_z")})
        step_idx = {name: index(f"steps.{name}.column", s.column) for name, s in c.steps.items()}
        need = max([*idx.values(), *step_idx.values()]) + 1
        scale = _TIME_SCALE[c.time_unit]
        a_scale = _G if c.accel_unit == "g" else 1.0
        g_scale = math.pi / 180.0 if c.gyro_unit == "deg/s" else 1.0
        ts: list[int] = []
        acc: list[list[float]] = []
        gyr: list[list[float]] = []
        steps: dict[str, list[float]] = {n: [] for n in step_idx}
        line_nos: list[int] = []
        start = first + 1 if has_header else first
        for lineno in range(start + 1, len(lines) + 1):
            s = lines[lineno - 1].strip()
            if not s or s.startswith("#"):
                continue
            parts = s.split(c.delimiter)
            if len(parts) < need:
                raise InputError(f"{self.path}:{lineno}: expected at least {need} columns "
                                 f"(columns: {c.columns.model_dump(exclude_none=True)}), got {len(parts)}")
            try:
                tok = parts[idx["t"]].strip()
                if scale == 1 or tok.lstrip("-").isdigit():
                    ts.append(int(tok) * scale)
                else:
                    ts.append(round(float(tok) * scale))
                acc.append([float(parts[idx[f]]) * a_scale for f in ("accel_x", "accel_y", "accel_z")])
                if cols.gyro_x is not None:
                    gyr.append([float(parts[idx[f]]) * g_scale for f in ("gyro_x", "gyro_y", "gyro_z")])
                for n, i in step_idx.items():
                    steps[n].append(float(parts[i]))
            except ValueError:
                raise InputError(f"{self.path}:{lineno}: expected numbers in the named columns, "
                                 f"got {s[:80]!r}") from None
            line_nos.append(lineno)
        return _Table(np.array(ts, dtype=np.int64), np.array(acc, dtype=float).reshape(-1, 3),
                      np.array(gyr, dtype=float).reshape(-1, 3) if cols.gyro_x is not None else None,
                      {n: np.array(v, dtype=float) for n, v in steps.items()}, np.array(line_nos, dtype=np.int64))

    # -- protocol ----------------------------------------------------------------------------------

    def streams(self) -> Mapping[str, StreamInfo]:
        tb = self._table
        desc = "accelerometer and gyro" if tb.gyro is not None else "accelerometer only: gyro_rad_s is NaN"
        out = {"imu": StreamInfo("imu", "imu", len(tb.t_ns), self.config.frame_id, description=desc)}
        for name, s in self.config.steps.items():
            v = tb.steps[name]
            finite = v[np.isfinite(v)]
            n = int(np.clip(np.diff(finite), 0, None).sum()) if len(finite) > 1 else 0
            out[name] = StreamInfo(name, "step", n, "world", is_truth=s.truth,
                                   description=f"steps counted in column {s.column!r}")
        return out

    def span_ns(self) -> tuple[int, int] | None:
        t = self._table.t_ns
        return (int(t.min()), int(t.max())) if len(t) else None

    def frames(self) -> list[tuple[str, str, Any]]:
        return []

    def iter_stream(self, name: str) -> Iterator[Record]:
        locate = self._locate
        if name == "imu":
            allow = ("gyro_rad_s",) if self._table.gyro is None else ()
            return self.guard.filter(name, self._imu_items(), locate, allow_nonfinite=allow)
        if name in self.config.steps:
            return self.guard.filter(name, self._step_items(name), locate)
        raise InputError(f"{self.path}: no stream {name!r} (streams: {', '.join(self.streams())})")

    def close(self) -> None:
        pass

    def _locate(self, lineno: int) -> str:
        return f"{self.path}:{lineno}"

    def _imu_items(self) -> Iterator[tuple[int, Record]]:
        tb = self._table
        gyro = tb.gyro if tb.gyro is not None else np.full_like(tb.accel, np.nan)
        lines, t_ns, fid = tb.lines.tolist(), tb.t_ns.tolist(), self.config.frame_id
        for k in range(len(t_ns)):
            yield lines[k], ImuSample(t_ns[k], gyro[k], tb.accel[k], fid)

    def _step_items(self, name: str) -> Iterator[tuple[int, Record]]:
        tb = self._table
        v = tb.steps[name]
        prev: float | None = None
        for k in range(len(v)):
            if not math.isfinite(v[k]):
                self.guard.bad(name, "nonfinite", self._locate(int(tb.lines[k])), "step counter is not finite")
                continue
            if prev is not None:
                d = v[k] - prev
                if d < 0:
                    self.guard.bad(name, "counter_decreased", self._locate(int(tb.lines[k])),
                                   f"step counter goes down from {prev:g} to {v[k]:g}")
                for _ in range(int(d)):
                    yield int(tb.lines[k]), StepEvent(int(tb.t_ns[k]), float("nan"))
            prev = float(v[k])

    @property
    def skipped(self) -> dict[str, dict[str, int]]:
        """Records skipped so far, per stream and reason."""
        return self.guard.skipped
