"""The ``carmen`` reader: a CARMEN log as LaserScan records plus the log's poses.

Streams:

* ``laser``: :class:`~fusionkit.core.types.LaserScan` from the FLASER (or ROBOTLASER1) lines.  Ranges
  at the sensor maximum (no return) become ``+inf``, as ROS does.
* ``scan_pose``: :class:`~fusionkit.core.types.PoseEstimate`, the robot pose stored with each scan
  (z = 0, yaw only), at the scan's time.
* ``odom``: the ODOM lines' poses; lines with a zero or backward timestamp are dropped (counted in
  :attr:`CarmenReader.stats`).

In "corrected" logs (the Radish / ple convention; ``poses: auto`` keys on the file name) both pose
streams are SLAM-corrected references, not odometry: they are marked ``is_truth`` so that estimators
never see them.  Laser times that step backwards are nudged forward by 1 us, keeping the scans in file
(path) order; a log whose times are unusable (CSAIL: only two distinct values) is timed by scan index.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fusionkit.core.node import StreamInfo
from fusionkit.core.types import LaserScan, PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.plugins.carmen.config import CarmenConfig
from fusionkit.plugins.carmen.logfile import CarmenLog, LaserLine, is_carmen_log, parse_carmen_log

__all__ = ["CarmenReader"]

log = logging.getLogger(__name__)

_NUDGE_NS = 1000  # a backward laser time is moved to 1 us after the previous scan


def _yaw_quat(theta: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(theta / 2.0), np.cos(theta / 2.0)])


class CarmenReader:
    """Reader protocol implementation for CARMEN ``.log`` / ``.log.gz`` files."""

    reader_name: ClassVar[str] = "carmen"
    Config: ClassVar[type[CarmenConfig]] = CarmenConfig
    priority: ClassVar[int] = 0

    @classmethod
    def probe(cls, source: str) -> bool:
        return is_carmen_log(source)

    def __init__(self, source: str, config: CarmenConfig) -> None:
        self.source = source
        self.c = config
        self.path = Path(source)
        self._log: CarmenLog = parse_carmen_log(self.path)
        lg = self._log
        if config.laser_message == "auto":
            self.laser_message = "FLASER" if lg.flaser else "ROBOTLASER1"
        else:
            self.laser_message = config.laser_message
        self._scans: list[LaserLine] = lg.flaser if self.laser_message == "FLASER" else lg.robotlaser
        if not self._scans:
            raise InputError(f"{source}: input.params.laser_message is {self.laser_message!r} but the log has no "
                             f"{self.laser_message} line (it has {dict(lg.line_counts)})")
        if config.poses == "auto":
            self.poses_are_truth = "corrected" in self.path.name.lower()
        else:
            self.poses_are_truth = config.poses == "truth"
        self.stats: dict[str, int] = {"malformed_lines": lg.malformed}
        self._scan_t_ns, self.timestamps = self._scan_times()
        self._odom_t_ns, self._odom_keep = self._odom_times()

    # -- timing ---------------------------------------------------------------------------------------

    def _raw_times(self, lines: list[Any]) -> np.ndarray:
        attr = "t_ipc_s" if self.c.timestamp == "ipc" else "t_logger_s"
        return np.array([getattr(ln, attr) for ln in lines], dtype=np.float64)

    def _scan_times(self) -> tuple[np.ndarray, str]:
        t = self._raw_times(self._scans)
        mode = self.c.timestamps
        if mode == "auto":
            distinct = len(np.unique(t))
            mode = "index" if distinct < 0.5 * len(t) else "log"
            if mode == "index":
                log.warning("%s: only %d distinct times among %d scans; timing the scans by index, %.3f s apart "
                            "(input.params.timestamps)", self.source, distinct, len(t), self.c.index_period_s)
        if mode == "index":
            return np.round(np.arange(len(t)) * self.c.index_period_s * 1e9).astype(np.int64), "index"
        t_ns = np.round(t * 1e9).astype(np.int64)
        nudged = 0
        for k in range(1, len(t_ns)):
            if t_ns[k] <= t_ns[k - 1]:
                t_ns[k] = t_ns[k - 1] + _NUDGE_NS
                nudged += 1
        if nudged:
            log.warning("%s: %d scan time(s) step backwards; kept in file order, moved 1 us after the scan before",
                        self.source, nudged)
        self.stats["scan_times_nudged"] = nudged
        return t_ns, "log"

    def _odom_times(self) -> tuple[np.ndarray, np.ndarray]:
        odom = self._log.odom
        if not odom:
            return np.zeros(0, np.int64), np.zeros(0, bool)
        if self.timestamps == "index":
            # place each ODOM line between the scans around it in the file
            scan_lines = np.array([s.line_no for s in self._scans])
            od_lines = np.array([o.line_no for o in odom])
            after = np.searchsorted(scan_lines, od_lines) - 1  # index of the scan before, -1 if none
            period = self.c.index_period_s * 1e9
            t = np.empty(len(odom))
            for k in np.unique(after):
                sel = np.flatnonzero(after == k)
                frac = (np.arange(len(sel)) + 1) / (len(sel) + 1)
                t[sel] = (k + frac) * period
            return np.round(t).astype(np.int64), np.ones(len(odom), bool)
        t_ns = np.round(self._raw_times(odom) * 1e9).astype(np.int64)
        keep = np.zeros(len(odom), bool)
        last = -1
        for k, tk in enumerate(t_ns):
            if tk > 0 and tk > last:
                keep[k] = True
                last = int(tk)
        dropped = int(len(odom) - keep.sum())
        self.stats["odom_dropped"] = dropped
        if dropped:
            log.info("%s: %d ODOM line(s) with a zero or backward time dropped", self.source, dropped)
        return t_ns, keep

    # -- protocol -------------------------------------------------------------------------------------

    def streams(self) -> Mapping[str, StreamInfo]:
        role = "corrected reference" if self.poses_are_truth else "odometry"
        n_beams = sorted({len(s.ranges_m) for s in self._scans})
        out = {
            "laser": StreamInfo("laser", "laser", len(self._scans), self.c.laser_frame,
                                description=f"{self.laser_message} scans, {'/'.join(map(str, n_beams))} beams"),
            "scan_pose": StreamInfo("scan_pose", "pose", len(self._scans), self.c.body_frame,
                                    is_truth=self.poses_are_truth,
                                    description=f"robot pose stored with each scan ({role})"),
        }
        if self._log.odom:
            out["odom"] = StreamInfo("odom", "pose", int(self._odom_keep.sum()), self.c.body_frame,
                                     is_truth=self.poses_are_truth, description=f"ODOM lines ({role})")
        return out

    def span_ns(self) -> tuple[int, int]:
        return int(self._scan_t_ns[0]), int(self._scan_t_ns[-1])

    def frames(self) -> list[tuple[str, str, Any]]:
        T = np.eye(4)
        first = self._scans[0]
        if first.laser_pose_xyt is not None:
            dx, dy = first.laser_pose_xyt[:2] - first.pose_xyt[:2]
            th = first.pose_xyt[2]
            c, s = np.cos(th), np.sin(th)
            dth = first.laser_pose_xyt[2] - th
            T[:2, 3] = [c * dx + s * dy, -s * dx + c * dy]
            T[:2, :2] = [[np.cos(dth), -np.sin(dth)], [np.sin(dth), np.cos(dth)]]
        else:
            try:
                T[0, 3] = float(self._log.params.get("robot_frontlaser_offset", 0.0))
            except ValueError:
                log.warning("%s: PARAM robot_frontlaser_offset is not a number; using 0", self.source)
        return [(self.c.body_frame, self.c.laser_frame, T)]

    def iter_stream(self, name: str) -> Iterator[Record]:
        if name == "laser":
            return self._laser()
        if name == "scan_pose":
            return self._scan_poses()
        if name == "odom" and self._log.odom:
            return self._odom()
        raise InputError(f"{self.source}: no stream {name!r} (streams: {', '.join(self.streams())})")

    def _laser_geometry(self, line: LaserLine) -> tuple[float, float, float]:
        n = len(line.ranges_m)
        if line.angle_min_rad is not None and line.angle_increment_rad is not None:
            rmax = min(line.max_range_m or self.c.no_return_m, self.c.no_return_m)
            return line.angle_min_rad, line.angle_increment_rad, rmax
        fov = np.deg2rad(self.c.flaser_fov_deg)
        ends = self.c.flaser_endpoints
        if ends == "auto":
            ends = "inclusive" if n % 2 == 1 else "exclusive"
        inc = fov / max(n - 1, 1) if ends == "inclusive" else fov / max(n, 1)
        return -fov / 2.0, float(inc), self.c.no_return_m

    def _laser(self) -> Iterator[Record]:
        c = self.c
        for line, t in zip(self._scans, self._scan_t_ns, strict=True):
            a0, inc, rmax = self._laser_geometry(line)
            r = line.ranges_m.copy()
            r[r >= rmax] = np.inf
            yield LaserScan(int(t), a0, inc, r, c.min_range_m, rmax, c.laser_frame)

    def _scan_poses(self) -> Iterator[Record]:
        c = self.c
        for line, t in zip(self._scans, self._scan_t_ns, strict=True):
            x, y, th = line.pose_xyt
            yield PoseEstimate(int(t), np.array([x, y, 0.0]), _yaw_quat(th), c.world_frame, c.body_frame)

    def _odom(self) -> Iterator[Record]:
        c = self.c
        for line, t, keep in zip(self._log.odom, self._odom_t_ns, self._odom_keep, strict=True):
            if keep:
                x, y, th = line.pose_xyt
                yield PoseEstimate(int(t), np.array([x, y, 0.0]), _yaw_quat(th), c.world_frame, c.body_frame)

    def close(self) -> None:
        pass
