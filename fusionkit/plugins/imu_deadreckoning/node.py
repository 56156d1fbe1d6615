"""The ``imu_deadreckoning`` node: IMU samples in, poses (and velocities) out.

Samples are buffered into batches of ``batch_samples`` and integrated together by
:class:`~fusionkit.plugins.imu_deadreckoning.model.DeadReckoner`.  What the node does with bad input
(each is counted under the name given, in run.json, and warned about once):

* non-finite gyro or accelerometer values: ``nonfinite_samples``, the sample is skipped;
* a timestamp equal to the last one: ``repeated_samples``, skipped; earlier: ``time_backwards``,
  skipped;
* a time step over ``max_gap_s``: ``gaps``, integrated across (the covariance grows with it);
* a reading at its full-scale range: ``gyro_saturated`` / ``accel_saturated``; the reading is used as
  clipped, but the attitude (velocity) variance is inflated by (range * dt)^2, since the true value
  could be anything beyond it;
* ``attitude_source: ins`` without an orientation on the samples: an InputError if none of the
  calibration window has one, later samples without one hold the last (``ins_orientation_missing``);
* no usable sample among the first ``init_static_samples`` (e.g. an accelerometer-only recording,
  whose gyro is NaN): an InputError.

Before calibration has finished, poses at the origin with status ``initializing`` are emitted, so
the output has no gap.
"""

from __future__ import annotations

from collections import deque
from typing import ClassVar

import numpy as np

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record, ResetCommand, TwistEstimate, VelocitySync
from fusionkit.errors import InputError
from fusionkit.plugins.imu_deadreckoning.config import DeadReckoningConfig
from fusionkit.plugins.imu_deadreckoning.model import BatchResult, DeadReckoner, DrParams, History

_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


def params_from_config(c: DeadReckoningConfig) -> DrParams:
    """The integrator's parameters from the node's config."""
    return DrParams(
        gravity_m_s2=c.gravity_m_s2, tilt_time_constant_s=c.tilt_time_constant_s,
        still_tilt_time_constant_s=c.still_tilt_time_constant_s, tilt_accel_gate_m_s2=c.tilt_accel_gate_m_s2,
        zupt=c.zupt, still_window=c.still_window, still_accel_std_m_s2=c.still_accel_std_m_s2,
        still_gyro_rad_s=c.still_gyro_rad_s, rebias_gyro_rad_s=c.rebias_gyro_rad_s, zupt_sigma_m_s=c.zupt_sigma_m_s,
        rebias_margin=c.rebias_margin,
        rebias_while_still=c.rebias_while_still, bias_time_constant_s=c.bias_time_constant_s,
        gyro_noise_density=c.gyro_noise_density, accel_noise_density=c.accel_noise_density,
        gyro_random_walk=c.gyro_random_walk, accel_random_walk=c.accel_random_walk,
        accel_bias_sigma_m_s2=c.accel_bias_sigma_m_s2,
        use_ins_attitude=c.attitude_source == "ins", ins_attitude_sigma_rad=c.ins_attitude_sigma_rad)


