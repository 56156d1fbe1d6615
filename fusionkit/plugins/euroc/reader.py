"""EuRoC / ASL folders: ``<root>/mav0/<sensor>/{sensor.yaml, data.csv, data/}``.

The source is the folder that holds ``mav0`` (or ``mav0`` itself).  Streams, named after the sensor
folders:

* ``imu0`` (``imu``): ``ImuSample`` in frame ``imu0`` from ``imu0/data.csv`` (t ns, gyro rad/s,
  accel m/s^2);
* ``cam0``, ``cam1`` (``camera``): ``CameraFrame`` per row of ``camN/data.csv``; the image is decoded
  with ``cv2.imread`` when the record is produced (lazily, while iterating), up to ``prefetch_frames``
  (default 4; 0: none) frames ahead by one background thread per stream (``cv2.imread`` releases the
  GIL: decoding overlaps tracking on a second core; measured with ``benchmarks/bench_pipeline.py
  --prefetch N``).  The records, their order and the
  bad-image handling are the same either way; the thread stops when the stream is closed, exhausted or
  fails, and at the latest when the reader is closed;
* ``truth`` (``pose``, truth): the body pose in the world from ``state_groundtruth_estimate0/data.csv``
  or the ``truth_file`` parameter; estimators never see it unless a pipeline allows it;
* ``leica0`` (``pose``, truth), where present: the Leica prism position only, with the identity
  rotation, an infinite rotation covariance and ``status="position_only"``.

Calibration: every ``sensor.yaml`` (``T_BS`` = ``T_body_sensor``, camera intrinsics and distortion,
IMU noise) is read by :func:`fusionkit.io.calibration.read_euroc_sensor_yaml`; ``frames()`` gives the
extrinsics under ``body_frame``.

Bad input: a csv row with the wrong number of columns or a non-number is an ``InputError`` naming the
file and line.  A NaN/infinite value, a time older than the previous row, or a missing or unreadable
image file is skipped with a warning and counted (``on_bad_record: skip``, the default; ``skipped``
holds the counts), or is an ``InputError`` naming file and line (``on_bad_record: error``).  The
ground-truth file is read whole when the folder is opened: a bad row in it is an ``InputError``.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import CameraFrame, ImuSample, PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.io.calibration import Calibration, load_yaml_file, read_euroc_sensor_yaml
from fusionkit.io.recording import RecordGuard
from fusionkit.io.trajectory import read_trajectory
from fusionkit.plugins.euroc.config import EurocConfig

log = logging.getLogger(__name__)

_TRUTH_DIR = "state_groundtruth_estimate0"
_POS_ONLY_COV = np.diag([0.0, 0.0, 0.0, np.inf, np.inf, np.inf])


@dataclass
class _Csv:
    path: Path
    t_ns: NDArray[np.int64]
    values: NDArray[np.float64] | list[str]
    lines: NDArray[np.int64]


def read_numeric_csv(path: Path, ncols: int, what: str) -> _Csv:
    """Rows of ``t_ns, v1..v(ncols-1)``; comments (#) and blank lines skipped; extra columns ignored."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    ts: list[int] = []
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split(",")
        if len(parts) < ncols:
            raise InputError(f"{path}:{lineno}: expected {ncols} columns ({what}), got {len(parts)}")
        try:
            ts.append(int(parts[0]))
            rows.append([float(v) for v in parts[1:ncols]])
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected an integer time in ns and numbers ({what}), "
                             f"got {s[:80]!r}") from None
        lines.append(lineno)
    vals = np.array(rows, dtype=float).reshape(-1, ncols - 1)
    return _Csv(path, np.array(ts, dtype=np.int64), vals, np.array(lines, dtype=np.int64))


