"""Deterministic synthetic records for every built-in stream type (seeded, small, plausible)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from fusionkit.core.types import (
    CameraFrame,
    GpsFix,
    ImuSample,
    LaserScan,
    MagneticFieldSample,
    PoseEstimate,
    Record,
    ResetCommand,
    StepEvent,
    TwistEstimate,
    VelocitySync,
)

__all__ = ["imu_at_rest", "synthetic_records", "timestamps_ns"]


def timestamps_ns(rate_hz: float, n: int, t0_ns: int = 0) -> list[int]:
    """``n`` timestamps at ``rate_hz`` starting at ``t0_ns``."""
    return [t0_ns + round(k * 1e9 / rate_hz) for k in range(n)]


def imu_at_rest(n: int = 400, rate_hz: float = 200.0, *, seed: int = 0, t0_ns: int = 0) -> Iterator[ImuSample]:
    """An IMU lying still, z up: gyro noise around zero, accelerometer around +9.81 on z."""
    rng = np.random.default_rng(seed)
    for t in timestamps_ns(rate_hz, n, t0_ns):
        yield ImuSample(t, rng.normal(0, 1e-3, 3), np.array([0.0, 0.0, 9.81]) + rng.normal(0, 1e-2, 3))


def synthetic_records(type_name: str, n: int = 50, *, rate_hz: float = 20.0, seed: int = 0,
                      t0_ns: int = 0) -> list[Record]:
    """``n`` plausible records of the built-in stream type ``type_name`` (a person walking slowly)."""
    rng = np.random.default_rng(seed)
    ts = timestamps_ns(rate_hz, n, t0_ns)
    out: list[Record] = []
    for k, t in enumerate(ts):
        s = t / 1e9
        p = np.array([0.5 * s, 0.1 * np.sin(s), 1.7])
        yaw = 0.1 * s
        q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
        rec: Record
        if type_name == "imu":
            rec = ImuSample(t, rng.normal(0, 0.01, 3), np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, 3))
        elif type_name == "camera":
            img = rng.integers(0, 255, (48, 64), dtype=np.uint8)
            rec = CameraFrame(t, "cam0", img, "cam0")
        elif type_name == "gps":
            rec = GpsFix(t, 42.36 + 1e-6 * k, -71.09 + 1e-6 * k, 10.0 + rng.normal(0, 0.5),
                         np.eye(3) * 4.0, 0, "gps")
        elif type_name == "laser":
            ranges = 4.0 + 0.1 * rng.standard_normal(1080)
            rec = LaserScan(t, -3 * np.pi / 4, 1.5 * np.pi / 1080, ranges, 0.1, 30.0, "laser")
        elif type_name == "magnetic":
            rec = MagneticFieldSample(t, np.array([2e-5, 0.0, -4e-5]), "imu")
        elif type_name == "pose":
            rec = PoseEstimate(t, p, q, "world", "base_link", np.eye(6) * 1e-4)
        elif type_name == "twist":
            rec = TwistEstimate(t, np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, 0.1]), "base_link",
                                "base_link", np.eye(6) * 1e-3)
        elif type_name == "step":
            rec = StepEvent(t, 0.7, yaw, np.array([0.7 * np.cos(yaw), 0.7 * np.sin(yaw)]), np.eye(2) * 0.01)
        elif type_name == "control":
            rec = ResetCommand(t, "test") if k % 2 == 0 else VelocitySync(t, np.array([0.5, 0.0, 0.0]))
        else:
            raise ValueError(f"no synthetic records for stream type {type_name!r}")
        out.append(rec)
    return out
