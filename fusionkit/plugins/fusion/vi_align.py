"""Visual-inertial alignment of a monocular map: its metric scale, the gravity direction, the body's
velocities and the accelerometer bias from a window of the map's poses and the IMU samples between them,
in the manner of the inertial initialisation of VINS-Mono and ORB-SLAM3, solved by maximum likelihood.

The IMU is integrated from the map's first pose (the inertial reset at the first keyframe) on an attitude
chain ``R_k`` that starts at the filter's attitude and follows the gyro (its bias from the filter).  Between
poses ``k`` and ``k+1`` (``Δt``) the specific force, rotated by the chain, gives ``α_k``, ``β_k`` and their
Jacobians in the accelerometer bias ``b_a`` (world frame, ``g = (-G φ_y, G φ_x, -G)`` with ``φ`` the small
tilt of the chain's start)::

    p_{k+1} = p_k + v_k Δt + ½ g Δt² + α_k + A_k b_a        (noise σ_a² Δt³/3)
    v_{k+1} = v_k + g Δt + β_k + B_k b_a                     (noise σ_a² Δt, cross σ_a² Δt²/2)
    R_wv z_k = s (p_k + R_k l) + c                            (noise σ_z, visual units)

with ``R_wv`` the map's rotation (chordal mean of ``R_k R_is R_vc,kᵀ``), ``l`` and ``R_is`` the camera in the
IMU frame, ``s`` the scale (visual units per metre) and ``c`` the map's offset.  For a fixed ``s`` this is a
linear least-squares problem in ``(p, v, b_a, φ, c)`` (sparse, banded); the scale is found by minimising
the profile of ``-2 log L`` over ``s`` (so the visual noise stays on the visual positions: no
errors-in-variables bias, as an inverse-scale linear form has).  Its sigma comes from the information
matrix of all the unknowns, scale included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar
from scipy.sparse.linalg import splu

from fusionkit.core.filters.inertial import exp_so3_fast

F = NDArray[np.float64]


@dataclass
class Alignment:
    """The result at the window's last pose (world frame of the chain, corrected by ``Q`` to gravity)."""

    t_ns: int  #: time of the window's last pose
    scale: float  #: visual units per metre
    scale_std: float  #: one sigma
    p: F  #: IMU position at t_ns, m (gravity-aligned world)
    v: F  #: IMU velocity at t_ns, m/s
    R: F  #: IMU attitude R_world_imu at t_ns
    ba: F  #: accelerometer bias, m/s^2
    R_wv: F  #: the map's rotation in the world
    p_wv: F  #: the map's origin (its first pose) in the world, m
    cov: F  #: covariance of u = (p, v, φ_x, φ_y, b_a, s, c) at the optimum, chain frame (15 x 15)
    tilt_rad: float  #: the chain's tilt correction |φ|, rad
    n_poses: int
    rotation_rms_rad: float  #: rms of the visual rotations about R_wv (a check of the extrinsic)
    u: F  #: the unknowns above at the optimum (chain frame)
    R_chain: F  #: the chain's attitude at t_ns
    R_wv_chain: F  #: the map's rotation in the chain frame

    def values(self, d: F, origin: F) -> tuple[F, F, F, F, float, F, F]:
        """``(p, v, R, b_a, s, R_wv, p_wv)`` in the gravity-aligned world for the unknowns moved by ``d``
        (15 entries as ``u``, then a world yaw ψ and a rotation ρ of the map frame: 19), with ``p_wv`` the
        world position of the map point ``origin`` (visual units)."""
        u = self.u + d[:15]
        Q = exp_so3_fast(np.array([u[6], u[7], 0.0])).T
        Z = exp_so3_fast(np.array([0.0, 0.0, d[15]])) @ Q
        s = float(u[11])
        R_wv = self.R_wv_chain @ exp_so3_fast(d[16:19])
        return (Z @ u[0:3], Z @ u[3:6], Z @ self.R_chain, u[8:11].copy(), s, Z @ R_wv,
                Z @ (R_wv @ origin - u[12:15]) / s)


