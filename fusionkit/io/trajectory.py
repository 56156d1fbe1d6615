"""Trajectory files: TUM, KITTI and EuRoC csv text, and ROS 1 / ROS 2 bags of PoseStamped.

* ``tum``: ``t x y z qx qy qz qw`` per line, ``t`` in seconds.  Times are written exactly from integer
  nanoseconds (``seconds.nanoseconds``), so a file written and read back gives the same ``t_ns``.
* ``kitti``: 12 numbers per line, the row-major 3x4 ``[R | p]`` of ``T_world_body``; the format has no
  times (give a ``times.txt`` of seconds, KITTI-style, or the frame index ``k`` becomes ``t_ns = k``).
* ``euroc``: csv ``#timestamp [ns], p_x, p_y, p_z [m], q_w, q_x, q_y, q_z`` (extra columns, e.g. the
  velocity and biases of ``state_groundtruth_estimate0/data.csv``, are ignored when read).
* ``bag`` / ``ros2bag`` / ``mcap``: see :mod:`fusionkit.io.bagtraj` (geometry_msgs/PoseStamped plus /tf).

:func:`read_trajectory` and :func:`write_trajectory` handle every one of them by name; text writers
replace their file atomically (a failure leaves no half-written file).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.types import PoseEstimate
from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_open

__all__ = [
    "TRAJECTORY_FORMATS",
    "Trajectory",
    "TrajectoryFormat",
    "TumStreamWriter",
    "check_finite",
    "format_tum_line",
    "guess_trajectory_format",
    "parse_time_ns",
    "read_euroc_csv",
    "read_kitti",
    "read_trajectory",
    "read_tum",
    "t_ns_to_str",
    "write_euroc_csv",
    "write_kitti",
    "write_trajectory",
    "write_tum",
]

TrajectoryFormat = Literal["tum", "kitti", "euroc", "bag", "ros2bag", "mcap"]
TRAJECTORY_FORMATS: tuple[str, ...] = get_args(TrajectoryFormat)
EUROC_HEADER = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
                "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n")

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

    @classmethod
    def from_arrays(cls, t_ns: Any, p_m: Any, quat_xyzw: Any) -> Trajectory:
        """Build from array-likes, checking the shapes agree."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        p = np.asarray(p_m, dtype=float).reshape(-1, 3)
        q = np.asarray(quat_xyzw, dtype=float).reshape(-1, 4)
        if not len(t) == len(p) == len(q):
            raise ValueError(f"trajectory arrays disagree: {len(t)} times, {len(p)} positions, "
                             f"{len(q)} rotations")
        return cls(t, p, q)

    @classmethod
    def from_poses(cls, poses: Iterable[PoseEstimate]) -> Trajectory:
        """Collect pose records (in the order given)."""
        poses = list(poses)
        return cls.from_arrays([p.t_ns for p in poses], [p.p_m for p in poses], [p.quat_xyzw for p in poses])

    @classmethod
    def from_matrices(cls, t_ns: Any, T: Any) -> Trajectory:
        """From (N, 4, 4) or (N, 3, 4) homogeneous transforms ``T_world_body``."""
        T = np.asarray(T, dtype=float)
        q = Rotation.from_matrix(T[:, :3, :3]).as_quat().reshape(-1, 4)
        return cls.from_arrays(t_ns, T[:, :3, 3], q)

    def matrices(self) -> NDArray[np.float64]:
        """(N, 4, 4) homogeneous transforms ``T_world_body``."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        if len(self):
            T[:, :3, :3] = Rotation.from_quat(self.quat_xyzw).as_matrix()
            T[:, :3, 3] = self.p_m
        return T

    def poses(self, frame_id: str = "world", child_frame_id: str = "base_link") -> list[PoseEstimate]:
        """The trajectory as pose records."""
        return [PoseEstimate(int(t), p.copy(), q.copy(), frame_id, child_frame_id)
                for t, p, q in zip(self.t_ns, self.p_m, self.quat_xyzw, strict=True)]


def parse_time_ns(token: str) -> int:
    """Seconds as written in a trajectory file (``1403715273.262142976``) -> exact integer nanoseconds."""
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
            t = parse_time_ns(parts[0])
            vals = [float(v) for v in parts[1:]]
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected numbers, got {s!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"{path}:{lineno}: non-finite value in {s!r}")
        ts.append(t)
        rows.append(vals)
    arr = np.array(rows, dtype=float).reshape(-1, 7)
    return Trajectory(np.array(ts, dtype=np.int64), arr[:, :3], arr[:, 3:])


# -- KITTI ---------------------------------------------------------------------------------------------


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None


def read_kitti_times(path: str | Path) -> NDArray[np.int64]:
    """A KITTI ``times.txt``: one time in seconds per line -> integer nanoseconds."""
    path = Path(path)
    out: list[int] = []
    for lineno, line in enumerate(_read_lines(path), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            out.append(parse_time_ns(s.split()[0]))
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected a time in seconds, got {s!r}") from None
    return np.array(out, dtype=np.int64)


def read_kitti(path: str | Path, times: str | Path | None = None) -> Trajectory:
    """Read a KITTI pose file (12 numbers per line); times from ``times`` or the frame index."""
    path = Path(path)
    rows: list[list[float]] = []
    for lineno, line in enumerate(_read_lines(path), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        if len(parts) != 12:
            raise InputError(f"{path}:{lineno}: expected 12 numbers (row-major 3x4 [R|t]), got {len(parts)}")
        try:
            vals = [float(v) for v in parts]
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected numbers, got {s!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"{path}:{lineno}: non-finite value in {s!r}")
        R = np.array(vals).reshape(3, 4)[:, :3]
        if abs(np.linalg.det(R) - 1.0) > 1e-3:
            raise InputError(f"{path}:{lineno}: rotation part is not a rotation (det {np.linalg.det(R):.4f})")
        rows.append(vals)
    T = np.array(rows, dtype=float).reshape(-1, 3, 4)
    if times is not None:
        t_ns = read_kitti_times(times)
        if len(t_ns) < len(T):
            raise InputError(f"{times}: {len(t_ns)} times for {len(T)} poses in {path}")
        t_ns = t_ns[: len(T)]
    else:
        t_ns = np.arange(len(T), dtype=np.int64)
    return Trajectory.from_matrices(t_ns, T)


# -- EuRoC csv ------------------------------------------------------------------------------------------


def read_euroc_csv(path: str | Path) -> Trajectory:
    """Read an EuRoC/ASL pose csv (``t_ns, p_xyz, q_wxyz, ...``); a bad row is an InputError."""
    path = Path(path)
    ts: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(_read_lines(path), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [v.strip() for v in s.split(",")]
        if len(parts) < 8:
            raise InputError(f"{path}:{lineno}: expected at least 8 comma-separated columns "
                             f"(t_ns, p_xyz, q_wxyz), got {len(parts)}")
        try:
            t = int(parts[0])
            vals = [float(v) for v in parts[1:8]]
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected an integer time in ns and numbers, "
                             f"got {s!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"{path}:{lineno}: non-finite value in {s!r}")
        ts.append(t)
        rows.append(vals)
    arr = np.array(rows, dtype=float).reshape(-1, 7)
    q_xyzw = np.concatenate([arr[:, 4:7], arr[:, 3:4]], axis=1)
    return Trajectory(np.array(ts, dtype=np.int64), arr[:, :3], q_xyzw)


# -- writers ---------------------------------------------------------------------------------------------


def check_finite(traj: Trajectory, path: Path) -> None:
    """An InputError naming the first pose with a NaN or infinity (writers call it before writing)."""
    bad = ~(np.isfinite(traj.p_m).all(axis=1) & np.isfinite(traj.quat_xyzw).all(axis=1))
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"{path}: pose {k} (t_ns={int(traj.t_ns[k])}) has a non-finite value; "
                         "nothing written")


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file, atomically."""
    path = Path(path)
    check_finite(traj, path)
    with atomic_open(path) as f:
        f.write(TUM_HEADER)
        for t, p, q in zip(traj.t_ns, traj.p_m, traj.quat_xyzw, strict=True):
            f.write(format_tum_line(int(t), p, q))


