"""Where evaluation inputs come from: trajectory files, run directories, recordings with truth.

* a trajectory file in any format :func:`fusionkit.io.trajectory.read_trajectory` reads;
* a run directory of ``fusionkit run``: ``DIR/trajectory.tum`` is the estimate and ``DIR/truth.tum``
  (written when the recording has truth) the reference;
* a recording any installed reader recognises (``synthetic:walk``, a EuRoC folder, a bag): its
  ground-truth pose stream, and its IMU stream for characterization.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.node import RecordingReader
from fusionkit.core.types import ImuSample, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.io.trajectory import Trajectory, parse_time_ns, read_trajectory

__all__ = [
    "ImuData",
    "load_covariance",
    "load_estimate",
    "load_reference",
    "open_recording",
    "recording_imu",
    "recording_truth",
]


@dataclass(frozen=True)
class ImuData:
    """IMU samples as arrays: ``t_ns`` (N,), ``gyro_rad_s`` (N, 3), ``accel_m_s2`` (N, 3)."""

    t_ns: NDArray[np.int64]
    gyro_rad_s: NDArray[np.float64]
    accel_m_s2: NDArray[np.float64]
    frame_id: str = "imu"
    R_body_imu: NDArray[np.float64] | None = None  # from the recording's calibration, where it has one


def _is_run_dir(path: Path) -> bool:
    return path.is_dir() and (path / "trajectory.tum").is_file()


def load_estimate(arg: str, fmt: str | None = None, topic: str | None = None,
                  times: str | None = None) -> tuple[Trajectory, str]:
    """The estimate named by ``arg`` (a file or a run directory) and a name for reports.

    ``topic``: for bags, the pose topic (default: the only one); ``times``: for KITTI pose files, a
    ``times.txt`` (else the frame index is the time)."""
    path = Path(arg)
    if _is_run_dir(path):
        return read_trajectory(path / "trajectory.tum", "tum"), str(path / "trajectory.tum")
    if not path.exists():
        raise InputError(f"{arg}: no such file or run directory")
    return read_trajectory(path, fmt, topic=topic, times=times), str(path) + (f":{topic}" if topic else "")


#: Pose statuses that mark placeholders, not estimates (a tracker before its first map, or lost).
PLACEHOLDER_STATUSES = frozenset({"initializing", "lost"})


def drop_placeholders(est: Trajectory, run_dir: Path) -> tuple[Trajectory, int]:
    """Keep the poses of a run whose status (``trajectory_status.csv``) is not a placeholder.

    Returns the kept trajectory and how many poses were dropped; a run without the status file is
    returned whole."""
    status_file = run_dir / "trajectory_status.csv"
    if not status_file.is_file():
        return est, 0
    bad: set[int] = set()
    for lineno, line in enumerate(status_file.read_text(encoding="utf-8").splitlines(), 1):
        if not line or line.startswith("#"):
            continue
        t_s, _, status = line.partition(",")
        if not status:
            raise InputError(f"{status_file}:{lineno}: expected 't_s,status', got {line!r}")
        if status.strip() in PLACEHOLDER_STATUSES:
            bad.add(parse_time_ns(t_s))
    if not bad:
        return est, 0
    keep = np.array([int(t) not in bad for t in est.t_ns], dtype=bool)
    if not keep.any():
        kinds = ", ".join(sorted(PLACEHOLDER_STATUSES))
        raise InputError(f"{run_dir}: every pose of the run is a placeholder ({kinds}); --keep-placeholders")
    return Trajectory(est.t_ns[keep], est.p_m[keep], est.quat_xyzw[keep]), int((~keep).sum())


def load_reference(arg: str, fmt: str | None = None, topic: str | None = None,
                   times: str | None = None) -> tuple[Trajectory, str]:
    """The reference named by ``arg``: a trajectory file, a run directory with truth, or a recording."""
    path = Path(arg)
    if path.is_dir() and (path / "truth.tum").is_file():
        return read_trajectory(path / "truth.tum", "tum"), str(path / "truth.tum")
    if path.is_file() and (topic is not None or fmt is not None or path.suffix.lower() not in (".bag", ".mcap")):
        return read_trajectory(path, fmt, topic=topic, times=times), str(path) + (f":{topic}" if topic else "")
    if _is_run_dir(path):
        raise InputError(f"{arg}: run directory has no truth.tum (the recording had no ground truth); "
                         "pass --ref FILE")
    return recording_truth(arg), f"{arg} (truth)"


def open_recording(source: str, params: dict[str, Any] | None = None) -> RecordingReader:
    """Open ``source`` with the first installed reader that recognises it (``params``: its input.params)."""
    from fusionkit.core.config import PipelineConfig
    from fusionkit.plugin import make_registry
    from fusionkit.runner import open_reader

    if not source.startswith("synthetic:") and not Path(source).exists():
        raise InputError(f"{source}: no such file, directory or recording")
    cfg = PipelineConfig.model_validate({"input": {"params": dict(params or {})}})
    return open_reader(source, cfg, make_registry())


def _truth_stream(reader: RecordingReader, source: str) -> str:
    names = [s.name for s in reader.streams().values() if s.is_truth and s.type_name == "pose"]
    if not names:
        have = ", ".join(f"{s.name} ({s.type_name})" for s in reader.streams().values()) or "none"
        raise InputError(f"{source}: the recording has no ground-truth pose stream (streams: {have})")
    return names[0]


def recording_truth(source: str, params: dict[str, Any] | None = None) -> Trajectory:
    """The ground-truth trajectory of a recording."""
    reader = open_recording(source, params)
    try:
        poses = [r for r in reader.iter_stream(_truth_stream(reader, source)) if isinstance(r, PoseEstimate)]
    finally:
        reader.close()
    if not poses:
        raise InputError(f"{source}: the ground-truth stream is empty")
    return Trajectory.from_poses(poses)


def recording_imu(source: str, stream: str | None = None, params: dict[str, Any] | None = None) -> ImuData | None:
    """The recording's IMU stream (``stream`` or the first of type imu), or None when it has none."""
    reader = open_recording(source, params)
    try:
        imu = [s.name for s in reader.streams().values() if s.type_name == "imu" and not s.is_truth]
        if stream is not None:
            if stream not in reader.streams():
                raise InputError(f"{source}: no stream {stream!r} (streams: {', '.join(reader.streams())})")
            imu = [stream]
        if not imu:
            return None
        it: Iterator[object] = reader.iter_stream(imu[0])
        recs = [r for r in it if isinstance(r, ImuSample)]
        frames = reader.frames()
    finally:
        reader.close()
    if not recs:
        return None
    frame = recs[0].frame_id
    # the truth is the body's pose: the IMU's rotation in the body frame, where the calibration says
    R = next((np.asarray(T, dtype=float)[:3, :3] for parent, child, T in frames
              if child == frame and parent in ("base_link", "body")), None)
    return ImuData(np.array([r.t_ns for r in recs], dtype=np.int64),
                   np.array([r.gyro_rad_s for r in recs], dtype=float),
                   np.array([r.accel_m_s2 for r in recs], dtype=float), frame, R)


