"""Strapdown dead reckoning on batches of IMU samples: attitude, gravity, ZUPT, double integration.

State: ``R_world_imu`` (as ``quat_xyzw``), velocity and position in a z-up world, gyro and accel
biases, and a 15x15 error covariance over ``(dtheta_world, dv, dp, dbg, dba)``.  For samples ``k`` of a batch,
with ``w`` the bias-corrected rate and ``f`` the bias-corrected specific force:

    q_k = q_k-1 * Exp((w_k-1 + w_k)/2 dt_k)             (gyro, midpoint rule)
    a_k = R(q_k) f_k + g,  g = (0, 0, -gravity)        (gravity compensation)
    v_k = v_k-1 + (a_k-1 + a_k)/2 dt_k                 (trapezoid)
    p_k = p_k-1 + (v_k-1 + v_k)/2 dt_k
    v_k = 0 while the stationarity detector says still (zero-velocity update)

The attitude is a complementary filter run once per batch: the batch's mean specific force, turned
into the world, should point straight up; the small horizontal-axis rotation that makes it do so is
applied with gain ``batch_time / time_constant`` while still, and in motion only if a motion time
constant is given (by default the attitude is the gyro's alone in motion: a walker's turns and
turnarounds bias the accelerometer's gravity direction, see the tests).  That corrects roll and
pitch and leaves yaw to the gyro.  While still, the gyro bias and the accelerometer bias along gravity are
re-estimated from the same samples.

Everything inside a batch is vectorised (cumulative sums, a prefix-product of quaternions), so the
cost per sample is a few numpy element operations.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import hat
from fusionkit.plugins.imu_deadreckoning.quat import qcumprod, qexp, qmul, qnormalize, qrotate

F = NDArray[np.float64]

__all__ = ["BatchResult", "DeadReckoner", "DrParams", "tilt_quat_from_gravity"]

_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class DrParams:
    """The numbers the integrator needs (a plain copy of the node's config, in SI units)."""

    gravity_m_s2: float = 9.81
    tilt_time_constant_s: float | None = None
    still_tilt_time_constant_s: float = 0.5
    tilt_accel_gate_m_s2: float = 1.0
    zupt: bool = True
    still_window: int = 60
    still_accel_std_m_s2: float = 0.05
    still_gyro_rad_s: float = 1.5
    rebias_gyro_rad_s: float = 0.05
    rebias_margin: int = 100
    zupt_sigma_m_s: float = 0.01
    rebias_while_still: bool = True
    bias_time_constant_s: float = 3.0
    gyro_noise_density: float = 1.7e-4
    accel_noise_density: float = 2.0e-3
    gyro_random_walk: float = 1.9393e-5
    accel_random_walk: float = 3.0e-3
    accel_bias_sigma_m_s2: float = 0.0
    use_ins_attitude: bool = False
    ins_attitude_sigma_rad: float = 0.01


@dataclass
class BatchResult:
    """Per-sample outputs of one batch (``n`` samples)."""

    t_ns: NDArray[np.int64]
    p: F          # (n, 3) position in the world, m
    v: F          # (n, 3) velocity in the world, m/s
    q: F          # (n, 4) R_world_imu as quat_xyzw
    w: F          # (n, 3) bias-corrected body rate, rad/s
    still: NDArray[np.bool_]
    P0: F         # 9x9 covariance before the batch
    P1: F         # 9x9 covariance after it


def tilt_quat_from_gravity(f_mean: F) -> F:
    """``R_world_imu`` (quat_xyzw) with zero yaw whose world z axis is the measured up direction."""
    up = f_mean / np.linalg.norm(f_mean)
    axis = np.cross(up, _Z)  # rotates body 'up' onto world z
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0]) if up[2] > 0 else np.array([1.0, 0.0, 0.0, 0.0])
    angle = float(np.arctan2(s, float(up @ _Z)))
    return qexp(axis / s * angle)


