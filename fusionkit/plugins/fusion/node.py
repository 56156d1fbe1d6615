"""The ``fusion_ekf`` estimator node: IMU in, measurements on named ports, odom and map poses out."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.filters import Filter, chi2_gate
from fusionkit.core.filters.base import initialize_block
from fusionkit.core.filters.inertial import ImuNoise, exp_so3_fast
from fusionkit.core.filters.measurements import (
    PoseMeasurement,
    PositionMeasurement,
    VelocityMeasurement,
    VisualPoseMeasurement,
    VisualVelocityMeasurement,
)
from fusionkit.core.mapstore import MapSession, MapTie, load_session, save_session
from fusionkit.core.node import NodeContext
from fusionkit.core.state import State, imu_state_layout
from fusionkit.core.types import GpsFix, ImuSample, PoseEstimate, PosePrior, Record, TwistEstimate, VelocitySync
from fusionkit.errors import ConfigError, FusionkitError
from fusionkit.plugins.fusion.aiding import (
    OutputFrame,
    TiltMeasurement,
    heading_yaw,
    start_from_orientation,
    velocity_at_imu,
)
from fusionkit.plugins.fusion.config import FusionConfig, SourceConfig
from fusionkit.plugins.fusion.engine import FusionEngine, Measurement
from fusionkit.plugins.fusion.geodesy import EnuOrigin

F = NDArray[np.float64]

_ROT = ("roll", "pitch", "yaw")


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


@dataclass
class _VisualMap:
    """A tracker map tied to the world: its state block, its origin (first position, visual units) and
    recent positions for the stillness check."""

    block: str
    origin: F
    window: deque[tuple[int, F]]
    keyframes: list[F] = field(default_factory=list)  #: raw tracker positions, every 10th pose
    n: int = 0
    anchor_t_ns: int = 0  #: when the map frame was last tied to the world (``reanchor_s``)
    last_t_ns: int = 0  #: the map's latest pose
    last_R: F | None = None  #: the map's latest camera rotation (R_vmap_cam)
    turned_rad: float = 0.0  #: the camera's rotation since the last anchor, rad
    scale_var_rel: float = 0.0  #: relative scale variance to add with the next fused pose (turns)
    after_turn: bool = False  #: poses were skipped in a fast turn: tie again at the next one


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
        self.layout = imu_state_layout(config.max_visual_maps)
        self.noise = ImuNoise(config.accel_noise_density, config.gyro_noise_density, config.accel_random_walk,
                              config.gyro_random_walk, config.scale_random_walk,
                              saturated_rate_std=config.saturated_rate_std_rad_s,
                              degraded_rate_std=config.degraded_rate_std_rad_s,
                              degraded_accel_std=config.degraded_accel_std_m_s2)
        self.T_imu_sensor: dict[str, F] = {}
        for port, src in config.sources.items():
            self.T_imu_sensor[port] = self._extrinsic(port, src)
        self.models = {port: self._model(port, src) for port, src in config.sources.items()}
        self.gates = {port: (None if src.gate_probability >= 1 else chi2_gate(self.models[port].dim,
                                                                                 src.gate_probability))
                      for port, src in config.sources.items()}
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
        self._enu: EnuOrigin | None = None
        self._vmaps: dict[str, _VisualMap] = {}
        self._last_seen: dict[str, int] = {}
        self._timed_out: set[str] = set()
        self._warned: set[str] = set()
        self._rejections: dict[str, int] = {}
        self._avg: deque[tuple[F, F]] = deque(maxlen=config.imu_average_samples)
        self._raw: deque[F] = deque(maxlen=2)
        self._baseline: dict[str, tuple[F, F]] = {}
        self._session_in: MapSession | None = None
        if config.map_session_in is not None:
            self._session_in = load_session(config.map_session_in)  # InputError names file and key
        self._n_imu = 0
        self._prior_map: tuple[str, str, str] | None = None  # (port, map frame, camera frame) of the latest pose
        self._still = _Stillness(config.zupt.window, config.zupt.accel_std_m_s2, config.zupt.gyro_rad_s)
        self._still_count = 0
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

    def _model(self, port: str, src: SourceConfig) -> Any:
        T = self.T_imu_sensor[port]
        if src.model in ("pose", "visual_pose"):
            # map block chosen per record (frame_id) for visual poses; this one serves dims and gating
            if src.model == "visual_pose" and self.c.max_visual_maps:
                return VisualPoseMeasurement(self.layout, src.measures, T, "vmap0")
            return PoseMeasurement(self.layout, src.measures, T)
        if src.model in ("position", "gps"):
            return PositionMeasurement(self.layout, src.measures, T[:3, 3])
        return VelocityMeasurement(self.layout, [m for m in src.measures], frame=src.velocity_frame)

    def _warn_once(self, key: str, msg: str, *args: Any) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning(msg, *args)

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
        for i in range(self.c.max_visual_maps):
            put(f"vmap{i}", [1.0] * 6)  # replaced when the map's first pose arrives
        return P

    def _start(self, t_ns: int, x0: State) -> None:
        x0["scale"] = [self.c.init.scale]
        self.engine = FusionEngine(self.c.filter, x0, self._P0(), self.noise, self.c.gravity_m_s2,
                                   int(self.c.max_lag_s * 1e9), t0_ns=t_ns)
        for port in self.c.sources:
            self._last_seen[port] = t_ns
        self.ctx.log.info("started at t_ns=%d (%s)", t_ns, self.c.init.mode)

    def _static_init(self, rec: ImuSample) -> None:
        self._static.append((rec.gyro_rad_s, rec.accel_m_s2))
        if len(self._static) < self.c.init.static_samples:
            return
        w = np.mean([s[0] for s in self._static], axis=0)
        f = np.mean([s[1] for s in self._static], axis=0)
        x0 = State(self.layout, {"R": tilt_from_gravity(f), "bg": w})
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
        if self.engine is None:
            if self.c.init.mode == "gps_track" and port == self.c.init.gps_source:
                meas = self._measurement(port, src, record)
                axes = list(getattr(meas[1].model, "axes", [])) if meas is not None else []
                if meas is not None and {0, 1} <= set(axes):  # east and north at least (z 0 if not given)
                    p = np.zeros(3)
                    p[axes] = np.asarray(meas[1].z, dtype=float)
                    self._track_init(meas[0], p)
            else:
                self.ctx.count("measurements_before_start")
            return
        meas = self._measurement(port, src, record)
        if meas is None:
            return
        t_ns, m = meas
        if self._rejections.get(port, 0) >= src.max_consecutive_rejections and m.gate is not None:
            m.gate = None
            self.ctx.count(f"{port}_gate_overrides")
        result = self.engine.measure(t_ns, m)
        self.ctx.count(f"{port}_{result}")
        self._rejections[port] = self._rejections.get(port, 0) + 1 if result == "rejected" else 0
        if result == "too_old":
            self._warn_once(f"{port}:old", "source %r: measurement older than max_lag_s dropped", port)

    def _imu(self, rec: ImuSample) -> None:
        self._recent_f.append(rec.accel_m_s2)
        if self.engine is None:
            if self.c.init.mode == "static":
                self._static_init(rec)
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
        if every is not None and self._n_imu % every == 0 and self._prior_map is not None:
            self._emit_tracker_prior(rec.t_ns)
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
        if self._rejections.get("imu_orientation", 0) >= io.max_consecutive_rejections and gate is not None:
            gate = None
            self.ctx.count("imu_orientation_gate_overrides")
        R_meas = Rotation.from_quat(rec.orientation_quat_xyzw).as_matrix()
        z = R_meas if isinstance(self._orient_model, TiltMeasurement) else (np.zeros(3), R_meas)
        m = Measurement("imu_orientation", self._orient_model, z, np.eye(len(io.measures)) * io.rotation_std_rad**2,
                        gate)
        result = eng.measure(rec.t_ns, m)
        self.ctx.count(f"imu_orientation_{result}")
        self._rejections["imu_orientation"] = (self._rejections.get("imu_orientation", 0) + 1
                                               if result == "rejected" else 0)

    def _noise(self, src: SourceConfig, model: Any, cov: F | None, kind: str) -> F:
        if kind == "pose":
            pm: PoseMeasurement = model
            var = [src.position_std_m**2] * len(pm.pos_axes) + [src.rotation_std_rad**2] * (pm.dim - len(pm.pos_axes))
            R = np.diag(var)
            if src.use_record_covariance and cov is not None and np.asarray(cov).shape == (6, 6):
                rows = list(pm.pos_axes) + ([3, 4, 5] if pm.full_rotation else
                                            [3 + _ROT.index(m) for m in pm.measures if m in _ROT])
                R = np.asarray(cov, dtype=float)[np.ix_(rows, rows)]
            return R
        axes = model.axes
        std = src.velocity_std_m_s if kind == "velocity" else src.position_std_m
        if src.use_record_covariance and cov is not None and np.asarray(cov).shape[0] >= 3:
            return np.asarray(cov, dtype=float)[np.ix_(axes, axes)]
        return np.eye(len(axes)) * std**2

    def _measurement(self, port: str, src: SourceConfig, rec: Record) -> tuple[int, Measurement] | None:
        gate = self.gates[port]
        if src.model in ("pose", "visual_pose", "position"):
            if not isinstance(rec, PoseEstimate):
                self.ctx.count(f"{port}_wrong_type")
                return None
            if rec.status in src.skip_status:
                self.ctx.count(f"{port}_skipped")
                return None
            if src.model == "position":
                model = self.models[port]
                z = np.asarray(rec.p_m, dtype=float)[model.axes]
                cov = None if rec.covariance is None else np.asarray(rec.covariance)[:3, :3]
                return rec.t_ns, Measurement(port, model, z, self._noise(src, model, cov, "position"), gate)
            R_meas = Rotation.from_quat(rec.quat_xyzw).as_matrix()
            z_pose = (np.asarray(rec.p_m, dtype=float), R_meas)
            if src.model == "pose" or self.c.max_visual_maps == 0:
                model = self.models[port]
                return rec.t_ns, Measurement(port, model, z_pose, self._noise(src, model, rec.covariance, "pose"),
                                             gate)
            return self._visual(port, src, rec, z_pose, gate)
        if src.model == "gps":
            if not isinstance(rec, GpsFix):
                self.ctx.count(f"{port}_wrong_type")
                return None
            if rec.status < 0:
                self.ctx.count(f"{port}_no_fix")
                return None
            if self._enu is None:
                self._enu = EnuOrigin(rec.latitude_deg, rec.longitude_deg, rec.altitude_m)
            model = self.models[port]
            z = self._enu.enu(rec.latitude_deg, rec.longitude_deg, rec.altitude_m)[model.axes]
            return rec.t_ns, Measurement(port, model, z, self._noise(src, model, rec.covariance_enu_m2, "gps"), gate)
        if not isinstance(rec, TwistEstimate):
            self.ctx.count(f"{port}_wrong_type")
            return None
        model = self.models[port]
        eng = self.engine
        w = np.zeros(3) if eng is None or eng.u is None else eng.u.gyro_rad_s - eng.flt.x["bg"]
        v = velocity_at_imu(self.T_imu_sensor[port], np.asarray(rec.linear_m_s, dtype=float), w)
        return rec.t_ns, Measurement(port, model, v[model.axes], self._noise(src, model, rec.covariance, "velocity"),
                                     gate)

    def _visual(self, port: str, src: SourceConfig, rec: PoseEstimate, z: tuple[F, F],
                gate: float | None) -> tuple[int, Measurement] | None:
        """A tracker pose in its map: the map's first pose ties it to the world (its position becomes
        the map frame's origin, so the tie does not depend on the still unknown scale)."""
        T = self.T_imu_sensor[port]
        vm = self._vmaps.get(rec.frame_id)
        if vm is None:
            known = self._session_in.tie(rec.frame_id) if self._session_in is not None else None
            s0: float | None = None
            if known is None and self.c.init.scale_baseline_m is not None:
                s0 = self._baseline_scale(rec.frame_id, T, z[0])
                if s0 is None:
                    return None
            block = f"vmap{len(self._vmaps)}"
            if len(self._vmaps) >= self.c.max_visual_maps:
                # the map seen longest ago gives its block to the new one (it is no longer tied)
                old = min(self._vmaps, key=lambda k: self._vmaps[k].last_t_ns)
                self.ctx.count("visual_maps_recycled")
                self._warn_once("vmaps", "more visual maps than max_visual_maps=%d: the block of the map seen "
                                "longest ago is reused (first: %r for %r)", self.c.max_visual_maps, old,
                                rec.frame_id)
                block = self._vmaps.pop(old).block
            origin = np.zeros(3) if known is not None else z[0].copy()
            vm = self._vmaps[rec.frame_id] = _VisualMap(block, origin, deque(), anchor_t_ns=rec.t_ns,
                                                        last_t_ns=rec.t_ns)
            self.ctx.count("visual_maps")
            model = VisualPoseMeasurement(self.layout, src.measures, T, vm.block)
            if known is not None:
                self.ctx.count("visual_maps_from_session")
                self.ctx.log.info("visual map %r known from the session: output moves into its world", rec.frame_id)
                m = Measurement(port, model, z, self._noise(src, model, rec.covariance, "pose"), None)
                m.on_apply = self._map_from_session(vm.block, known, T)
            else:
                self.ctx.log.info("visual map %r tied to the world as %s at t_ns=%d", rec.frame_id, vm.block,
                                  rec.t_ns)
                m = Measurement(port, model, (np.zeros(3), z[1]), self._noise(src, model, rec.covariance, "pose"),
                                None)
                m.on_apply = self._map_initializer(vm.block, T, src, s0)
            m.init_only = True
            return rec.t_ns, m
        vm.n += 1
        t_prev, vm.last_t_ns = vm.last_t_ns, rec.t_ns
        self._prior_map = (port, rec.frame_id, rec.child_frame_id)
        if vm.n % 10 == 0:
            vm.keyframes.append(z[0].copy())
        z_rel = (z[0] - vm.origin, z[1])
        self._visual_still(vm, rec.t_ns, z[0], src)
        model = VisualPoseMeasurement(self.layout, src.measures, T, vm.block)
        R = self._noise(src, model, rec.covariance, "pose")
        if src.metric_noise:  # metres -> visual units at the current scale
            s = float(self.engine.flt.x["scale"][0]) if self.engine is not None else 1.0
            n_p = len(model.pos_axes)
            R[:n_p, :] *= s
            R[:, :n_p] *= s
        m = Measurement(port, model, z_rel, R, gate)
        turn = 0.0 if vm.last_R is None else float(np.linalg.norm(Rotation.from_matrix(vm.last_R.T @ z[1]).as_rotvec()))
        vm.last_R = z[1]
        vm.turned_rad += turn
        if src.scale_turn_std is not None:
            vm.scale_var_rel += src.scale_turn_std**2 * turn
        dt_s = (rec.t_ns - t_prev) * 1e-9
        if src.turn_skip_rad_s is not None and dt_s > 0 and turn / dt_s > src.turn_skip_rad_s:
            # a fast turn: the IMU carries the pose through it; tie the map again after it
            vm.after_turn = True
            self.ctx.count(f"{port}_skipped_turning")
            return None
        var_rel, vm.scale_var_rel = vm.scale_var_rel, 0.0
        if var_rel > 0:
            m.on_apply = self._scale_diffusion(var_rel)
        rejected = self._rejections.get(port, 0)
        due = ((src.reanchor_s is not None and rec.t_ns - vm.anchor_t_ns >= src.reanchor_s * 1e9)
               or (src.reanchor_rotation_rad is not None and vm.turned_rad >= src.reanchor_rotation_rad))
        lost_scale = src.reanchor_after_rejections is not None and rejected >= src.reanchor_after_rejections
        after_turn, vm.after_turn = vm.after_turn, False
        if not (due or lost_scale or after_turn):
            return rec.t_ns, m
        # fuse this pose against the old anchor (unless the old anchor is not to be trusted), then tie the
        # map again at it
        assert self.engine is not None
        if after_turn and not lost_scale:
            self.ctx.count(f"{port}_anchors_after_turn")
        elif not lost_scale:
            result = self.engine.measure(rec.t_ns, m)
            self.ctx.count(f"{port}_{result}")
            self._rejections[port] = rejected + 1 if result == "rejected" else 0
        else:
            self._rejections[port] = 0
            self.ctx.count(f"{port}_scale_resets")
            self.ctx.log.info("visual map %r: %d poses in a row gated out at t_ns=%d: tied again, scale found anew",
                              rec.frame_id, rejected, rec.t_ns)
        vm.origin = z[0].copy()
        vm.anchor_t_ns = rec.t_ns
        vm.turned_rad = 0.0
        anchor = Measurement(port, model, (np.zeros(3), z[1]), R, None, init_only=True)
        # after rejections the map frame is tied anew, rotation included (the tracker's map moved)
        tie = (self._map_initializer(vm.block, T, src, scale_std_frac=src.reanchor_scale_std_frac) if lost_scale
               else self._map_retie(vm.block, T, src) if src.reanchor_keep_rotation
               else self._map_initializer(vm.block, T, src))
        grow = m.on_apply if after_turn and not lost_scale else None

        def re_tie(flt: Filter, z_a: Any) -> None:
            if grow is not None:
                grow(flt, z_a)
            tie(flt, z_a)

        anchor.on_apply = re_tie
        self.engine.measure(rec.t_ns, anchor)
        self.ctx.count(f"{port}_anchors")
        return None

    def _map_retie(self, block: str, T: F, src: SourceConfig) -> Any:
        """Move a visual map's origin to the current camera position, keeping the map frame's rotation
        (and what the filter knows of it): ``p_wv' = p + R l - R_wv z_p / s`` with the new anchor's
        ``z_p = 0``.  The full Jacobian of the new state, the block's own columns included, carries P."""
        l = T[:3, 3]
        lay = self.layout
        sl = lay.slice(block)
        blk = lay.block(block)
        Rz = np.eye(3) * src.position_std_m**2

        def value_of(x: State, dz: F) -> tuple[F, F]:
            R_wv = x[block][1]
            return x["p"] + x["R"] @ l - R_wv @ dz / float(x["scale"][0]), R_wv

        def apply(flt: Filter, z: Any) -> None:
            x, P = flt.x, flt.P
            s = float(x["scale"][0])
            n = lay.size
            v0 = value_of(x, np.zeros(3))
            eps = 1e-6
            J = np.zeros((blk.size, n))
            for i in range(n):
                e = np.zeros(n)
                e[i] = eps
                J[:, i] = (blk.residual(value_of(x.boxplus(e), np.zeros(3)), v0)
                           - blk.residual(value_of(x.boxplus(-e), np.zeros(3)), v0)) / (2 * eps)
            G = np.eye(n)
            G[sl, :] = J
            Jz = np.zeros((n, 3))
            Jz[sl.start:sl.start + 3, :] = -v0[1] / s * (s if src.metric_noise else 1.0)
            x_new = x.copy()
            x_new[block] = v0
            P_new = G @ P @ G.T + Jz @ Rz @ Jz.T
            flt.x, flt.P = x_new, 0.5 * (P_new + P_new.T)

        return apply

    def _scale_diffusion(self, var_rel: float) -> Any:
        """Grow the scale's variance by ``var_rel * scale^2`` (replayed with the measurement it rides on)."""
        i_s = self.layout.slice("scale").start

        def apply(flt: Filter, z: Any) -> None:
            P = flt.P.copy()
            P[i_s, i_s] += var_rel * float(flt.x["scale"][0]) ** 2
            flt.P = P

        return apply

    def _visual_still(self, vm: _VisualMap, t_ns: int, z_p: F, src: SourceConfig) -> None:
        """Zero-velocity update when the tracker's velocity, fitted over a window, is below 3 sigma of
        what its noise allows (works before the scale is known: it is a test on visual units)."""
        assert self.engine is not None
        w = self.c.init.visual_still_window_s * 1e9
        win = vm.window
        win.append((t_ns, z_p.copy()))
        while win and win[0][0] < t_ns - w:
            win.popleft()
        n = len(win)
        if n < 5 or win[-1][0] - win[0][0] < 0.8 * w:
            return
        t = np.array([(ti - win[0][0]) * 1e-9 for ti, _ in win])
        P = np.array([p for _, p in win])
        tc = t - t.mean()
        v = (tc @ (P - P.mean(axis=0))) / float(tc @ tc)  # least-squares velocity, visual units/s
        sigma_v = src.position_std_m / np.sqrt(float(tc @ tc))
        if float(np.linalg.norm(v)) < 3.0 * sigma_v:
            # the fitted velocity is that of the window's middle: apply it there (lag buffer and replay),
            # so that the start of a motion is not taken for stillness
            t_mid = win[0][0] + round(float(t.mean()) * 1e9)
            if self.c.init.visual_still_model == "velocity":  # the fitted velocity, visual units/s
                m = Measurement("visual_still", VisualVelocityMeasurement(self.layout, vm.block), v,
                                np.eye(3) * sigma_v**2, None)
            else:
                m = Measurement("visual_still", self._zupt_model, np.zeros(3),
                                np.eye(3) * self.c.zupt.velocity_std_m_s**2, None)
            res = self.engine.measure(t_mid, m)
            self.ctx.count("visual_still_updates" if res != "too_old" else "visual_still_too_old")

    def _baseline_scale(self, frame_id: str, T: F, z_p: F) -> float | None:
        """The first scale of a map that starts in motion: tracker displacement over inertial displacement
        since its first pose, once the body has moved ``init.scale_baseline_m``."""
        assert self.engine is not None
        x = self.engine.flt.x
        p_c = x["p"] + x["R"] @ T[:3, 3]
        first = self._baseline.get(frame_id)
        if first is None:
            self._baseline[frame_id] = (z_p.copy(), p_c.copy())
            return None
        dp = float(np.linalg.norm(p_c - first[1]))
        dz = float(np.linalg.norm(z_p - first[0]))
        assert self.c.init.scale_baseline_m is not None
        if dp < self.c.init.scale_baseline_m or dz <= 0:
            self.ctx.count("visual_baseline_waiting")
            return None
        del self._baseline[frame_id]
        self.ctx.log.info("visual map %r: first scale %.4f from a %.2f m baseline", frame_id, dz / dp, dp)
        return dz / dp

    def _map_initializer(self, block: str, T: F, src: SourceConfig, s0: float | None = None,
                         scale_std_frac: float | None = None) -> Any:
        """Tie a new visual map's frame to the world through the current estimate (at scale ``s0`` when
        a baseline gave one; with ``scale_std_frac`` the current scale gets that relative sigma, its
        correlations dropped)."""
        l, R_is = T[:3, 3], T[:3, :3]
        i_s = self.layout.slice("scale")
        s_std = self.c.init.scale_baseline_std_frac * (s0 or 1.0)

        def value_of(x: State, z: tuple[F, F]) -> tuple[F, F]:
            p_c = x["p"] + x["R"] @ l
            R_wv = x["R"] @ R_is @ z[1].T
            return p_c - R_wv @ z[0] / float(x["scale"][0]), R_wv

        def z_boxplus(z: tuple[F, F], dz: F) -> tuple[F, F]:
            return z[0] + dz[:3], z[1] @ exp_so3_fast(dz[3:6])

        Rz = np.diag([src.position_std_m**2] * 3 + [src.rotation_std_rad**2] * 3)

        def apply(flt: Filter, z: tuple[F, F]) -> None:
            x, P = flt.x, flt.P
            if s0 is not None or scale_std_frac is not None:
                x = x.copy()
                std = s_std
                if s0 is not None:
                    x["scale"] = [s0]
                else:
                    assert scale_std_frac is not None
                    std = scale_std_frac * float(x["scale"][0])
                P = P.copy()
                P[i_s, :] = 0.0
                P[:, i_s] = 0.0
                P[i_s, i_s] = std**2
            flt.x, flt.P = initialize_block(x, P, block, value_of, z, Rz, z_boxplus)

        return apply

    def _map_from_session(self, block: str, tie: MapTie, T: F) -> Any:
        """A map known from an earlier run: move the whole estimate into that run's world (a yaw and a
        translation: both worlds are gravity aligned), then take the stored tie and scale."""
        l, R_is = T[:3, 3], T[:3, :3]
        lay = self.layout

        def apply(flt: Filter, z: tuple[F, F]) -> None:
            x = flt.x.copy()
            R_old = tie.R_world_map @ z[1] @ R_is.T
            p_old = tie.to_world(z[0]) - R_old @ l
            D = R_old @ x["R"].T
            psi = float(np.arctan2(D[1, 0], D[0, 0]))
            Rz = np.array([[np.cos(psi), -np.sin(psi), 0.0], [np.sin(psi), np.cos(psi), 0.0], [0.0, 0.0, 1.0]])
            t = p_old - Rz @ x["p"]
            J = np.eye(lay.size)
            for b in lay:
                if b.kind == "pose":
                    x[b.name] = (Rz @ x[b.name][0] + t, Rz @ x[b.name][1])
                    J[lay.slice(b.name).start:lay.slice(b.name).start + 3,
                      lay.slice(b.name).start:lay.slice(b.name).start + 3] = Rz
            x["p"] = Rz @ x["p"] + t
            x["v"] = Rz @ x["v"]
            x["R"] = Rz @ x["R"]
            for name in ("p", "v"):
                sl = lay.slice(name)
                J[sl, sl] = Rz
            P = J @ flt.P @ J.T
            x[block] = (tie.p_world_map, tie.R_world_map)
            x["scale"] = [tie.scale]
            idx = lay.indices([block, "scale"])
            P[idx, :] = 0.0
            P[:, idx] = 0.0
            P[np.ix_(idx, idx)] = tie.covariance
            flt.x, flt.P = x, P

        return apply

    def _session(self) -> MapSession:
        """The ties of this run's visual maps (in each tracker map's own frame, not the anchored one)."""
        assert self.engine is not None
        x, P, lay = self.engine.flt.x, self.engine.flt.P, self.layout
        out = MapSession(self.c.map_frame)
        for fid, vm in self._vmaps.items():
            p_wv, R_wv = x[vm.block]
            s = float(x["scale"][0])
            idx = lay.indices([vm.block, "scale"])
            out.maps[fid] = MapTie(fid, p_wv - R_wv @ vm.origin / s, R_wv.copy(), s, P[np.ix_(idx, idx)].copy(),
                                   np.array(vm.keyframes).reshape(-1, 3))
        return out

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

    def _emit_tracker_prior(self, t_ns: int) -> None:
        """The tracker camera's pose in its own map as the filter predicts it (map units), on the
        ``tracker_prior`` control output: ``z_p = origin + s R_wvᵀ (p + R l - p_wv)``, ``z_R = R_wvᵀ R R_is``."""
        assert self.engine is not None and self._prior_map is not None
        port, fid, child = self._prior_map
        vm = self._vmaps.get(fid)
        if vm is None:
            return
        x = self.engine.flt.x
        T = self.T_imu_sensor[port]
        p_wv, R_wv = x[vm.block]
        z_p = vm.origin + float(x["scale"][0]) * R_wv.T @ (x["p"] + x["R"] @ T[:3, 3] - p_wv)
        z_R = R_wv.T @ x["R"] @ T[:3, :3]
        self.ctx.emit("tracker_prior", PosePrior(t_ns, z_p, Rotation.from_matrix(z_R).as_quat(), fid, child))

    def close(self) -> None:
        if self.engine is None:
            self.ctx.log.warning("closed before the filter started (no static start / no GPS track)")
            return
        x = self.engine.flt.x
        st = self.engine.stats
        self.ctx.count("updates_accepted", st.accepted)
        self.ctx.count("updates_rejected", st.rejected)
        self.ctx.count("replays", st.replayed)
        self.ctx.log.info("end: scale %.5f visual units per m, ba %s, bg %s", float(x["scale"][0]),
                          np.round(x["ba"], 4), np.round(x["bg"], 5))
        if self.c.map_session_out and self.ctx.output_dir is not None and self._vmaps:
            path = Path(self.ctx.output_dir) / "map_session.json"
            save_session(path, self._session())
            self.ctx.log.info("map session written to %s", path)