def load_covariance(path: str | Path, est: Trajectory, tol_s: float = 1e-6) -> NDArray[np.float64]:
    """Per-pose covariance of ``est`` from a csv: ``t_s`` then 9 (3x3 position) or 36 (6x6 x, y, z,
    rx, ry, rz) numbers, row-major; ``#`` lines are comments.  Every pose of ``est`` needs a row."""
    path = Path(path)
    t: list[int] = []
    rows: list[list[float]] = []
    try:
        with open(path, encoding="utf-8", newline="") as f:
            for lineno, row in enumerate(csv.reader(f), 1):
                if not row or row[0].lstrip().startswith("#"):
                    continue
                if len(row) not in (10, 37):
                    raise InputError(f"{path}:{lineno}: expected t_s and 9 or 36 covariance entries, "
                                     f"got {len(row)} columns")
                try:
                    vals = [float(v) for v in row]
                except ValueError:
                    raise InputError(f"{path}:{lineno}: expected numbers, got {','.join(row)!r}") from None
                if not all(math.isfinite(v) for v in vals):
                    raise InputError(f"{path}:{lineno}: non-finite covariance entry")
                t.append(round(vals[0] * 1e9))
                rows.append(vals[1:])
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if not rows or len({len(r) for r in rows}) != 1:
        raise InputError(f"{path}: expected rows of one size (9 or 36 entries), got {len(rows)} rows")
    d = 3 if len(rows[0]) == 9 else 6
    C = np.array(rows, dtype=float).reshape(-1, d, d)
    tc = np.array(t, dtype=np.int64)
    order = np.argsort(tc)
    tc, C = tc[order], C[order]
    k = np.clip(np.searchsorted(tc, est.t_ns), 0, len(tc) - 1)
    k0 = np.clip(k - 1, 0, len(tc) - 1)
    k = np.where(np.abs(tc[k0] - est.t_ns) < np.abs(tc[k] - est.t_ns), k0, k)
    miss = np.abs(tc[k] - est.t_ns) > tol_s * 1e9
    if miss.any():
        j = int(np.argmax(miss))
        raise InputError(f"{path}: no covariance row at t={est.t_ns[j] / 1e9:.9f} s (pose {j} of the estimate)")
    return C[k]