class VisualInertialWindow:
    """Collects IMU samples and a map's poses from its first pose on, and aligns them on demand."""

    def __init__(self, R0: F, p0: F, v0: F, bg: F, T_imu_cam: F, gravity_m_s2: float, accel_noise: float,
                 position_std: float, metric_noise: bool, ba_std: float, tilt_std: float,
                 v0_std: float, bias_walk: float = 0.0, bias_segment_s: float = 1.0) -> None:
        self.R = R0.copy()
        self.p0, self.v0, self.bg = p0.copy(), v0.copy(), bg.copy()
        self.l, self.R_is = T_imu_cam[:3, 3].copy(), T_imu_cam[:3, :3].copy()
        self.G = gravity_m_s2
        self.sig_a = accel_noise
        self.sig_z, self.metric = position_std, metric_noise
        self.ba_std, self.tilt_std, self.v0_std = ba_std, tilt_std, v0_std
        self.bias_walk, self.bias_segment_s = bias_walk, bias_segment_s
        self.t_ns: int | None = None  # time the chain has reached
        self.u: tuple[F, F] | None = None  # the held sample (gyro - bg, accel)
        # running integrals since the last pose (world frame of the chain)
        self._alpha = np.zeros(3)
        self._beta = np.zeros(3)
        self._A = np.zeros((3, 3))
        self._B = np.zeros((3, 3))
        self._dt = 0.0
        self.t: list[int] = []
        self.z: list[F] = []
        self.R_vc: list[F] = []
        self.R_k: list[F] = []
        self.pre: list[tuple[float, F, F, F, F]] = []  # (Δt, α, A, β, B) from pose k to k+1

    # -- feeding ------------------------------------------------------------------------------------
    def _advance(self, t_ns: int) -> None:
        if self.t_ns is None:
            self.t_ns = t_ns
            return
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return
        if self.u is not None:
            w, f = self.u
            R_half = self.R @ exp_so3_fast(w * (0.5 * dt))
            a = R_half @ f
            # p += v dt + ½ a dt², v += a dt (with a = R½ (f - b_a): ∂a/∂b_a = -R½)
            self._alpha += self._beta * dt + 0.5 * a * dt * dt
            self._A += self._B * dt - 0.5 * R_half * dt * dt
            self._beta += a * dt
            self._B -= R_half * dt
            self.R = self.R @ exp_so3_fast(w * dt)
            self._dt += dt
        self.t_ns = t_ns

    def imu(self, t_ns: int, gyro_rad_s: F, accel_m_s2: F) -> None:
        """An IMU sample (held until the next one, as the filter holds it)."""
        if self.t_ns is not None and t_ns < self.t_ns:
            return
        self._advance(t_ns)
        self.u = (np.asarray(gyro_rad_s, dtype=float) - self.bg, np.asarray(accel_m_s2, dtype=float))

    def pose(self, t_ns: int, z_p: F, R_vc: F) -> None:
        """A tracker pose (camera position in visual units and R_vmap_cam)."""
        if self.t and t_ns <= self.t[-1]:
            return
        self._advance(t_ns)
        if self.t:
            self.pre.append((self._dt, self._alpha.copy(), self._A.copy(), self._beta.copy(), self._B.copy()))
        self._alpha[:] = 0.0
        self._beta[:] = 0.0
        self._A[:] = 0.0
        self._B[:] = 0.0
        self._dt = 0.0
        self.t.append(t_ns)
        self.z.append(np.asarray(z_p, dtype=float).copy())
        self.R_vc.append(np.asarray(R_vc, dtype=float).copy())
        self.R_k.append(self.R.copy())

    @property
    def span_s(self) -> float:
        return 0.0 if len(self.t) < 2 else (self.t[-1] - self.t[0]) * 1e-9

    # -- solving ------------------------------------------------------------------------------------
    def _map_rotation(self) -> tuple[F, float]:
        M = np.zeros((3, 3))
        for Rk, Rvc in zip(self.R_k, self.R_vc, strict=True):
            M += Rk @ self.R_is @ Rvc.T
        U, _, Vt = np.linalg.svd(M)
        D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
        R_wv = U @ D @ Vt
        err = [np.linalg.norm(_log(R_wv.T @ Rk @ self.R_is @ Rvc.T))
               for Rk, Rvc in zip(self.R_k, self.R_vc, strict=True)]
        return R_wv, float(np.sqrt(np.mean(np.square(err))))

    def _segments(self) -> F:
        """The accelerometer-bias segment of each interval (one bias for all when ``bias_walk`` is 0)."""
        t = (np.asarray(self.t[:-1]) - self.t[0]) * 1e-9
        if self.bias_walk <= 0:
            return np.zeros(len(t), dtype=int)
        return np.floor(t / self.bias_segment_s).astype(int)

    def _layout(self) -> tuple[int, int, int, int, int]:
        """``(n, iv, iphi, ic, iba)``: unknowns ``p (3N), v (3N), φ (2), c (3), b_a (3 per segment)``."""
        N = len(self.t)
        S = int(self._segments()[-1]) + 1 if len(self.t) > 1 else 1
        return 6 * N + 5 + 3 * S, 3 * N, 6 * N, 6 * N + 2, 6 * N + 5

    def _imu_rows(self) -> tuple[sp.csr_matrix, F]:
        """Whitened IMU and prior rows (independent of the scale)."""
        n, iv, iphi, _, iba0 = self._layout()
        K = len(self.pre)
        seg = self._segments()
        dt = np.array([q[0] for q in self.pre])
        al = np.array([q[1] for q in self.pre])
        Am = np.array([q[2] for q in self.pre])
        be = np.array([q[3] for q in self.pre])
        Bm = np.array([q[4] for q in self.pre])
        G = self.G
        kk = np.repeat(np.arange(K), 3)  # interval of each raw row
        ii = np.tile(np.arange(3), K)  # axis of each raw row
        dtr = dt[kk]
        # raw position rows: p_{k+1} - p_k - v_k dt - A b_a - ½ dt² g_φ = α + ½ g0 dt²
        # raw velocity rows: v_{k+1} - v_k - B b_a - dt g_φ = β + g0 dt      (g_φ = (-G φy, G φx, 0))
        pr: list[NDArray[Any]] = [3 * (kk + 1) + ii, 3 * kk + ii, iv + 3 * kk + ii]
        pv: list[F] = [np.ones(3 * K), -np.ones(3 * K), -dtr]
        vr: list[NDArray[Any]] = [iv + 3 * (kk + 1) + ii, iv + 3 * kk + ii]
        vv: list[F] = [np.ones(3 * K), -np.ones(3 * K)]
        iba = iba0 + 3 * seg[kk]
        for j in range(3):
            pr.append(iba + j)
            pv.append(-Am[kk, ii, j])
            vr.append(iba + j)
            vv.append(-Bm[kk, ii, j])
        phi_col = np.where(ii == 0, iphi + 1, iphi)  # x rows take φy, y rows φx; z rows none
        phi_sign = np.where(ii == 0, 1.0, -1.0) * (ii < 2)
        pr.append(phi_col)
        pv.append(phi_sign * 0.5 * dtr * dtr * G)
        vr.append(phi_col)
        vv.append(phi_sign * dtr * G)
        gz = np.where(ii == 2, -G, 0.0)
        bp = al[kk, ii] + 0.5 * gz * dtr * dtr
        bv = be[kk, ii] + gz * dtr
        rows_p = np.tile(np.arange(3 * K), len(pr))
        rows_v = np.tile(np.arange(3 * K), len(vr))
        P_raw = sp.csr_matrix((np.concatenate(pv), (rows_p, np.concatenate(pr))), shape=(3 * K, n))
        V_raw = sp.csr_matrix((np.concatenate(vv), (rows_v, np.concatenate(vr))), shape=(3 * K, n))
        # whitening per axis by the Cholesky factor of the (position, velocity) noise covariance
        sa2 = self.sig_a**2
        c11, c12, c22 = sa2 * dtr**3 / 3.0, sa2 * dtr**2 / 2.0, sa2 * dtr
        l11 = np.sqrt(c11)
        l21 = c12 / l11
        l22 = np.sqrt(np.maximum(c22 - l21**2, 1e-18))
        # L^-1 = [[1/l11, 0], [-l21/(l11 l22), 1/l22]]
        w11, w21, w22 = 1.0 / l11, -l21 / (l11 * l22), 1.0 / l22
        D = sp.diags
        A1 = D(w11) @ P_raw
        A2 = D(w21) @ P_raw + D(w22) @ V_raw
        b1 = w11 * bp
        b2 = w21 * bp + w22 * bv
        # priors: p_0 (the gauge), v_0, b_a, φ
        pri_cols = np.concatenate([np.arange(3), iv + np.arange(3), iba0 + np.arange(3), iphi + np.arange(2)])
        pri_w = np.concatenate([np.full(3, 1e3), np.full(3, 1.0 / self.v0_std), np.full(3, 1.0 / self.ba_std),
                                np.full(2, 1.0 / self.tilt_std)])
        pri_b = np.concatenate([1e3 * self.p0, self.v0 / self.v0_std, np.zeros(5)])
        A3 = sp.csr_matrix((pri_w, (np.arange(11), pri_cols)), shape=(11, n))
        parts, rhs = [A1, A2, A3], [b1, b2, pri_b]
        S = (n - iba0) // 3
        if S > 1:  # the bias walks between segments: (b_{j+1} - b_j) / (σ_w sqrt(T))
            w = 1.0 / (self.bias_walk * math.sqrt(self.bias_segment_s))
            r = np.arange(3 * (S - 1))
            cols = iba0 + r
            rows = np.concatenate([r, r])
            parts.append(sp.csr_matrix((np.concatenate([np.full(len(r), -w), np.full(len(r), w)]),
                                        (rows, np.concatenate([cols, cols + 3]))), shape=(len(r), n)))
            rhs.append(np.zeros(len(r)))
        return sp.vstack(parts).tocsr(), np.concatenate(rhs)

    def _visual_rows(self, s: float, y: F) -> tuple[sp.csr_matrix, F, F]:
        """Whitened visual rows ``s p_k + c = y_k - s R_k l`` and their derivative in ``s`` (given x)."""
        N = len(self.t)
        n, _, _, ic, _ = self._layout()
        wz = 1.0 / (self.sig_z * (s if self.metric else 1.0))
        r = np.arange(3 * N)
        rows = np.concatenate([r, r])
        cols = np.concatenate([r, ic + np.tile(np.arange(3), N)])
        vals = np.concatenate([np.full(3 * N, s * wz), np.full(3 * N, wz)])
        Rl = np.einsum("kij,j->ki", np.array(self.R_k), self.l)
        A = sp.csr_matrix((vals, (rows, cols)), shape=(3 * N, n))
        return A, ((y - s * Rl) * wz).ravel(), (Rl * wz).ravel()

    def _solve(self, s: float, y: F, imu: tuple[sp.csr_matrix, F]) -> tuple[float, F, sp.csr_matrix]:
        Av, bv, _ = self._visual_rows(s, y)
        A = sp.vstack([Av, imu[0]]).tocsr()
        b = np.concatenate([bv, imu[1]])
        At = A.T.tocsc()
        x = splu((At @ A).tocsc()).solve(At @ b)
        res = A @ x - b
        sig_z = self.sig_z * (s if self.metric else 1.0)
        return float(res @ res) + 6 * len(self.t) * math.log(sig_z), x, A

    def align(self, s_min: float = 1e-3, s_max: float = 1e3) -> Alignment | None:
        """Solve over the whole window; None while it has fewer than 10 poses."""
        N = len(self.t)
        if N < 10:
            return None
        R_wv, rot_rms = self._map_rotation()
        y = np.array([R_wv @ z for z in self.z])
        imu = self._imu_rows()
        grid = np.exp(np.linspace(math.log(s_min), math.log(s_max), 31))
        costs = [self._solve(float(g), y, imu)[0] for g in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        opt = minimize_scalar(lambda ls: self._solve(math.exp(ls), y, imu)[0],
                              bounds=(math.log(lo), math.log(hi)), method="bounded", options={"xatol": 1e-7})
        s = float(math.exp(opt.x))
        _, x, A = self._solve(s, y, imu)
        # the information of (x, s): the visual residual's derivative in s is (p_k + R_k l) / σ_z
        _, _, Rlw = self._visual_rows(s, y)
        wz = 1.0 / (self.sig_z * (s if self.metric else 1.0))
        col = np.zeros(A.shape[0])
        col[:3 * N] = x[:3 * N] * wz + Rlw
        J = sp.hstack([A, sp.csr_matrix(col[:, None])]).tocsc()
        info = (J.T @ J).tocsc()
        n = info.shape[0]
        _, iv, iphi, ic, _ = self._layout()
        iba = n - 4  # the latest bias segment (the scale is the last unknown)
        want = [3 * (N - 1) + i for i in range(3)] + [iv + 3 * (N - 1) + i for i in range(3)] + \
            [iphi, iphi + 1] + [iba + i for i in range(3)] + [n - 1] + [ic + i for i in range(3)]
        E = np.zeros((n, len(want)))
        E[want, range(len(want))] = 1.0
        cov = splu(info).solve(E)[want, :]
        cov = 0.5 * (cov + cov.T)
        phi = np.array([x[iphi], x[iphi + 1], 0.0])
        Q = exp_so3_fast(phi).T  # chain frame -> gravity-aligned world
        p_N, v_N = x[3 * (N - 1):3 * N], x[iv + 3 * (N - 1):iv + 3 * N]
        c = x[ic:ic + 3]
        p_wv = (R_wv @ self.z[0] - c) / s
        u = np.concatenate([p_N, v_N, phi[:2], x[iba:iba + 3], [s], c])
        return Alignment(self.t[-1], s, float(math.sqrt(max(cov[11, 11], 0.0))), Q @ p_N, Q @ v_N,
                         Q @ self.R_k[-1], x[iba:iba + 3].copy(), Q @ R_wv, Q @ p_wv, cov,
                         float(np.linalg.norm(phi)), N, rot_rms, u, self.R_k[-1].copy(), R_wv)


def _log(R: F) -> F:
    c = min(1.0, max(-1.0, (float(np.trace(R)) - 1.0) * 0.5))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return 0.5 * w if th < 1e-6 else w * (th / (2.0 * math.sin(th)))
