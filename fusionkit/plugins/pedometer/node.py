"""The ``pedometer`` source (accelerometer -> steps) and the ``steps_csv`` sink (steps -> CSV).

Pedometer bad input, counted in run.json and warned about once: a sample whose accelerometer is
NaN/infinite or not three values (``nonfinite_samples``, skipped), a time that does not increase
(``time_backwards`` / ``repeated_samples``, skipped), a pause over ``max_gap_s`` (``gaps``: the
filter restarts after it).  The gyro is not used, so accelerometer-only recordings are fine.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import IO, ClassVar

import numpy as np

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record, StepEvent
from fusionkit.plugins.imu_deadreckoning.quat import yaw_of
from fusionkit.plugins.pedometer.config import PedometerConfig, StepsCsvConfig
from fusionkit.plugins.pedometer.detector import DetectorParams, StepDetector, weinberg_stride


def detector_params(c: PedometerConfig) -> DetectorParams:
    return DetectorParams(rate_hz=c.rate_hz, band_hz=(c.band_low_hz, c.band_high_hz), filter_order=c.filter_order,
                          threshold_factor=c.threshold_factor, min_peak_m_s2=c.min_peak_m_s2,
                          rms_time_constant_s=c.rms_time_constant_s, min_step_interval_s=c.min_step_interval_s)


class Pedometer:
    """Steps from the accelerometer magnitude; each a StepEvent with stride and 2D displacement."""

    plugin_name: ClassVar[str] = "pedometer"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[PedometerConfig]] = PedometerConfig
    inputs: ClassVar[dict[str, str]] = {"imu": "imu", "pose": "pose"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("pose",)
    outputs: ClassVar[dict[str, str]] = {"steps": "step"}

    def __init__(self, name: str, config: PedometerConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.detector = StepDetector(detector_params(config))
        self._t: list[int] = []
        self._a: list[np.ndarray] = []
        self._t_last: int | None = None
        self._yaw: float | None = None
        self._warned: set[str] = set()
        self._max_gap_ns = config.max_gap_s * 1e9
        self._batch = config.batch_samples
        self.count = 0

    def process(self, port: str, record: Record) -> None:
        if port == "pose":
            if isinstance(record, PoseEstimate) and np.all(np.isfinite(record.quat_xyzw)):
                self._yaw = float(yaw_of(np.asarray(record.quat_xyzw, dtype=float)))
            return
        if not isinstance(record, ImuSample):
            self._count_warn("unexpected_records", f"ignoring a {type(record).__name__} on port {port!r}")
            return
        t = record.t_ns
        t_last = self._t_last
        if t_last is not None:
            if t <= t_last:
                key = "repeated_samples" if t == t_last else "time_backwards"
                self._count_warn(key, f"skipping samples whose time does not increase (t_ns={t})")
                return
            if t - t_last > self._max_gap_ns:
                self._count_warn("gaps", f"{(t - t_last) * 1e-9:.3f} s without samples before t_ns={t}; "
                                         "the filter restarts")
                self._flush()
                self._emit(self.detector.finish())
                self.detector = StepDetector(detector_params(self.c))
        self._t_last = t
        self._t.append(t)
        self._a.append(record.accel_m_s2)
        if len(self._t) >= self._batch:
            self._flush()

    def _flush(self) -> None:
        if not self._t:
            return
        t = np.array(self._t, dtype=np.int64)
        try:
            a = np.array(self._a, dtype=float).reshape(-1, 3)
        except ValueError:  # a sample without three accelerometer values: keep the well-formed ones
            good = [k for k, ak in enumerate(self._a) if np.shape(ak) == (3,)]
            self._count_warn("nonfinite_samples", "skipping samples without three accelerometer values",
                             len(t) - len(good))
            t = t[good]
            a = np.array([self._a[k] for k in good], dtype=float).reshape(-1, 3)
        self._t.clear()
        self._a.clear()
        ok = np.isfinite(a).all(axis=1)
        if not ok.all():
            self._count_warn("nonfinite_samples", f"skipping samples with a NaN or infinite accelerometer "
                                                  f"(first at t_ns={int(t[~ok][0])})", int((~ok).sum()))
            t, a = t[ok], a[ok]
        if len(t):
            self._emit(self.detector.process(t, a))

    def _emit(self, steps: list[tuple[int, float]]) -> None:
        c = self.c
        for t_ns, rng in steps:
            self.count += 1
            stride = float(weinberg_stride(rng, c.weinberg_k))
            known = self._yaw is not None
            heading = (self._yaw or 0.0) + c.heading_offset_rad
            u = np.array([math.cos(heading), math.sin(heading)])
            n = np.array([-u[1], u[0]])
            s_along = c.stride_sigma_fraction * stride
            s_cross = stride * c.heading_sigma_rad if known else stride
            cov = s_along**2 * np.outer(u, u) + s_cross**2 * np.outer(n, n)
            self.ctx.emit("steps", StepEvent(t_ns, stride, heading, stride * u, cov, c.world_frame))
        if steps:
            self.ctx.count("steps", len(steps))

    def _count_warn(self, key: str, message: str, n: int = 1) -> None:
        self.ctx.count(key, n)
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning("%s: %s (counted as %s)", self.name, message, key)

    def close(self) -> None:
        self._flush()
        self._emit(self.detector.finish())


class StepsCsv:
    """Writes every step as it arrives: ``t_ns,count,stride_m``, one flushed row per step."""

    plugin_name: ClassVar[str] = "steps_csv"
    kind: ClassVar[str] = "sink"
    Config: ClassVar[type[StepsCsvConfig]] = StepsCsvConfig
    inputs: ClassVar[dict[str, str]] = {"steps": "step"}
    outputs: ClassVar[dict[str, str]] = {}

    HEADER = "t_ns,count,stride_m\n"

    def __init__(self, name: str, config: StepsCsvConfig, ctx: NodeContext) -> None:
        self.name = name
        self.ctx = ctx
        self.count = 0
        path = Path(config.path)
        out = getattr(ctx, "output_dir", None)
        self.path: Path | None
        if not path.is_absolute():
            self.path = Path(out) / path if out is not None else None
        else:
            self.path = path
        self._f: IO[str] | None = None
        if self.path is None:
            ctx.log.info("%s: no output directory (in-memory run); %s is not written", name, config.path)

    def process(self, port: str, record: Record) -> None:
        if not isinstance(record, StepEvent):
            return
        self.count += 1
        if self.path is None:
            return
        if self._f is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
            self._f.write(self.HEADER)
        self._f.write(f"{record.t_ns},{self.count},{record.stride_m!r}\n")
        self._f.flush()

    def close(self) -> None:
        if self.path is not None and self._f is None:  # no step at all: still a file with its header
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
            self._f.write(self.HEADER)
        if self._f is not None:
            self._f.close()
            self._f = None
