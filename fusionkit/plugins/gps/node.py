"""The ``gps`` source: NavSatFix-like fixes in, gated ENU position measurements out.

Each accepted fix becomes a ``PoseEstimate`` of the antenna in the ENU frame with status
``position_only``: ``p_m`` is the position, the orientation is identity and unknown (its covariance
block is 1e6 rad^2 on the diagonal, the ROS convention for "not measured"), the position block is the
fix's ENU covariance (or the configured defaults).

What is not passed on, counted in run.json under the name given: fixes with a status below
``min_status`` (``no_fix``), with NaN/infinite coordinates or covariance (``invalid_fixes``), with a
time that does not increase (``time_backwards``), and those the Mahalanobis gate rejects
(``rejected_outliers``).  ``fix_lost`` counts losses of fix (no good fix for ``fix_timeout_s``, or a
no-fix status after good ones); ``track_restarts`` the times the gate's track started over.

With odometry poses on the optional ``odom`` port, the node pairs each accepted fix with the
odometry position at its time and, once both tracks span ``align_min_travel_m``, estimates
``T_enu_odom`` (yaw + translation) and publishes it in the transform tree as the static transform
``enu_frame -> odom frame`` (counted as ``enu_alignments``), so maps can be staked to the earth.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from fusionkit.core.node import NodeContext
from fusionkit.core.types import GpsFix, PoseEstimate, Record
from fusionkit.plugins.gps.config import GpsConfig
from fusionkit.plugins.gps.gate import PositionGate
from fusionkit.plugins.gps.geo import EnuFrame, OdomEnuAlignment, align_odom_to_enu

_UNKNOWN_ROT_VAR = 1e6
_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


class GpsSource:
    """Converts fixes to a local ENU frame, gates outliers, optionally aligns odometry to ENU."""

    plugin_name: ClassVar[str] = "gps"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[GpsConfig]] = GpsConfig
    inputs: ClassVar[dict[str, str]] = {"gps": "gps", "odom": "pose"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("odom",)
    outputs: ClassVar[dict[str, str]] = {"position": "pose"}

    def __init__(self, name: str, config: GpsConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.enu: EnuFrame | None = None
        if config.datum_latitude_deg is not None:
            assert config.datum_longitude_deg is not None and config.datum_altitude_m is not None
            self.enu = EnuFrame(config.datum_latitude_deg, config.datum_longitude_deg, config.datum_altitude_m)
        self.gate = PositionGate(config.gate_probability, config.accel_sigma_m_s2)
        self._R_default = np.diag([config.default_sigma_horizontal_m**2] * 2 + [config.default_sigma_vertical_m**2])
        self._t_last: int | None = None
        self._t_good: int | None = None
        self._have_fix = False
        self._rejections = 0
        self._warned: set[str] = set()
        self._odom: list[tuple[int, np.ndarray]] = []
        self._odom_frame: str | None = None
        self._pairs: list[tuple[np.ndarray, np.ndarray]] = []
        self.alignment: OdomEnuAlignment | None = None

    def process(self, port: str, record: Record) -> None:
        if port == "odom":
            if isinstance(record, PoseEstimate) and self.alignment is None and np.all(np.isfinite(record.p_m)):
                self._odom.append((record.t_ns, np.asarray(record.p_m, dtype=float)))
                self._odom_frame = record.frame_id
                if len(self._odom) > 4096:
                    del self._odom[:2048]
            return
        if not isinstance(record, GpsFix):
            self._count_warn("unexpected_records", f"ignoring a {type(record).__name__} on port {port!r}")
            return
        self._fix(record)

    def _fix(self, fix: GpsFix) -> None:
        c = self.c
        t = fix.t_ns
        if self._t_last is not None and t <= self._t_last:
            self._count_warn("time_backwards", f"skipping fixes whose time does not increase (t_ns={t})")
            return
        self._t_last = t
        if fix.status < c.min_status:
            self._count_warn("no_fix", f"ignoring fixes with status {fix.status} < min_status {c.min_status}")
            if self._have_fix:
                self._lose_fix(t, "status")
            return
        coords = np.array([fix.latitude_deg, fix.longitude_deg, fix.altitude_m], dtype=float)
        R = self._R_default if fix.covariance_enu_m2 is None else np.asarray(fix.covariance_enu_m2, dtype=float)
        if (not np.all(np.isfinite(coords)) or R.shape != (3, 3) or not np.all(np.isfinite(R))
                or abs(coords[0]) > 90.0):
            self._count_warn("invalid_fixes", f"skipping fixes with NaN/infinite/out-of-range values (t_ns={t})")
            return
        if self._have_fix and self._t_good is not None and (t - self._t_good) * 1e-9 > c.fix_timeout_s:
            self._lose_fix(t, "timeout")
        if self.enu is None:
            self.enu = EnuFrame(float(coords[0]), float(coords[1]), float(coords[2]))
            self.ctx.log.info("%s: ENU datum at the first good fix: %.7f, %.7f, %.2f m", self.name, *coords)
        z = self.enu.from_geodetic(coords[0], coords[1], coords[2])
        ok, d2 = self.gate.check(t, z, R)
        if not ok:
            self._rejections += 1
            self._count_warn("rejected_outliers", f"rejecting a fix {np.sqrt(d2):.1f} sigma from the track "
                                                  f"(t_ns={t})")
            if self._rejections >= c.max_consecutive_rejections:
                self.ctx.count("track_restarts")
                self.gate.kf = None
                self._rejections = 0
            return
        self._rejections = 0
        self._have_fix = True
        self._t_good = t
        cov = np.zeros((6, 6))
        cov[:3, :3] = R
        cov[3:, 3:] = np.eye(3) * _UNKNOWN_ROT_VAR
        self.ctx.emit("position", PoseEstimate(t, z, _IDENTITY_Q.copy(), c.enu_frame, c.antenna_frame, cov,
                                               "position_only"))
        self._pair(t, z)

    def _lose_fix(self, t: int, why: str) -> None:
        self._have_fix = False
        self.ctx.count("fix_lost")
        if why == "timeout":
            self.gate.kf = None  # the old track says nothing about where we are now
            self.ctx.count("track_restarts")

    def _pair(self, t: int, z: np.ndarray) -> None:
        if self.alignment is not None or len(self._odom) < 2:
            return
        ts = np.array([o[0] for o in self._odom])
        if not ts[0] <= t <= ts[-1] + 200_000_000:
            return
        P = np.array([o[1] for o in self._odom])
        p = np.array([np.interp(t, ts, P[:, i]) for i in range(3)])
        self._pairs.append((p, z))
        try:
            al = align_odom_to_enu([q[0] for q in self._pairs], [q[1] for q in self._pairs],
                                   min_travel_m=self.c.align_min_travel_m)
        except ValueError:
            return
        self.alignment = al
        odom_frame = self._odom_frame or "odom"
        try:
            self.ctx.tree.set_static(self.c.enu_frame, odom_frame, al.T_enu_odom)
        except Exception as exc:  # e.g. the tree already links the two frames another way
            self.ctx.log.warning("%s: cannot add %s -> %s to the transform tree: %s", self.name,
                                 self.c.enu_frame, odom_frame, exc)
        self.ctx.count("enu_alignments")
        self.ctx.log.info("%s: %s -> %s: yaw %.2f deg, fit RMS %.2f m over %d fixes", self.name,
                          self.c.enu_frame, odom_frame, np.degrees(al.yaw_rad), al.rms_m, al.n)

    def _count_warn(self, key: str, message: str) -> None:
        self.ctx.count(key)
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning("%s: %s (counted as %s)", self.name, message, key)

    def close(self) -> None:
        pass
