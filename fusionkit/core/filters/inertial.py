"""IMU-driven prediction of the navigation state (see :func:`fusionkit.core.state.imu_state_layout`).

With the sample's rate ``ω_m`` and specific force ``f_m`` held over ``dt`` (world z up,
``g = (0, 0, -gravity)``)::

    ω = ω_m - b_g,   f = f_m - b_a,   a = R Exp(ω dt/2) f + g     (mid-interval attitude)
    R⁺ = R Exp(ω dt)
    p⁺ = p + v dt + ½ a dt²
    v⁺ = v + a dt
    b_a⁺ = b_a,  b_g⁺ = b_g,  scale⁺ = scale,  vmap⁺ = vmap        (random walks)

Error-state Jacobian (right-perturbed rotation, ``[·]×`` the skew matrix, ``J_r`` SO(3)'s right Jacobian)::

    with E = Exp(ω dt/2), R½ = R E:
    ∂a/∂δθ = -R½ [f]× Eᵀ     ∂a/∂δb_a = -R½     ∂a/∂δb_g = R½ [f]× J_r(ω dt/2) dt/2
    ∂δp/∂δv = I dt,  ∂δp/∂(θ, b_a, b_g) = ½ dt² ∂a/∂(...),  ∂δv/∂(θ, b_a, b_g) = dt ∂a/∂(...)
    ∂δθ/∂δθ = Exp(ω dt)ᵀ                            ∂δθ/∂δb_g = -J_r(ω dt) dt

Process noise from the continuous densities (white accel ``σ_a``, gyro ``σ_g``, bias random walks
``σ_ba``, ``σ_bg``, scale random walk ``σ_s``) integrated over ``dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.state import State, StateLayout, exp_so3_fast

__all__ = ["ImuInput", "ImuNoise", "ImuProcessModel", "exp_so3_fast", "right_jacobian_so3", "skew"]

_EYE3 = np.eye(3)

F = NDArray[np.float64]


def skew(w: F) -> F:
    """``skew(w) @ v == cross(w, v)``."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def right_jacobian_so3(w: F) -> F:
    """``J_r(w)``: ``Exp(w + δ) ≈ Exp(w) Exp(J_r(w) δ)``."""
    theta2 = float(w @ w)
    K = skew(w)
    if theta2 < 1e-12:
        return _EYE3 - 0.5 * K + (K @ K) / 6.0
    theta = np.sqrt(theta2)
    return (_EYE3 - ((1.0 - np.cos(theta)) / theta2) * K
            + ((theta - np.sin(theta)) / (theta2 * theta)) * (K @ K))



def _sinc(t2: float) -> float:
    """``sin(t)/t`` for ``t² = t2`` (series near 0)."""
    if t2 < 1e-8:
        return 1.0 - t2 / 6.0
    t = math.sqrt(t2)
    return math.sin(t) / t


def _cosc(t2: float) -> float:
    """``(1 - cos t)/t²`` for ``t² = t2`` (series near 0)."""
    if t2 < 1e-8:
        return 0.5 - t2 / 24.0
    return (1.0 - math.cos(math.sqrt(t2))) / t2