def read_image_csv(path: Path) -> _Csv:
    """``t_ns, filename`` rows of a camera's ``data.csv``."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    ts: list[int] = []
    names: list[str] = []
    lines: list[int] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        if len(parts) != 2 or not parts[1]:
            raise InputError(f"{path}:{lineno}: expected 2 columns (timestamp [ns], filename), got {s[:80]!r}")
        try:
            ts.append(int(parts[0]))
        except ValueError:
            raise InputError(f"{path}:{lineno}: expected an integer time in ns, got {parts[0]!r}") from None
        names.append(parts[1])
        lines.append(lineno)
    return _Csv(path, np.array(ts, dtype=np.int64), names, np.array(lines, dtype=np.int64))


def _mav0(source: str | Path) -> Path | None:
    p = Path(source)
    if p.name == "mav0" and p.is_dir():
        return p
    if (p / "mav0").is_dir():
        return p / "mav0"
    return None


class EurocReader:
    """Reader protocol implementation for EuRoC / ASL folders."""

    reader_name: ClassVar[str] = "euroc"
    Config: ClassVar[type[EurocConfig]] = EurocConfig
    priority: ClassVar[int] = 10

    @classmethod
    def probe(cls, source: str) -> bool:
        mav0 = _mav0(source)
        return mav0 is not None and any((d / "sensor.yaml").is_file() for d in mav0.iterdir() if d.is_dir())

    def __init__(self, source: str, config: EurocConfig) -> None:
        mav0 = _mav0(source)
        if mav0 is None:
            raise InputError(f"{source}: not an EuRoC folder (expected a mav0/ folder inside it)")
        self.source = source
        self.root = mav0.parent
        self.mav0 = mav0
        self.config = config
        self.guard = RecordGuard(config.on_bad_record)
        self._calib = Calibration()
        self._imu_paths: dict[str, Path] = {}
        self._imu: dict[str, _Csv] = {}  # parsed on first use: opening a folder to read frames stays cheap
        self._cams: dict[str, _Csv] = {}
        self._kinds: dict[str, str] = {}
        for d in sorted(p for p in mav0.iterdir() if p.is_dir()):
            yaml_path = d / "sensor.yaml"
            if not yaml_path.is_file():
                continue
            self._calib = self._calib.merge(read_euroc_sensor_yaml(yaml_path, d.name, config.body_frame))
            meta = load_yaml_file(yaml_path)
            kind = str(meta.get("sensor_type", "")).lower() if isinstance(meta, Mapping) else ""
            self._kinds[d.name] = kind
            csv = d / "data.csv"
            if not csv.is_file():
                continue
            if kind == "imu":
                self._imu_paths[d.name] = csv
            elif kind == "camera":
                self._cams[d.name] = read_image_csv(csv)
        self._prefetchers: set[ThreadPoolExecutor] = set()
        self._truth: tuple[Path, Any] | None = None
        truth_path = None
        if config.truth_file is not None:
            truth_path = Path(config.truth_file)
            if not truth_path.is_absolute():
                truth_path = self.root / truth_path
            if not truth_path.is_file():
                raise InputError(f"{source}: input.params.truth_file {config.truth_file!r}: no such file")
        elif (mav0 / _TRUTH_DIR / "data.csv").is_file():
            truth_path = mav0 / _TRUTH_DIR / "data.csv"
        if truth_path is not None:
            self._truth = (truth_path, read_trajectory(truth_path))
        self._leica: _Csv | None = None
        if (mav0 / "leica0" / "data.csv").is_file():
            self._leica = read_numeric_csv(mav0 / "leica0" / "data.csv", 4, "timestamp [ns], p_xyz [m]")

    # -- protocol ----------------------------------------------------------------------------------

    def streams(self) -> Mapping[str, StreamInfo]:
        out: dict[str, StreamInfo] = {}
        for name in self._imu_paths:
            out[name] = StreamInfo(name, "imu", len(self._imu_csv(name).t_ns), name, description=f"{name}/data.csv")
        for name, csv in self._cams.items():
            out[name] = StreamInfo(name, "camera", len(csv.t_ns), name,
                                   description=f"{name}/data.csv + {name}/data/*.png, decoded lazily")
        if self._truth is not None:
            path, traj = self._truth
            out["truth"] = StreamInfo("truth", "pose", len(traj), self.config.body_frame, is_truth=True,
                                      description=f"ground truth ({path.name})")
        if self._leica is not None:
            out["leica0"] = StreamInfo("leica0", "pose", len(self._leica.t_ns), "leica0", is_truth=True,
                                       description="Leica prism position only (no rotation)")
        return out

    def span_ns(self) -> tuple[int, int] | None:
        imus = [self._imu_csv(n) for n in self._imu_paths]
        ts = [c.t_ns for c in (*imus, *self._cams.values()) if len(c.t_ns)]
        if not ts:
            return None
        return int(min(t.min() for t in ts)), int(max(t.max() for t in ts))

    def frames(self) -> list[tuple[str, str, Any]]:
        return list(self._calib.extrinsics)

    def calibration(self) -> Calibration:
        """Every sensor.yaml of the folder."""
        return self._calib

    def iter_stream(self, name: str) -> Iterator[Record]:
        if name in self._imu_paths:
            path = self._imu_paths[name]
            return self.guard.filter(name, self._imu_items(name), lambda line: f"{path}:{line}")
        if name in self._cams:
            return self.guard.filter(name, self._camera_items(name))
        if name == "truth" and self._truth is not None:
            tpath = self._truth[0]
            return self.guard.filter(name, self._truth_items(), lambda k: f"{tpath}: pose {k}")
        if name == "leica0" and self._leica is not None:
            lpath = self._leica.path
            return self.guard.filter(name, self._leica_items(), lambda line: f"{lpath}:{line}")
        raise InputError(f"{self.source}: no stream {name!r} (streams: {', '.join(self.streams()) or 'none'})")

    def close(self) -> None:
        """Stops the prefetch threads of streams still open (their frames decoded ahead are dropped)."""
        for pool in list(self._prefetchers):
            pool.shutdown(wait=True, cancel_futures=True)
        self._prefetchers.clear()

    # -- records -----------------------------------------------------------------------------------

    def _imu_csv(self, name: str) -> _Csv:
        if name not in self._imu:
            self._imu[name] = read_numeric_csv(self._imu_paths[name], 7,
                                               "timestamp [ns], w_xyz [rad/s], a_xyz [m/s^2]")
        return self._imu[name]

    def _imu_items(self, name: str) -> Iterator[tuple[int, Record]]:
        csv = self._imu_csv(name)
        vals = np.asarray(csv.values)
        gyro, acc = vals[:, 0:3], vals[:, 3:6]
        lines = csv.lines.tolist()
        t_ns = csv.t_ns.tolist()
        for k in range(len(t_ns)):
            yield (lines[k], ImuSample(t_ns[k], gyro[k], acc[k], name))

    def _camera_items(self, name: str) -> Iterator[tuple[str, Record]]:
        import cv2

        csv = self._cams[name]
        flag = {"unchanged": cv2.IMREAD_UNCHANGED, "grayscale": cv2.IMREAD_GRAYSCALE,
                "color": cv2.IMREAD_COLOR}[self.config.image_mode]
        folder = self.mav0 / name / "data"
        paths = [folder / str(v) for v in csv.values]
        images = (self._prefetched(name, paths, flag) if self.config.prefetch_frames > 0
                  else (cv2.imread(str(p), flag) for p in paths))
        for k, img in enumerate(images):
            path = paths[k]
            where = f"{csv.path}:{csv.lines[k]}"
            if img is None:
                self.guard.bad(name, "missing_image", where,
                               f"image {path.name} is missing or unreadable" if path.exists()
                               else f"image {path.name} is missing")
                continue
            yield (where, CameraFrame(int(csv.t_ns[k]), name, img, name))

    def _prefetched(self, name: str, paths: list[Path], flag: int) -> Iterator[Any]:
        """``cv2.imread(path, flag)`` of each path, in order, decoded up to ``prefetch_frames`` ahead by one
        worker thread; an exception of the decoder is raised here, in the consumer, at its frame."""
        import cv2

        def read(path: Path) -> Any:
            return cv2.imread(str(path), flag)

        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"euroc_prefetch_{name}")
        self._prefetchers.add(pool)
        ahead: deque[Future[Any]] = deque()
        todo = iter(paths)
        try:
            for p in todo:
                ahead.append(pool.submit(read, p))
                if len(ahead) >= self.config.prefetch_frames:
                    break
            while ahead:
                img = ahead.popleft().result()
                for p in todo:  # keep the queue full: one new frame per frame taken
                    ahead.append(pool.submit(read, p))
                    break
                yield img
        finally:  # exhausted, closed by the consumer (GeneratorExit) or failed: stop the worker
            pool.shutdown(wait=True, cancel_futures=True)
            self._prefetchers.discard(pool)

    def _truth_items(self) -> Iterator[tuple[int, Record]]:
        assert self._truth is not None
        traj = self._truth[1]
        c = self.config
        for k in range(len(traj)):
            yield (k, PoseEstimate(int(traj.t_ns[k]), traj.p_m[k], traj.quat_xyzw[k],
                                                     c.world_frame, c.body_frame))

    def _leica_items(self) -> Iterator[tuple[int, Record]]:
        assert self._leica is not None
        csv = self._leica
        vals = np.asarray(csv.values)
        q = np.array([0.0, 0.0, 0.0, 1.0])
        for k in range(len(csv.t_ns)):
            yield (int(csv.lines[k]),
                   PoseEstimate(int(csv.t_ns[k]), vals[k], q, self.config.world_frame, "leica0",
                                covariance=_POS_ONLY_COV, status="position_only"))

    # -- for tools ---------------------------------------------------------------------------------

    @property
    def skipped(self) -> dict[str, dict[str, int]]:
        """Records skipped so far, per stream and reason."""
        return self.guard.skipped
