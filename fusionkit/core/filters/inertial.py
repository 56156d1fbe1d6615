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
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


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
    t = np.sqrt(t2)
    return float(np.sin(t) / t)


def _cosc(t2: float) -> float:
    """``(1 - cos t)/t²`` for ``t² = t2`` (series near 0)."""
    if t2 < 1e-8:
        return 0.5 - t2 / 24.0
    return float((1.0 - np.cos(np.sqrt(t2))) / t2)


def _right_jacobian(K: F, K2: F, w2: float, c: float) -> F:
    """``J_r(c w)`` given ``K = [w]×``, ``K2 = K K`` and ``w2 = |w|²`` (shares them across calls)."""
    t2 = w2 * c * c
    if t2 < 1e-8:
        a, b = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        t = np.sqrt(t2)
        a, b = float((1.0 - np.cos(t)) / t2), float((t - np.sin(t)) / (t2 * t))
    return _EYE3 - (a * c) * K + (b * c * c) * K2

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
        self._scale = layout.slice("scale") if "scale" in layout else None
        self._maps = [layout.slice(b.name) for b in layout if b.kind == "pose"]
        self._q_dt = -1.0
        self._q = np.zeros((n, n))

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
        vals = x.values
        w = u.gyro_rad_s - vals["bg"]
        f = u.accel_m_s2 - vals["ba"]
        R = vals["R"]
        # one skew matrix serves Exp(ω dt/2), Exp(ω dt) and both right Jacobians (Rodrigues' coefficients)
        K = skew(w)
        K2 = K @ K
        th2 = float(w @ w)
        h = 0.5 * dt
        E = _EYE3 + _sinc(th2 * h * h) * h * K + _cosc(th2 * h * h) * (h * h) * K2  # Exp(ω dt/2)
        R_half = R @ E  # the attitude at mid-interval rotates the specific force
        a = R_half @ f + self.g
        out = State.__new__(State)  # shallow: block values are never changed in place
        out.layout = x.layout
        out.values = dict(vals)
        out.values["R"] = R_half @ E  # Exp(ω dt) = Exp(ω dt/2)²
        out.values["p"] = vals["p"] + vals["v"] * dt + (0.5 * dt * dt) * a
        out.values["v"] = vals["v"] + a * dt
        if not with_jacobian:
            return out, None
        Fm = self._I.copy()
        ip, iv, ith, iba, ibg = self._ip, self._iv, self._ith, self._iba, self._ibg
        Rf = R_half @ skew(f)
        da_dth = -R @ skew(E @ f)  # ∂a/∂δθ = -R½ [f]× Eᵀ = -R [E f]×
        da_dbg = Rf @ _right_jacobian(K, K2, th2, h) * h  # ∂a/∂δb_g
        d2 = 0.5 * dt * dt
        Fm[ip:ip + 3, iv:iv + 3] = _EYE3 * dt
        Fm[ip:ip + 3, ith:ith + 3] = d2 * da_dth
        Fm[ip:ip + 3, iba:iba + 3] = -d2 * R_half
        Fm[ip:ip + 3, ibg:ibg + 3] = d2 * da_dbg
        Fm[iv:iv + 3, ith:ith + 3] = dt * da_dth
        Fm[iv:iv + 3, iba:iba + 3] = -dt * R_half
        Fm[iv:iv + 3, ibg:ibg + 3] = dt * da_dbg
        Fm[ith:ith + 3, ith:ith + 3] = (E @ E).T
        Fm[ith:ith + 3, ibg:ibg + 3] = -dt * _right_jacobian(K, K2, th2, dt)
        return out, Fm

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
        if self._scale is not None and nz.scale_random_walk > 0:
            Q[self._scale, self._scale] = nz.scale_random_walk**2 * dt
        if nz.map_random_walk > 0:
            for sl in self._maps:
                Q[sl, sl] = np.eye(6) * nz.map_random_walk**2 * dt
        return Q
