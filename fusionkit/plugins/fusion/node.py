"""The ``fusion_ekf`` estimator node: IMU in, measurements on named ports, odom and map poses out."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.filters import chi2_gate
from fusionkit.core.filters.inertial import ImuNoise, exp_so3_fast
from fusionkit.core.filters.measurements import PoseMeasurement, VelocityMeasurement
from fusionkit.core.mapstore import MapSession, load_session, save_session
from fusionkit.core.node import NodeContext
from fusionkit.core.state import State, imu_state_layout
from fusionkit.core.types import ImuSample, PoseEstimate, Record, TwistEstimate, VelocitySync
from fusionkit.errors import ConfigError, FusionkitError
from fusionkit.plugins.fusion.aiding import OutputFrame, TiltMeasurement, heading_yaw, start_from_orientation
from fusionkit.plugins.fusion.config import FusionConfig, SourceConfig
from fusionkit.plugins.fusion.engine import FusionEngine, Measurement
from fusionkit.plugins.fusion.sources import Sources, extra_scale_blocks

F = NDArray[np.float64]


def tilt_from_gravity(f_mean: F) -> F:
    """``R_world_imu`` with zero yaw whose z axis is the measured up direction (specific force at rest)."""
    up = f_mean / np.linalg.norm(f_mean)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up, z)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.eye(3) if up[2] > 0 else np.diag([1.0, -1.0, -1.0])
    return exp_so3_fast(axis / s * np.arctan2(s, float(up @ z)))


def _yaw_only(R: F, yaw: float) -> F:
    """``R`` with its yaw (ZYX) replaced."""
    _, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return np.asarray(Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix())


class _Stillness:
    def __init__(self, window: int, accel_std: float, gyro_mean: float) -> None:
        self.acc: deque[float] = deque(maxlen=window)
        self.gyr: deque[float] = deque(maxlen=window)
        self.accel_std, self.gyro_mean = accel_std, gyro_mean

    def update(self, w: F, f: F) -> bool:
        self.acc.append(float(np.linalg.norm(f)))
        self.gyr.append(float(np.linalg.norm(w)))
        if len(self.acc) < (self.acc.maxlen or 0):
            return False
        return float(np.std(self.acc)) < self.accel_std and float(np.mean(self.gyr)) < self.gyro_mean


class FusionEkf:
    """Error-state EKF/UKF over position, velocity, orientation, IMU biases, visual scale and map frames.

    Inputs: ``imu`` and any number of measurement ports named ``pose*`` / ``gps*`` / ``twist*``, each
    described under ``sources`` (model, fused dimensions by name, noise, gate, timeout).  Outputs:
    ``odom`` (continuous) and ``map`` (takes every update), both with a 6x6 covariance; ``twist`` (body
    velocity and rate, body frame) and ``control`` (VelocitySync of the world velocity, for the dead
    reckoning's velocity sync).
    """

    plugin_name: ClassVar[str] = "fusion_ekf"
    kind: ClassVar[str] = "estimator"
    Config: ClassVar[type[FusionConfig]] = FusionConfig
    inputs: ClassVar[dict[str, str]] = {"imu": "imu", "pose*": "pose", "gps*": "gps", "twist*": "twist"}
    outputs: ClassVar[dict[str, str]] = {"odom": "pose", "map": "pose", "twist": "twist", "control": "control",
                                         "tracker_prior": "control"}

    def __init__(self, name: str, config: FusionConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.layout = imu_state_layout(config.max_visual_maps, extra_scale_blocks(config))
        self.noise = ImuNoise(config.accel_noise_density, config.gyro_noise_density, config.accel_random_walk,
                              config.gyro_random_walk, config.scale_random_walk,
                              saturated_rate_std=config.saturated_rate_std_rad_s,
                              degraded_rate_std=config.degraded_rate_std_rad_s,
                              degraded_accel_std=config.degraded_accel_std_m_s2)
        self.T_imu_sensor: dict[str, F] = {}
        for port, src in config.sources.items():
            self.T_imu_sensor[port] = self._extrinsic(port, src)
        session_in: MapSession | None = None
        if config.map_session_in is not None:
            session_in = load_session(config.map_session_in)  # InputError names file and key
        self.sources = Sources(name, config, ctx, self.layout, self.T_imu_sensor, session_in)
        self._out = None if config.output_frame is None else OutputFrame(
            self._lookup("output_frame", config.output_frame))
        io = config.imu_orientation
        self._orient_model: PoseMeasurement | TiltMeasurement | None = None
        if io is not None:  # roll and pitch alone: the tilt (analytic H, blind to yaw); else named angles
            self._orient_model = (TiltMeasurement(self.layout) if sorted(io.measures) == ["pitch", "roll"]
                                  else PoseMeasurement(self.layout, io.measures))
        self._orient_gate = None if io is None or io.gate_probability >= 1 else chi2_gate(
            len(io.measures), io.gate_probability)
        self._body_v: F | None = None  # latest body-frame velocity direction (IMU frame), for gps_track
        self.engine: FusionEngine | None = None
        self._static: list[tuple[F, F]] = []
        self._recent_f: deque[F] = deque(maxlen=50)
        self._track: list[tuple[int, F]] = []
        self._last_seen: dict[str, int] = {}
        self._timed_out: set[str] = set()
        self._warned: set[str] = set()
        self._avg: deque[tuple[F, F]] = deque(maxlen=config.imu_average_samples)
        self._raw: deque[F] = deque(maxlen=2)
        self._n_imu = 0
        self._still = _Stillness(config.zupt.window, config.zupt.accel_std_m_s2, config.zupt.gyro_rad_s)
        self._still_count = 0
        self._heading_known = True  #: False while a before_track start waits for the GPS heading
        self._zupt_model = VelocityMeasurement(self.layout, frame="world")

    # -- setup --------------------------------------------------------------------------------------
    def _extrinsic(self, port: str, src: SourceConfig) -> F:
        if src.sensor_frame is None:
            return np.eye(4)
        return self._lookup(f"sources.{port}.sensor_frame", src.sensor_frame)

    def _lookup(self, key: str, frame: str) -> F:
        try:
            T = np.asarray(self.ctx.tree.lookup(self.c.imu_frame, frame))
        except FusionkitError as exc:
            raise ConfigError(f"node {self.name!r}: {key}: {exc}") from None
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError(f"node {self.name!r}: {key}: T_{self.c.imu_frame}_{frame} is not a rigid "
                              "transform (its rotation is not a rotation)")
        return T

    def _warn_once(self, key: str, msg: str, *args: Any) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning(msg, *args)

    @property
    def _vmaps(self) -> dict[str, Any]:
        """The visual maps seen so far, by frame_id (experiments read it)."""
        return self.sources.vmaps

    # -- initialisation -----------------------------------------------------------------------------
    def _P0(self) -> F:
        ic = self.c.init
        lay = self.layout
        P = np.zeros((lay.size, lay.size))

        def put(name: str, var: list[float]) -> None:
            sl = lay.slice(name)
            P[sl, sl] = np.diag(var)

        put("p", [ic.position_std_m**2] * 3)
        put("v", [ic.velocity_std_m_s**2] * 3)
        put("R", [ic.tilt_std_rad**2] * 2 + [ic.yaw_std_rad**2])
        put("ba", [ic.accel_bias_std_m_s2**2] * 3)
        put("bg", [ic.gyro_bias_std_rad_s**2] * 3)
        put("scale", [ic.scale_std**2])
        for b in extra_scale_blocks(self.c):  # per_map_scale: each map's own
            put(b.name, [ic.scale_std**2])
        for i in range(self.c.max_visual_maps):
            put(f"vmap{i}", [1.0] * 6)  # replaced when the map's first pose arrives
        return P

    def _start(self, t_ns: int, x0: State) -> None:
        x0["scale"] = [self.c.init.scale]
        for b in extra_scale_blocks(self.c):
            x0[b.name] = [self.c.init.scale]
        self._heading_known = True
        if self.engine is not None:  # the heading found after an IMU start (before_track): a new start
            self._restart(t_ns, x0)
            return
        self.engine = FusionEngine(self.c.filter, x0, self._P0(), self.noise, self.c.gravity_m_s2,
                                   int(self.c.max_lag_s * 1e9), t0_ns=t_ns)
        self.sources.engine = self.engine
        for port in self.c.sources:
            self._last_seen[port] = t_ns
        self.ctx.log.info("started at t_ns=%d (%s)", t_ns, self.c.init.mode)

    def _restart(self, t_ns: int, x0: State) -> None:
        """Set position, velocity and attitude (and a fresh covariance) at ``t_ns``, keeping the biases the
        filter has learnt: an init-only measurement, so that a later replay keeps it in order.  The odom
        output integrates only predictions, so it does not jump."""
        assert self.engine is not None
        P0 = self._P0()

        def apply(flt: Any, z: Any) -> None:
            x = x0.copy()
            x["ba"], x["bg"] = flt.x["ba"], flt.x["bg"]
            flt.x, flt.P = x, P0.copy()

        m = Measurement("heading_found", self._zupt_model, None, np.zeros((0, 0)), None, on_apply=apply,
                        init_only=True)
        self.engine.measure(t_ns, m)
        self.ctx.count("heading_found")
        self.ctx.log.info("heading found at t_ns=%d: state set from the GPS track (map output jumps, odom not)", t_ns)

    def _imu_start_before_track(self, rec: ImuSample) -> None:
        """gps_track with before_track: start from the IMU alone, heading unknown."""
        bt = self.c.init.before_track
        assert bt is not None
        self._static.append((rec.gyro_rad_s, rec.accel_m_s2))
        if len(self._static) < self.c.init.static_samples:
            return
        f = np.mean([s[1] for s in self._static], axis=0)
        self._static.clear()
        self._start(rec.t_ns, State(self.layout, {"R": tilt_from_gravity(f)}))
        self._heading_known = False
        assert self.engine is not None
        P = self.engine.flt.P.copy()
        ip, iv, iR = self.layout.slice("p"), self.layout.slice("v"), self.layout.slice("R")
        P[ip, ip] = np.eye(3) * bt.position_std_m**2
        P[iv, iv] = np.eye(3) * bt.velocity_std_m_s**2
        P[iR.start + 2, iR.start + 2] = bt.yaw_std_rad**2
        self.engine.flt.P = P
        self.ctx.log.info("started from the IMU before the GPS heading (yaw sigma %.2f rad)", bt.yaw_std_rad)

    def _static_init(self, rec: ImuSample) -> None:
        self._static.append((rec.gyro_rad_s, rec.accel_m_s2))
        if len(self._static) < self.c.init.static_samples:
            return
        w = np.mean([s[0] for s in self._static], axis=0)
        f = np.mean([s[1] for s in self._static], axis=0)
        x0 = State(self.layout, {"R": exp_so3_fast(np.array([0.0, 0.0, self.c.init.yaw_rad])) @ tilt_from_gravity(f),
                                 "bg": w})
        self._static.clear()
        self._start(rec.t_ns, x0)

    def _track_init(self, t_ns: int, p: F) -> None:
        self._track.append((t_ns, p))
        t1, p1 = self._track[0]
        if np.linalg.norm(p - p1) < self.c.init.min_track_m or not self._recent_f:
            return
        v = (p - p1) / ((t_ns - t1) * 1e-9)
        f = np.mean(np.array(self._recent_f), axis=0)
        heading = float(np.arctan2(v[1], v[0]))
        # the body's direction of travel: the latest body-frame velocity, else the output frame's x axis
        # (base_link x is forward, REP-103), else the IMU's x axis
        fwd = self._body_v if self._body_v is not None else (None if self._out is None else self._out.R_io[:, 0])
        R = (_yaw_only(tilt_from_gravity(f), heading) if fwd is None
             else heading_yaw(tilt_from_gravity(f), fwd, heading))
        self._start(t_ns, State(self.layout, {"p": p, "v": v, "R": R}))
        self._track.clear()

    # -- records ------------------------------------------------------------------------------------
    def process(self, port: str, record: Record) -> None:
        if port == "imu":
            if isinstance(record, ImuSample):
                self._imu(record)
            return
        src = self.c.sources.get(port)
        if src is None:
            self.ctx.count(f"{port}_unconfigured")
            self._warn_once(port, "port %r has no entry under sources; its records are ignored", port)
            return
        if src.model == "velocity" and src.velocity_frame == "body" and isinstance(record, TwistEstimate):
            v_i = self.T_imu_sensor[port][:3, :3] @ np.asarray(record.linear_m_s, dtype=float)
            if float(np.linalg.norm(v_i)) > 0.1:  # direction of travel in the IMU frame, for gps_track
                self._body_v = v_i / float(np.linalg.norm(v_i))
        if self.engine is not None:
            if port in self._timed_out:
                self._timed_out.discard(port)
                self.ctx.log.info("source %r is back at t_ns=%d", port, record.t_ns)
            self._last_seen[port] = max(record.t_ns, self._last_seen.get(port, record.t_ns))
        if self.engine is None or not self._heading_known:
            if self.c.init.mode == "gps_track" and port == self.c.init.gps_source:
                meas = self.sources.measurement(port, src, record)
                axes = list(getattr(meas[1].model, "axes", [])) if meas is not None else []
                if meas is not None and {0, 1} <= set(axes):  # east and north at least (z 0 if not given)
                    p = np.zeros(3)
                    p[axes] = np.asarray(meas[1].z, dtype=float)
                    self._track_init(meas[0], p)
                self.ctx.count("gps_track_fixes")
                return
            if self.engine is None:
                self.ctx.count("measurements_before_start")
                return
            if src.model in ("gps", "position"):  # world positions wait for the heading
                self.ctx.count("measurements_before_heading")
                return
        meas = self.sources.measurement(port, src, record)
        if meas is None:
            return
        t_ns, m = meas
        if self.sources.rejections.get(port, 0) >= src.max_consecutive_rejections and m.gate is not None:
            m.gate = None
            self.ctx.count(f"{port}_gate_overrides")
        result = self.engine.measure(t_ns, m)
        self.ctx.count(f"{port}_{result}")
        self.sources.rejections[port] = self.sources.rejections.get(port, 0) + 1 if result == "rejected" else 0
        if result == "too_old":
            self._warn_once(f"{port}:old", "source %r: measurement older than max_lag_s dropped", port)
        if src.model == "visual_pose" and self.c.map_rescale is not None and result == "accepted":
            rescale = self.sources.map_rescale(t_ns)
            if rescale is not None:  # the tracker's map becomes metric (feedback, delivered before its next frame)
                self.ctx.emit("tracker_prior", rescale)

    def _imu(self, rec: ImuSample) -> None:
        self._recent_f.append(rec.accel_m_s2)
        if self.engine is None:
            if self.c.init.mode == "static":
                self._static_init(rec)
                return
            if self.c.init.mode == "gps_track" and self.c.init.before_track is not None:
                self._imu_start_before_track(rec)
                if self.engine is None:
                    return
            if self.c.init.mode != "imu_orientation" or rec.orientation_quat_xyzw is None:
                return
            p0, R0 = start_from_orientation(rec.orientation_quat_xyzw,
                                            np.eye(4) if self._out is None else self._lookup(
                                                "output_frame", str(self.c.output_frame)))
            self._start(rec.t_ns, State(self.layout, {"p": p0, "R": R0}))
        eng = self.engine
        assert eng is not None
        gyro, accel = rec.gyro_rad_s, rec.accel_m_s2
        if self.c.imu_average_samples > 1:
            self._avg.append((gyro, accel))
            gyro = np.mean([a[0] for a in self._avg], axis=0)
            accel = np.mean([a[1] for a in self._avg], axis=0)
        lim = self.c.gyro_limit_rad_s
        saturated = lim is not None and bool(np.any(np.abs(rec.gyro_rad_s) >= 0.99 * lim))
        if saturated:
            self.ctx.count("gyro_saturated_samples")
        degraded = False
        raw = np.concatenate([rec.gyro_rad_s, rec.accel_m_s2])
        tol = self.c.interpolated_imu_tolerance
        if tol is not None and len(self._raw) == 2:
            degraded = bool(np.max(np.abs(raw - 2 * self._raw[1] + self._raw[0])) < tol)
            if degraded:
                self.ctx.count("imu_interpolated_samples")
        self._raw.append(raw)
        self.sources.imu(rec.t_ns, rec.gyro_rad_s, rec.accel_m_s2)
        if eng.imu(rec.t_ns, gyro, accel, saturated, degraded) == "too_old":
            self.ctx.count("imu_too_old")
            return
        if self._orient_model is not None and rec.orientation_quat_xyzw is not None:
            self._fuse_orientation(eng, rec)
        if self.c.zupt.enabled:
            bg, ba = eng.flt.x["bg"], eng.flt.x["ba"]
            if self._still.update(rec.gyro_rad_s - bg, rec.accel_m_s2 - ba):
                self._still_count += 1
                if self._still_count % self.c.zupt.every == 0:
                    Rz = np.eye(3) * self.c.zupt.velocity_std_m_s**2
                    eng.measure(rec.t_ns, Measurement("zupt", self._zupt_model, np.zeros(3), Rz, None))
                    self.ctx.count("zupt_updates")
            else:
                self._still_count = 0
        self._n_imu += 1
        every = self.c.tracker_prior_every
        if every is not None and self._n_imu % every == 0 and self.sources.prior_map is not None:
            prior = self.sources.tracker_prior(rec.t_ns)
            if prior is not None:
                self.ctx.emit("tracker_prior", prior)
        if self._n_imu % self.c.output_decimation == 0:
            self._check_timeouts(rec.t_ns)
            self._emit(rec.t_ns)

    def _fuse_orientation(self, eng: FusionEngine, rec: ImuSample) -> None:
        """The sample's own attitude (``R_world_imu``) as a measurement of the orientation."""
        io = self.c.imu_orientation
        assert io is not None and self._orient_model is not None and rec.orientation_quat_xyzw is not None
        if self._n_imu % io.every:
            return
        gate = self._orient_gate
        if self.sources.rejections.get("imu_orientation", 0) >= io.max_consecutive_rejections and gate is not None:
            gate = None
            self.ctx.count("imu_orientation_gate_overrides")
        R_meas = Rotation.from_quat(rec.orientation_quat_xyzw).as_matrix()
        z = R_meas if isinstance(self._orient_model, TiltMeasurement) else (np.zeros(3), R_meas)
        m = Measurement("imu_orientation", self._orient_model, z, np.eye(len(io.measures)) * io.rotation_std_rad**2,
                        gate)
        result = eng.measure(rec.t_ns, m)
        self.ctx.count(f"imu_orientation_{result}")
        self.sources.rejections["imu_orientation"] = (self.sources.rejections.get("imu_orientation", 0) + 1
                                               if result == "rejected" else 0)

    # -- outputs ------------------------------------------------------------------------------------
    def _check_timeouts(self, t_ns: int) -> None:
        for port, src in self.c.sources.items():
            if port in self._timed_out:
                continue
            if t_ns - self._last_seen.get(port, t_ns) > src.timeout_s * 1e9:
                self._timed_out.add(port)
                self.ctx.count(f"{port}_timeouts")
                self.ctx.log.warning("source %r silent for more than %.2f s at t_ns=%d: predicting only",
                                     port, src.timeout_s, t_ns)

    def _emit(self, t_ns: int) -> None:
        eng = self.engine
        assert eng is not None
        x = eng.flt.x
        cov = eng.pose_covariance()
        if not self.c.sources:
            status = "imu_only"
        elif len(self._timed_out) == len(self.c.sources):
            status = "predict_only"
        else:
            status = "ok"
        p_map, R_map, p_odom, R_odom, cov_odom = x["p"].copy(), x["R"], eng.odom_p.copy(), eng.odom_R, cov.copy()
        if self._out is not None:  # the output frame's pose instead of the IMU's
            p_map, R_map = self._out.pose(p_map, R_map)
            p_odom, R_odom = self._out.pose(p_odom, R_odom)
            cov, cov_odom = self._out.covariance(x["R"], cov), self._out.covariance(eng.odom_R, cov)
        q_map = Rotation.from_matrix(R_map).as_quat()
        q_odom = Rotation.from_matrix(R_odom).as_quat()
        self.ctx.emit("odom", PoseEstimate(t_ns, p_odom, q_odom, self.c.odom_frame, self.c.body_frame,
                                           cov_odom, status))
        self.ctx.emit("map", PoseEstimate(t_ns, p_map, q_map, self.c.map_frame, self.c.body_frame,
                                          cov, status))
        # the body's velocity and rate in the body frame (ROS twist convention), and the world velocity
        # as a VelocitySync for the dead reckoning (a control stream may feed back upstream)
        lay = self.layout
        iv = lay.slice("v")
        P_v = np.asarray(eng.flt.P[iv, iv])
        Rt = x["R"].T
        w = (eng.u.gyro_rad_s - x["bg"]) if eng.u is not None else np.zeros(3)
        cov_tw = np.zeros((6, 6))
        cov_tw[:3, :3] = Rt @ P_v @ Rt.T
        ig = lay.slice("bg")
        cov_tw[3:, 3:] = np.asarray(eng.flt.P[ig, ig]) + np.eye(3) * self.c.gyro_noise_density**2
        self.ctx.emit("twist", TwistEstimate(t_ns, Rt @ x["v"], w, self.c.body_frame, self.c.body_frame, cov_tw))
        self.ctx.emit("control", VelocitySync(t_ns, x["v"].copy(), P_v.copy(), self.c.map_frame))

    def close(self) -> None:
        if self.engine is None:
            self.ctx.log.warning("closed before the filter started (no static start / no GPS track)")
            return
        x = self.engine.flt.x
        st = self.engine.stats
        self.ctx.count("updates_accepted", st.accepted)
        self.ctx.count("updates_rejected", st.rejected)
        self.ctx.count("replays", st.replayed)
        scales = ", ".join(f"{fid} {float(x[vm.scale_block][0]):.5f}" for fid, vm in self._vmaps.items())
        self.ctx.log.info("end: scale %.5f visual units per m (maps: %s), ba %s, bg %s", float(x["scale"][0]),
                          scales or "none", np.round(x["ba"], 4), np.round(x["bg"], 5))
        if self.c.map_session_out and self.ctx.output_dir is not None and self._vmaps:
            path = Path(self.ctx.output_dir) / "map_session.json"
            save_session(path, self.sources.session())
            self.ctx.log.info("map session written to %s", path)