def _rodrigues(d: float, a: float, b: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """The nine entries (row-major) of ``d I + a K + b K²`` for ``K = [(x, y, z)]×``."""
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    ax, ay, az = a * x, a * y, a * z
    xx, yy, zz = x * x, y * y, z * z
    return (d - b * (yy + zz), bxy - az, bxz + ay,
            bxy + az, d - b * (xx + zz), byz - ax,
            bxz - ay, byz + ax, d - b * (xx + yy))


def _rj_coefficients(t2: float) -> tuple[float, float]:
    """``((1 - cos t)/t², (t - sin t)/t³)`` for ``t² = t2``: ``J_r(v) = I - a [v]× + b [v]×²`` (series near 0)."""
    if t2 < 1e-8:
        return 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    t = math.sqrt(t2)
    return (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)


@dataclass(frozen=True)
class ImuInput:
    """One IMU sample as the process input: rate (rad/s) and specific force (m/s^2) in the IMU frame."""

    gyro_rad_s: F
    accel_m_s2: F
    gyro_saturated: bool = False  #: a reading at the gyro's limit: the true rate is unknown beyond it
    degraded: bool = False  #: not a measurement (e.g. a recording's interpolated gap): extra noise


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities (the Kalibr / EuRoC sensor.yaml convention)."""

    accel_noise_density: float = 2.0e-3  #: m/s^2/sqrt(Hz)
    gyro_noise_density: float = 1.7e-4  #: rad/s/sqrt(Hz)
    accel_random_walk: float = 3.0e-3  #: m/s^3/sqrt(Hz)
    gyro_random_walk: float = 1.9e-5  #: rad/s^2/sqrt(Hz)
    scale_random_walk: float = 0.0  #: (visual units per metre)/sqrt(s)
    map_random_walk: float = 0.0  #: m/sqrt(s) and rad/sqrt(s) on every vmap block
    saturated_rate_std: float = 5.0  #: rad/s, the rate error assumed while the gyro reads its limit
    degraded_rate_std: float = 0.2  #: rad/s, the rate error assumed for a degraded sample
    degraded_accel_std: float = 2.0  #: m/s^2, the acceleration error assumed for a degraded sample


class ImuProcessModel:
    """Strapdown propagation on ``layout`` (needs ``p``, ``v``, ``R``, ``ba``, ``bg``; others held)."""

    def __init__(self, layout: StateLayout, noise: ImuNoise, gravity_m_s2: float = 9.81) -> None:
        self.layout = layout
        self.noise_params = noise
        self.g = np.array([0.0, 0.0, -gravity_m_s2])
        self._ip = layout.slice("p").start
        self._iv = layout.slice("v").start
        self._ith = layout.slice("R").start
        self._iba = layout.slice("ba").start
        self._ibg = layout.slice("bg").start
        n = layout.size
        self._n = n
        self._I = np.eye(n)
        # every visual-scale block: ``scale`` and the per-map ``scale<i>`` blocks
        self._scales = [layout.slice(b.name) for b in layout
                        if b.name == "scale" or (b.name.startswith("scale") and b.name[5:].isdigit())]
        self._maps = [layout.slice(b.name) for b in layout if b.kind == "pose"]
        self._q_dt = -1.0
        self._q = np.zeros((n, n))
        # the Jacobian's non-identity rows (p, v, θ) and their columns (p, v, θ, b_a, b_g), 9 x 15
        ip = self._ip
        self._contiguous = (self._iv, self._ith, self._iba, self._ibg) == (ip + 3, ip + 6, ip + 9, ip + 12)
        self._rows, self._cols = slice(ip, ip + 9), slice(ip, ip + 15)
        r = np.concatenate([np.arange(3) + i for i in (ip, self._iv, self._ith)])
        c = np.concatenate([r, np.arange(3) + self._iba, np.arange(3) + self._ibg])
        self._ix = np.ix_(r, c)
        self._Fb0 = np.zeros((9, 15))
        self._Fb0_dt = -1.0

    def propagate(self, x: State, u: ImuInput, dt: float) -> State:
        return self._step(x, u, dt, False)[0]

    def jacobian(self, x: State, u: ImuInput, dt: float) -> F:
        Fm = self._step(x, u, dt, True)[1]
        assert Fm is not None
        return Fm

    def propagate_with_jacobian(self, x: State, u: ImuInput, dt: float) -> tuple[State, F]:
        """``(f(x, u, dt), F)`` from one evaluation of the shared terms (the EKF's hot path)."""
        out, Fm = self._step(x, u, dt, True)
        assert Fm is not None
        return out, Fm

    def _step(self, x: State, u: ImuInput, dt: float, with_jacobian: bool) -> tuple[State, F | None]:
        out, _, _, Fb = self._step_block(x, u, dt, with_jacobian)
        if Fb is None:
            return out, None
        Fm = self._I.copy()
        Fm[self._ix] = Fb
        return out, Fm

    def propagate_with_jacobian_block(self, x: State, u: ImuInput, dt: float) -> tuple[State, slice, slice, F]:
        """``(f(x, u, dt), rows, cols, F_b)``: ``F`` is the identity but for ``F[rows] = 0`` outside
        ``cols`` and ``F[rows, cols] = F_b`` (``p, v, θ`` by ``p, v, θ, b_a, b_g``: 9 x 15); the EKF
        then updates only those rows and columns of ``P``.  The same terms as ``jacobian``."""
        out, rows, cols, Fb = self._step_block(x, u, dt, True)
        assert Fb is not None
        if not self._contiguous:  # blocks apart: the whole matrix as the block
            Fm = self._I.copy()
            Fm[self._ix] = Fb
            return out, slice(0, self._n), slice(0, self._n), Fm
        return out, rows, cols, Fb

    def _step_block(self, x: State, u: ImuInput, dt: float,
                    with_jacobian: bool) -> tuple[State, slice, slice, F | None]:
        vals = x.values
        w = u.gyro_rad_s - vals["bg"]
        f = u.accel_m_s2 - vals["ba"]
        R = vals["R"]
        # Rodrigues' coefficients of Exp(ω dt/2), Exp(ω dt) and both right Jacobians, in floats, and
        # every small matrix of the step in one array: [E | [f]× | -dt Eᵀ | 0 | dt ½dt J_r(ω dt/2) | -dt J_r(ω dt)]
        wx, wy, wz = w.tolist()
        th2 = wx * wx + wy * wy + wz * wz
        h = 0.5 * dt
        hh = h * h
        e = _rodrigues(1.0, _sinc(th2 * hh) * h, _cosc(th2 * hh) * hh, wx, wy, wz)  # E = Exp(ω dt/2)
        if not with_jacobian:
            E = np.array((e[0:3], e[3:6], e[6:9]))
        else:
            fx, fy, fz = f.tolist()
            ja, jb = _rj_coefficients(th2 * hh)
            c = dt * h
            j3 = _rodrigues(c, -ja * h * c, jb * hh * c, wx, wy, wz)  # dt ½dt J_r(ω dt/2)
            ja, jb = _rj_coefficients(th2 * dt * dt)
            jd = _rodrigues(-dt, ja * dt * dt, -jb * dt * dt * dt, wx, wy, wz)  # -dt J_r(ω dt)
            m = -dt
            A = np.array(((e[0], e[1], e[2], 0.0, -fz, fy, m * e[0], m * e[3], m * e[6], 0.0, 0.0, 0.0,
                           j3[0], j3[1], j3[2], jd[0], jd[1], jd[2]),
                          (e[3], e[4], e[5], fz, 0.0, -fx, m * e[1], m * e[4], m * e[7], 0.0, 0.0, 0.0,
                           j3[3], j3[4], j3[5], jd[3], jd[4], jd[5]),
                          (e[6], e[7], e[8], -fy, fx, 0.0, m * e[2], m * e[5], m * e[8], 0.0, 0.0, 0.0,
                           j3[6], j3[7], j3[8], jd[6], jd[7], jd[8])))
            E = A[:, 0:3]
        R_half = R.dot(E)  # the attitude at mid-interval rotates the specific force
        a = R_half.dot(f) + self.g
        out = State.__new__(State)  # shallow: block values are never changed in place
        out.layout = x.layout
        new = dict(vals)
        out.values = new
        new["R"] = R_half.dot(E)  # Exp(ω dt) = Exp(ω dt/2)²
        v = vals["v"]
        new["p"] = v * dt + vals["p"] + a * (h * dt)
        new["v"] = a * dt + v
        if not with_jacobian:
            return out, self._rows, self._cols, None
        if dt != self._Fb0_dt:
            self._Fb0 = np.zeros((9, 15))
            self._Fb0[:, :9] = np.eye(9)
            self._Fb0[0:3, 3:6] = np.eye(3) * dt  # ∂δp/∂δv
            self._D = np.zeros((3, 9))
            self._D[:, 3:6] = np.eye(3) * -dt
            self._Fb0_dt = dt
        Fb = self._Fb0.copy()
        # ∂δv/∂(δθ, δb_a, δb_g) = dt ∂a = R½ ([f]× (-dt Eᵀ), -dt I, [f]× dt ½dt J_r(ω dt/2))
        dv = R_half.dot(A[:, 3:6].dot(A[:, 6:15]) + self._D)
        Fb[3:6, 6:15] = dv
        Fb[0:3, 6:15] = dv * h  # ∂δp = ½ dt² ∂a = (dt/2) ∂δv
        Fb[6:9, 6:9] = E.dot(E).T  # Exp(ω dt)ᵀ
        Fb[6:9, 12:15] = A[:, 15:18]
        return out, self._rows, self._cols, Fb

    def noise(self, x: State, u: ImuInput, dt: float) -> F:
        if dt != self._q_dt:
            self._q = self._noise(dt)
            self._q_dt = dt
        if not (u.gyro_saturated or u.degraded):
            return self._q
        nz = self.noise_params
        Q = self._q.copy()
        ith = np.arange(3) + self._ith
        if u.gyro_saturated:
            Q[ith, ith] += (nz.saturated_rate_std * dt) ** 2
        if u.degraded:
            iv = np.arange(3) + self._iv
            Q[ith, ith] += (nz.degraded_rate_std * dt) ** 2
            Q[iv, iv] += (nz.degraded_accel_std * dt) ** 2
        return Q

    def _noise(self, dt: float) -> F:
        nz = self.noise_params
        Q = np.zeros((self._n, self._n))
        qa = nz.accel_noise_density**2
        ip, iv, ith, iba, ibg = (np.arange(3) + i for i in (self._ip, self._iv, self._ith, self._iba, self._ibg))
        Q[ip, ip] = qa * dt**3 / 3.0
        Q[ip, iv] = Q[iv, ip] = qa * dt**2 / 2.0
        Q[iv, iv] = qa * dt
        Q[ith, ith] = nz.gyro_noise_density**2 * dt
        Q[iba, iba] = nz.accel_random_walk**2 * dt
        Q[ibg, ibg] = nz.gyro_random_walk**2 * dt
        if nz.scale_random_walk > 0:
            for sl in self._scales:
                Q[sl, sl] = nz.scale_random_walk**2 * dt
        if nz.map_random_walk > 0:
            for sl in self._maps:
                Q[sl, sl] = np.eye(6) * nz.map_random_walk**2 * dt
        return Q