class DeadReckoner:
    """The strapdown state and its batch update (no I/O, no records: arrays in, arrays out)."""

    def __init__(self, params: DrParams) -> None:
        self.c = params
        self.g = np.array([0.0, 0.0, -params.gravity_m_s2])
        self.q = np.array([0.0, 0.0, 0.0, 1.0])
        self.v = np.zeros(3)
        self.p = np.zeros(3)
        self.bg = np.zeros(3)
        self.ba = np.zeros(3)
        self.P = np.zeros((15, 15))
        self.t_ns: int | None = None
        self._w_prev: F | None = None
        self._a_prev: F | None = None
        # samples waiting for the stationarity detector's look-ahead: (t, gyro, accel, q_ins)
        self._tail: tuple[NDArray[np.int64], F, F, F | None] | None = None
        self._rb = self._rb_empty()  # integrated samples waiting for the re-biasing margin
        self.extra_theta_var = 0.0  # added to the attitude variance by the next batch (saturation)
        self.extra_v_var = 0.0

    # -- initialisation -------------------------------------------------------------------------

    def initialize(self, t_ns: int, gyro_mean: F, accel_mean: F, q_ins: F | None = None, *,
                   n_samples: int = 100, rate_hz: float = 200.0) -> None:
        """Start at rest at the origin: biases from a static window, tilt from gravity (or the INS).

        The initial covariance is that of means over ``n_samples`` white-noise samples at ``rate_hz``:
        tilt from the accelerometer (yaw is zero by definition), the gyro bias from the gyro, and the
        configured turn-on accelerometer bias uncertainty (its horizontal part cannot be told from tilt).
        """
        self.q = tilt_quat_from_gravity(accel_mean) if q_ins is None else qnormalize(np.asarray(q_ins, float))
        up_body = qrotate(np.array([-self.q[0], -self.q[1], -self.q[2], self.q[3]]), -self.g)
        self.bg = np.asarray(gyro_mean, float).copy()
        self.ba = np.asarray(accel_mean, float) - up_body
        self.v[:] = 0.0
        self.p[:] = 0.0
        c = self.c
        n = max(1, n_samples)
        tilt_var = c.accel_noise_density**2 * rate_hz / n / c.gravity_m_s2**2
        self.P = np.diag([tilt_var, tilt_var, 0.0] + [0.0] * 6
                         + [c.gyro_noise_density**2 * rate_hz / n] * 3 + [c.accel_bias_sigma_m_s2**2] * 3)
        self.t_ns = int(t_ns)
        self._w_prev = None
        self._a_prev = None
        self._tail = None
        self._rb = self._rb_empty()

    # -- the batch update -----------------------------------------------------------------------

    def _quiet(self, a: F, w: F) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Whether the window of ``still_window`` samples *starting* at each sample is quiet / calm.

        Quiet (zero velocity): the world-frame acceleration hardly varies over the window (RMS over
        the axes of its standard deviation below ``still_accel_std_m_s2``: a start from rest shows
        as a ramp, which the specific-force norm would miss) and the mean bias-corrected rate is
        below ``still_gyro_rad_s`` (a head turning in place is still).  Calm (biases observable):
        quiet, and the mean rate is below ``rebias_gyro_rad_s`` too.  Entries whose window runs
        past the end are False.
        """
        W = self.c.still_window
        n = len(a)
        out = np.zeros(n, dtype=bool)
        calm = np.zeros(n, dtype=bool)
        if n < W:
            return out, calm
        zero = np.zeros((1, 3))
        c1 = np.concatenate([zero, np.cumsum(a, axis=0)])
        c2 = np.concatenate([zero, np.cumsum(a * a, axis=0)])
        wn = np.sqrt(np.einsum("ij,ij->i", w, w))
        cw = np.concatenate([[0.0], np.cumsum(wn)])
        mean_a = (c1[W:] - c1[:-W]) / W
        var_a = ((c2[W:] - c2[:-W]) / W - mean_a * mean_a).sum(axis=1) / 3.0
        mean_w = (cw[W:] - cw[:-W]) / W
        out[: n - W + 1] = (var_a < self.c.still_accel_std_m_s2**2) & (mean_w < self.c.still_gyro_rad_s)
        calm[: n - W + 1] = out[: n - W + 1] & (mean_w < self.c.rebias_gyro_rad_s)
        return out, calm

    def integrate(self, t_ns: NDArray[np.int64], gyro: F, accel: F, q_ins: F | None = None,
                  *, final: bool = False) -> BatchResult | None:
        """Take samples with strictly increasing ``t_ns`` (after :meth:`initialize`) and integrate.

        A sample is still when the window of ``still_window`` samples starting at it is quiet, so the
        last ``still_window - 1`` samples wait for the next call (look-ahead), unless ``final``.
        Returns the samples integrated now, or None when all are still waiting.  ``q_ins`` (n, 4)
        replaces the gyro attitude where ``use_ins_attitude`` is set.
        """
        c = self.c
        assert self.t_ns is not None, "initialize() first"
        if self._tail is not None:
            tt, tw, tf, tq = self._tail
            t_ns = np.concatenate([tt, t_ns])
            gyro = np.concatenate([tw, gyro])
            accel = np.concatenate([tf, accel])
            if q_ins is not None and tq is not None:
                q_ins = np.concatenate([tq, q_ins])
        m = len(t_ns)
        W = c.still_window
        n = m if final else max(0, m - (W - 1))
        if n == 0:
            self._tail = (t_ns, gyro, accel, q_ins)
            return None
        wc_all = gyro - self.bg
        fc_all = accel - self.ba
        dt_all = np.diff(np.concatenate([[self.t_ns], t_ns])).astype(float) * 1e-9
        # attitude and world acceleration of every pending sample (the look-ahead ones are computed
        # again with the next batch, from the same start)
        if c.use_ins_attitude and q_ins is not None:
            q_all = qnormalize(q_ins)
        else:
            w_prev = wc_all[:1] if self._w_prev is None else self._w_prev[None, :]
            w_mid = 0.5 * (np.concatenate([w_prev, wc_all[:-1]]) + wc_all)
            q_all = qnormalize(qmul(self.q, qcumprod(qexp(w_mid * dt_all[:, None]))))
        a_all = qrotate(q_all, fc_all) + self.g
        use_still = c.zupt or c.rebias_while_still
        if use_still:
            quiet, calm = self._quiet(a_all, wc_all)
        else:
            quiet = calm = np.zeros(m, dtype=bool)
        if final and use_still and m >= W:
            quiet[m - W + 1:] = quiet[m - W]
            calm[m - W + 1:] = calm[m - W]
        if n < m:
            self._tail = (t_ns[n:], gyro[n:], accel[n:], None if q_ins is None else q_ins[n:])
        else:
            self._tail = None
        t_ns = t_ns[:n]
        wc, still, calm = wc_all[:n], quiet[:n], calm[:n]
        dt, q, a = dt_all[:n], q_all[:n], a_all[:n]
        a_prev = a[:1] if self._a_prev is None else self._a_prev[None, :]
        dv = 0.5 * (np.concatenate([a_prev, a[:-1]]) + a) * dt[:, None]
        zupt = still if c.zupt else np.zeros(n, dtype=bool)
        C = np.cumsum(dv, axis=0)
        if zupt.any():
            last = np.maximum.accumulate(np.where(zupt, np.arange(n), -1))
            base = np.where((last >= 0)[:, None], C[np.maximum(last, 0)], -self.v[None, :])
            v = C - base
        else:
            v = self.v[None, :] + C
        v_prev = np.concatenate([self.v[None, :], v[:-1]])
        p = self.p[None, :] + np.cumsum(0.5 * (v_prev + v) * dt[:, None], axis=0)

        P0 = self.P.copy()
        self._propagate_cov(float(dt.sum()), (a - self.g).mean(axis=0), bool(zupt.any()))
        self.q, self.v, self.p = q[-1].copy(), v[-1].copy(), p[-1].copy()
        self.t_ns = int(t_ns[-1])
        self._w_prev, self._a_prev = wc[-1].copy(), a[-1].copy()
        if not c.use_ins_attitude:
            self._correct_tilt(a, dt, still)
        if c.rebias_while_still:
            self._rebias_with_margin(calm, wc, a, dt, final)
        return BatchResult(np.asarray(t_ns), p, v, q, wc, still, P0, self.P.copy())

    def _correct_tilt(self, a: F, dt: F, still: NDArray[np.bool_]) -> None:
        tau = self.c.still_tilt_time_constant_s if still.all() else self.c.tilt_time_constant_s
        if tau is None:
            return
        f_world = (a - self.g).mean(axis=0)
        norm = float(np.sqrt(f_world @ f_world))
        if abs(norm - self.c.gravity_m_s2) > self.c.tilt_accel_gate_m_s2:
            return
        axis = np.array([f_world[1] / norm, -f_world[0] / norm, 0.0])  # (f / |f|) x z
        s = float(np.hypot(axis[0], axis[1]))
        if s < 1e-15:
            return
        angle = float(np.arctan2(s, float(f_world[2] / norm)))
        gain = min(1.0, float(dt.sum()) / tau)
        dq = qexp(axis / s * angle * gain)
        self.q = qnormalize(qmul(dq, self.q))
        # the correction removes part of the tilt uncertainty (horizontal axes)
        self.P[0:2, 0:2] *= (1.0 - gain)
        self.P[0:2, 0:2] += np.eye(2) * (gain * self.c.accel_noise_density / self.c.gravity_m_s2) ** 2

    def _rebias_with_margin(self, calm: NDArray[np.bool_], wc: F, a: F, dt: F, final: bool) -> None:
        """Re-estimate biases from calm samples that stay calm for ``rebias_margin`` more samples.

        The last calm samples before the wearer starts moving see the first, gentle part of the
        motion; they are left out.  Samples wait here until ``rebias_margin`` later flags are known.
        """
        M = self.c.rebias_margin
        pc, pw, pa, pd = self._rb
        calm = np.concatenate([pc, calm])
        wc = np.concatenate([pw, wc])
        a = np.concatenate([pa, a])
        dt = np.concatenate([pd, dt])
        k = len(calm) - M  # flags decidable for samples [0, k)
        if k <= 0:
            self._rb = (calm, wc, a, dt) if not final else self._rb_empty()
            return
        bad = np.concatenate([[0], np.cumsum(~calm)])
        ok = (bad[M + 1: k + M + 1] - bad[:k]) == 0  # calm[j .. j + M] all true
        if ok.any():
            self._rebias(wc[:k][ok], a[:k][ok], float(dt[:k][ok].sum()))
        self._rb = self._rb_empty() if final else (calm[k:], wc[k:], a[k:], dt[k:])

    @staticmethod
    def _rb_empty() -> tuple[NDArray[np.bool_], F, F, F]:
        return np.zeros(0, dtype=bool), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)

    def _rebias(self, w_still: F, a_still: F, t_still_s: float) -> None:
        alpha = min(1.0, t_still_s / self.c.bias_time_constant_s)
        self.bg = self.bg + alpha * w_still.mean(axis=0)
        # the gyro-bias error shrinks towards that of a mean over t_still of white noise
        keep = 1.0 - alpha
        self.P[9:12, :] *= keep
        self.P[:, 9:12] *= keep
        self.P[9:12, 9:12] += np.eye(3) * alpha * self.c.gyro_noise_density**2 / max(t_still_s, 1e-9)
        # vertical residual acceleration while still is accelerometer bias along gravity
        res_z = float(a_still[:, 2].mean())
        q_inv = np.array([-self.q[0], -self.q[1], -self.q[2], self.q[3]])
        self.ba = self.ba + alpha * qrotate(q_inv, np.array([0.0, 0.0, res_z]))

    def _propagate_cov(self, T: float, f_world: F, zupt: bool) -> None:
        """P <- Phi P Phi^T + Q over the batch (mean specific force and end attitude of the batch).

        Error state x = (dtheta, dv, dp, dbg, dba), world-frame attitude error:

            dtheta' = -R dbg - R n_g          dv' = -[f]x dtheta - R dba - R n_a      dp' = dv
            dbg' = n_bg (random walk)          dba' = n_ba (random walk)

        Phi = I + F T + F^2 T^2/2 + F^3 T^3/6 (F^4 = 0).
        """
        c = self.c
        R = _rotmat(self.q)
        Fm = np.zeros((15, 15))
        Fm[0:3, 9:12] = -R
        Fm[3:6, 0:3] = -hat(f_world)
        Fm[3:6, 12:15] = -R
        Fm[6:9, 3:6] = np.eye(3)
        F2 = Fm @ Fm
        Phi = np.eye(15) + Fm * T + F2 * (0.5 * T * T) + (F2 @ Fm) * (T**3 / 6.0)
        q = np.empty(15)
        q[0:3] = c.gyro_noise_density**2 * T + self.extra_theta_var
        q[3:6] = c.accel_noise_density**2 * T + self.extra_v_var
        q[6:9] = 0.0
        q[9:12] = c.gyro_random_walk**2 * T
        q[12:15] = c.accel_random_walk**2 * T
        self.extra_theta_var = self.extra_v_var = 0.0
        P = Phi @ self.P @ Phi.T
        P[np.diag_indices(15)] += q
        if c.use_ins_attitude:
            # the attitude is the INS's: its error is the INS's, not an integral of ours
            P[0:3, :] = 0.0
            P[:, 0:3] = 0.0
            P[0:3, 0:3] = np.eye(3) * c.ins_attitude_sigma_rad**2
        if zupt:
            # Kalman update with a zero-velocity measurement: H = [0 I 0 0 0], R = sigma^2 I
            S = P[3:6, 3:6] + np.eye(3) * c.zupt_sigma_m_s**2
            K = P[:, 3:6] @ np.linalg.inv(S)
            P = P - K @ P[3:6, :]
        self.P = 0.5 * (P + P.T)

    # -- control ---------------------------------------------------------------------------------

    def shift(self, dp: F, dv: F, t_from_ns: int, t_zupt_ns: int | None) -> None:
        """Apply a position/velocity change made at ``t_from_ns`` to the current state.

        The state is linear in the initial position and velocity, so changing them at an earlier
        time shifts the present by ``dp + dv * (t_end - t_from)`` with ``t_end`` the first
        zero-velocity update since then (after which the velocity no longer carries the change).
        """
        assert self.t_ns is not None
        t_end = self.t_ns if t_zupt_ns is None else min(t_zupt_ns, self.t_ns)
        self.p = self.p + dp + dv * max(0.0, (t_end - t_from_ns) * 1e-9)
        if t_zupt_ns is None:
            self.v = self.v + dv


def _rotmat(q: F) -> F:
    """The rotation matrix of one unit quaternion (xyzw)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class History:
    """The last few seconds of per-sample ``(t, p, v, still)``, for controls stamped in the past."""

    def __init__(self, seconds: float) -> None:
        self.span_ns = int(seconds * 1e9)
        self.blocks: deque[BatchResult] = deque()

    def add(self, b: BatchResult) -> None:
        self.blocks.append(b)
        while len(self.blocks) > 1 and b.t_ns[-1] - self.blocks[1].t_ns[0] > self.span_ns:
            self.blocks.popleft()

    def at(self, t_ns: int) -> tuple[F, F, int | None] | None:
        """``(p, v)`` of the latest sample at or before ``t_ns`` and the time of the first ZUPT after it.

        None when ``t_ns`` is older than the history.
        """
        if not self.blocks:
            return None
        t = np.concatenate([b.t_ns for b in self.blocks])
        if t_ns < t[0]:
            return None
        k = int(np.searchsorted(t, t_ns, side="right")) - 1
        p = np.concatenate([b.p for b in self.blocks])[k]
        v = np.concatenate([b.v for b in self.blocks])[k]
        after = np.flatnonzero(np.concatenate([b.still for b in self.blocks])[k + 1:])
        return p.copy(), v.copy(), (int(t[k + 1 + after[0]]) if len(after) else None)

    def shift(self, dp: F, dv: F, t_from_ns: int, t_zupt_ns: int | None) -> None:
        """Apply the same change to the stored samples after ``t_from_ns`` (for later controls)."""
        for b in self.blocks:
            after = b.t_ns > t_from_ns
            if not after.any():
                continue
            t_end = b.t_ns if t_zupt_ns is None else np.minimum(b.t_ns, t_zupt_ns)
            span = np.maximum(0, t_end - t_from_ns) * 1e-9
            b.p[after] += dp + dv[None, :] * span[after][:, None]
            if t_zupt_ns is None:
                b.v[after] += dv
            else:
                b.v[after & (b.t_ns < t_zupt_ns)] += dv