class ImuDeadReckoning:
    """Calibrates biases while still at the start, then integrates; zero-velocity updates when still."""

    plugin_name: ClassVar[str] = "imu_deadreckoning"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[DeadReckoningConfig]] = DeadReckoningConfig
    inputs: ClassVar[dict[str, str]] = {"imu": "imu", "control": "control"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("control",)
    outputs: ClassVar[dict[str, str]] = {"pose": "pose", "twist": "twist"}

    def __init__(self, name: str, config: DeadReckoningConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.dr = DeadReckoner(params_from_config(config))
        self.history = History(config.history_s)
        self._ins = config.attitude_source == "ins"
        self._t: list[int] = []
        self._w: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._q: list[np.ndarray | None] = []
        self._init: deque[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]] = deque(
            maxlen=config.init_static_samples)
        self._initialized = False
        self._t_first: int | None = None
        self._t_last: int | None = None   # last accepted sample
        self._q_last: np.ndarray | None = None
        self._t_prev_batch: int | None = None  # last sample handed to the integrator
        self._bad_at_start = 0
        self._init_tests = 0
        self._pending: list[Record] = []       # controls stamped after the integrated state
        self._n = 0                        # samples seen (accepted), for decimation
        self._warned: set[str] = set()
        self._gyro_sat = config.gyro_range_rad_s * config.saturation_fraction
        self._accel_sat = config.accel_range_m_s2 * config.saturation_fraction

    # -- input -----------------------------------------------------------------------------------

    def process(self, port: str, record: Record) -> None:
        if port == "control":
            self._control(record)
            return
        if not isinstance(record, ImuSample):
            self._count_warn("unexpected_records", f"ignoring a {type(record).__name__} on port {port!r}")
            return
        t = record.t_ns
        t_last = self._t_last
        if t_last is not None and t <= t_last:
            key = "repeated_samples" if t == t_last else "time_backwards"
            self._count_warn(key, f"skipping IMU samples whose time does not increase (t_ns={t})")
            return
        self._t_last = t
        if not self._initialized:
            self._calibrate(t, record.gyro_rad_s, record.accel_m_s2, record.orientation_quat_xyzw)
            return
        self._t.append(t)
        self._w.append(record.gyro_rad_s)
        self._f.append(record.accel_m_s2)
        if self._ins:
            self._q.append(record.orientation_quat_xyzw)
        if len(self._t) >= self.c.batch_samples:
            self._flush()

    def _calibrate(self, t: int, w: np.ndarray, f: np.ndarray, q: np.ndarray | None) -> None:
        if not (np.shape(w) == (3,) and np.shape(f) == (3,) and np.all(np.isfinite(w)) and np.all(np.isfinite(f))):
            self._count_warn("nonfinite_samples", f"skipping IMU samples with NaN, infinite or missing values "
                                                  f"(t_ns={t})")
            self._bad_at_start += 1
            if self._t_first is None and self._bad_at_start >= self.c.init_static_samples:
                raise InputError(f"{self.name}: the first {self._bad_at_start} IMU samples have NaN, infinite or "
                                 "missing gyro/accelerometer values (an accelerometer-only recording?); dead "
                                 "reckoning needs both")
            return
        if self._t_first is None:
            self._t_first = t
        self._init.append((t, w, f, q))
        self._n += 1
        if self._n % self.c.output_decimation == 0:
            self.ctx.emit("pose", PoseEstimate(t, np.zeros(3), _IDENTITY_Q.copy(), self.c.world_frame,
                                               self.c.body_frame, None, "initializing"))
        if len(self._init) < self.c.init_static_samples:
            return
        timed_out = (t - self._t_first) * 1e-9 >= self.c.init_timeout_s
        # test the window for stillness every few samples (the start is not worth a test per sample)
        self._init_tests += 1
        if not timed_out and (self._init_tests - 1) % max(1, self.c.init_static_samples // 20):
            return
        W = np.array([s[1] for s in self._init])
        A = np.array([s[2] for s in self._init])
        still = (float(np.std(np.linalg.norm(A, axis=1))) < self.c.still_accel_std_m_s2
                 and float(np.linalg.norm(W - W.mean(axis=0), axis=1).mean()) < self.c.rebias_gyro_rad_s)
        if not still and not timed_out:
            return
        if not still:
            self._count_warn("init_not_static", f"no still window in the first {self.c.init_timeout_s} s; "
                                                "calibrating biases on a moving one")
        q_ins = None
        if self._ins:
            qs = [s[3] for s in self._init if s[3] is not None and np.all(np.isfinite(s[3]))]
            if not qs:
                raise InputError(f"{self.name}: attitude_source is 'ins' but the IMU samples carry no "
                                 "orientation_quat_xyzw (set attitude_source: filter)")
            q_ins = qs[-1]
            self._q_last = np.asarray(q_ins, float)
        span_s = (self._init[-1][0] - self._init[0][0]) * 1e-9
        rate_hz = (len(self._init) - 1) / span_s if span_s > 0 else 200.0
        self.dr.initialize(t, W.mean(axis=0), A.mean(axis=0), q_ins, n_samples=len(self._init), rate_hz=rate_hz)
        self._initialized = True
        self._init.clear()
        self.ctx.count("calibrations")

    def _flush(self, final: bool = False) -> None:
        if not self._t and not final:
            return
        t = np.array(self._t, dtype=np.int64)
        try:
            w = np.array(self._w, dtype=float).reshape(-1, 3)
            f = np.array(self._f, dtype=float).reshape(-1, 3)
        except ValueError:  # a sample without three values: keep the well-formed ones
            good = [k for k in range(len(t)) if np.shape(self._w[k]) == (3,) and np.shape(self._f[k]) == (3,)]
            w = np.array([self._w[k] for k in good], dtype=float).reshape(-1, 3)
            f = np.array([self._f[k] for k in good], dtype=float).reshape(-1, 3)
            if self._ins:
                self._q = [self._q[k] for k in good]
            self._count_warn("nonfinite_samples", "skipping IMU samples without three gyro and three accel "
                                                  "values", len(t) - len(good))
            t = t[good]
        self._t.clear()
        self._w.clear()
        self._f.clear()
        ok = np.isfinite(w).all(axis=1) & np.isfinite(f).all(axis=1)
        if not ok.all():
            self._count_warn("nonfinite_samples", f"skipping IMU samples with NaN or infinite values "
                                                  f"(first at t_ns={int(t[~ok][0])})", int((~ok).sum()))
            t, w, f = t[ok], w[ok], f[ok]
            if self._ins:
                self._q = [qk for qk, keep in zip(self._q, ok, strict=True) if keep]
        if len(t) and self.dr.t_ns is not None:
            gaps = np.diff(np.concatenate([[self.dr.t_ns if self._t_prev_batch is None else self._t_prev_batch],
                                           t])) * 1e-9 > self.c.max_gap_s
            if gaps.any():
                self._count_warn("gaps", f"IMU gap over {self.c.max_gap_s} s before t_ns={int(t[gaps][0])}; "
                                         "integrating across it", int(gaps.sum()))
            self._t_prev_batch = int(t[-1])
        q = None
        if self._ins:
            q = np.empty((len(t), 4)).reshape(-1, 4)
            missing = 0
            for k, qk in enumerate(self._q):
                if qk is not None and np.all(np.isfinite(qk)):
                    self._q_last = np.asarray(qk, float)
                else:
                    missing += 1
                assert self._q_last is not None
                q[k] = self._q_last
            self._q.clear()
            if missing:
                self._count_warn("ins_orientation_missing", "IMU samples without an INS orientation hold "
                                                            "the last one", missing)
        if len(t):
            self._saturation(t, w, f)
        res = self.dr.integrate(t, w, f, q, final=final)
        if res is None:
            return
        self.history.add(res)
        zupt = int(res.still.sum()) if self.c.zupt else 0
        if zupt:
            self.ctx.count("zupt_samples", zupt)
        self._emit_batch(res)
        if self._pending:
            self._apply_due()

    def _saturation(self, t: np.ndarray, w: np.ndarray, f: np.ndarray) -> None:
        gs = (np.abs(w) >= self._gyro_sat).any(axis=1)
        fs = (np.abs(f) >= self._accel_sat).any(axis=1)
        if not (gs.any() or fs.any()):
            return
        dt = np.diff(np.concatenate([[self.dr.t_ns], t])) * 1e-9
        if gs.any():
            self._count_warn("gyro_saturated", "gyro readings at full scale: attitude covariance inflated",
                             int(gs.sum()))
            self.dr.extra_theta_var += float(np.sum((self.c.gyro_range_rad_s * dt[gs]) ** 2))
        if fs.any():
            self._count_warn("accel_saturated", "accelerometer readings at full scale: velocity covariance "
                                                "inflated", int(fs.sum()))
            self.dr.extra_v_var += float(np.sum((self.c.accel_range_m_s2 * dt[fs]) ** 2))

    # -- output ----------------------------------------------------------------------------------

    def _emit_batch(self, res: BatchResult) -> None:
        n = len(res.t_ns)
        d = self.c.output_decimation
        first = (-self._n - 1) % d  # index k with (self._n + k + 1) % d == 0
        self._n += n
        if first >= n:
            return
        sel = np.arange(first, n, d)
        t_sel = res.t_ns[sel]
        # covariance at each emitted sample: linear in time between the batch's start and end
        span = max(1, int(res.t_ns[-1] - res.t_ns[0]) + 1)
        frac = (t_sel - res.t_ns[0] + 1) / span
        P = res.P0[None] + (res.P1 - res.P0)[None] * frac[:, None, None]
        q = res.q[sel]
        R = _rotmats(q)
        m = len(sel)
        cov = np.empty((m, 6, 6))
        cov[:, 0:3, 0:3] = P[:, 6:9, 6:9]
        cov[:, 0:3, 3:6] = P[:, 6:9, 0:3] @ R
        cov[:, 3:6, 0:3] = np.swapaxes(cov[:, 0:3, 3:6], 1, 2)
        cov[:, 3:6, 3:6] = np.swapaxes(R, 1, 2) @ P[:, 0:3, 0:3] @ R
        tw_cov = np.zeros((m, 6, 6))
        tw_cov[:, 0:3, 0:3] = P[:, 3:6, 3:6]
        idx = np.arange(3, 6)
        tw_cov[:, idx, idx] = self.c.gyro_noise_density ** 2
        p = res.p[sel]
        v = res.v[sel]
        w_world = np.einsum("kij,kj->ki", R, res.w[sel])
        world, body, emit = self.c.world_frame, self.c.body_frame, self.ctx.emit
        for i, t in enumerate(t_sel.tolist()):
            emit("pose", PoseEstimate(t, p[i], q[i], world, body, cov[i], "ok"))
            emit("twist", TwistEstimate(t, v[i], w_world[i], world, body, tw_cov[i]))

    # -- control ---------------------------------------------------------------------------------

    def _control(self, record: Record) -> None:
        if not self._initialized:
            self.ctx.count("controls_before_init")
            return
        self._pending.append(record)
        self._pending.sort(key=lambda r: r.t_ns)
        self._apply_due()

    def _apply_due(self, final: bool = False) -> None:
        """Apply the controls whose time the integrated state has reached (all of them if ``final``)."""
        while self._pending and (final or self._pending[0].t_ns <= (self.dr.t_ns or 0)):
            self._apply_control(self._pending.pop(0))

    def _apply_control(self, record: Record) -> None:
        if isinstance(record, ResetCommand):
            key, dv_fn = "resets", None
        elif isinstance(record, VelocitySync):
            if record.frame_id != self.c.world_frame:
                self._count_warn("velocity_sync_wrong_frame",
                                 f"ignoring a velocity sync in frame {record.frame_id!r} "
                                 f"(this node's world is {self.c.world_frame!r})")
                return
            v_sync = np.asarray(record.velocity_m_s, float)
            if v_sync.shape != (3,) or not np.all(np.isfinite(v_sync)):
                self._count_warn("bad_controls", "ignoring a velocity sync without a finite 3-vector")
                return
            key, dv_fn = "velocity_syncs", v_sync
        else:
            self._count_warn("unexpected_records", f"ignoring a {type(record).__name__} on port 'control'")
            return
        dr = self.dr
        assert dr.t_ns is not None
        if record.t_ns >= dr.t_ns:
            p_t, v_t, t_from, t_z = dr.p.copy(), dr.v.copy(), dr.t_ns, None
        else:
            past = self.history.at(record.t_ns)
            if past is None:
                self._count_warn("late_controls", f"control at t_ns={record.t_ns} is older than the "
                                                  f"{self.c.history_s} s history; applied now")
                p_t, v_t, t_from, t_z = dr.p.copy(), dr.v.copy(), dr.t_ns, None
            else:
                p_t, v_t, t_z = past
                t_from = record.t_ns
        if dv_fn is None:
            dp, dv = -p_t, -v_t
        else:
            dp, dv = np.zeros(3), dv_fn - v_t
        dr.shift(dp, dv, t_from, t_z)
        self.history.shift(dp, dv, t_from, t_z)
        if dv_fn is None:
            dr.P[3:9, :] = 0.0
            dr.P[:, 3:9] = 0.0
        else:
            cov = getattr(record, "covariance_m2_s2", None)
            dr.P[3:6, :] = 0.0
            dr.P[:, 3:6] = 0.0
            if cov is not None and np.shape(cov) == (3, 3) and np.all(np.isfinite(cov)):
                dr.P[3:6, 3:6] = np.asarray(cov, float)
        self.ctx.count(key)

    def _count_warn(self, key: str, message: str, n: int = 1) -> None:
        self.ctx.count(key, n)
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning("%s: %s (counted as %s)", self.name, message, key)

    def close(self) -> None:
        if self._initialized:
            self._flush(final=True)
            self._apply_due(final=True)


def _rotmats(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (m, 4) xyzw -> (m, 3, 3)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R