def write_kitti(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as a KITTI pose file (no times: write them apart if needed), atomically."""
    path = Path(path)
    check_finite(traj, path)
    T = traj.matrices()
    with atomic_open(path) as f:
        for k in range(len(traj)):
            f.write(" ".join(repr(float(v)) for v in T[k, :3, :].reshape(-1)) + "\n")


def write_euroc_csv(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as an EuRoC pose csv (quaternion w, x, y, z), atomically."""
    path = Path(path)
    check_finite(traj, path)
    with atomic_open(path) as f:
        f.write(EUROC_HEADER)
        for t, p, q in zip(traj.t_ns, traj.p_m, traj.quat_xyzw, strict=True):
            vals = [*map(float, p), float(q[3]), float(q[0]), float(q[1]), float(q[2])]
            f.write(f"{int(t)}," + ",".join(repr(v) for v in vals) + "\n")


# -- by name ---------------------------------------------------------------------------------------------


def guess_trajectory_format(path: str | Path) -> str:
    """The format of ``path`` from its name, else from its first data line."""
    path = Path(path)
    suffix = path.suffix.lower()
    if path.is_dir() or suffix == ".db3":
        return "ros2bag"
    if suffix == ".bag":
        return "bag"
    if suffix == ".mcap":
        return "mcap"
    if suffix == ".csv":
        return "euroc"
    if suffix == ".kitti":
        return "kitti"
    if suffix == ".tum":
        return "tum"
    for line in _read_lines(path):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if "," in s:
            return "euroc"
        n = len(s.split())
        if n == 12:
            return "kitti"
        if n == 8:
            return "tum"
        break
    raise InputError(f"{path}: cannot tell the trajectory format (expected TUM with 8 columns, KITTI "
                     f"with 12, or EuRoC csv); name it ({', '.join(TRAJECTORY_FORMATS)})")


def _check_fmt(fmt: str, path: Path) -> None:
    if fmt not in TRAJECTORY_FORMATS:
        raise InputError(f"{path}: unknown trajectory format {fmt!r}; "
                         f"expected one of {', '.join(TRAJECTORY_FORMATS)}")


def read_trajectory(path: str | Path, fmt: str | None = None, *, times: str | Path | None = None,
                    topic: str | None = None) -> Trajectory:
    """Read a trajectory in any supported format (``fmt`` guessed from the file when None).

    :param times: KITTI only: a ``times.txt`` (seconds per line) for the poses' times.
    :param topic: bags only: the pose topic (PoseStamped, PoseWithCovarianceStamped, Odometry or
        TransformStamped); default: the only such topic in the bag.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    fmt = fmt or guess_trajectory_format(path)
    _check_fmt(fmt, path)
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path, times)
    if fmt == "euroc":
        return read_euroc_csv(path)
    from fusionkit.io.bagtraj import read_bag_trajectory

    return read_bag_trajectory(path, topic)


def write_trajectory(path: str | Path, traj: Trajectory, fmt: str | None = None, *, topic: str = "/pose",
                     frame_id: str = "world", child_frame_id: str = "base_link") -> None:
    """Write ``traj`` in ``fmt`` (guessed from the file name when None; TUM if it says nothing).

    Bags get ``topic`` (geometry_msgs/PoseStamped in ``frame_id``) and ``/tf`` (``frame_id`` ->
    ``child_frame_id``).  Nothing half-written is left behind on failure.
    """
    path = Path(path)
    if fmt is None:
        suffix = path.suffix.lower()
        fmt = {".csv": "euroc", ".kitti": "kitti", ".bag": "bag", ".mcap": "mcap", ".db3": "ros2bag"}.get(
            suffix, "tum")
    _check_fmt(fmt, path)
    if fmt == "tum":
        write_tum(path, traj)
    elif fmt == "kitti":
        write_kitti(path, traj)
    elif fmt == "euroc":
        write_euroc_csv(path, traj)
    else:
        from fusionkit.io.bagtraj import write_bag_trajectory

        write_bag_trajectory(path, traj, fmt, topic=topic, frame_id=frame_id, child_frame_id=child_frame_id)
