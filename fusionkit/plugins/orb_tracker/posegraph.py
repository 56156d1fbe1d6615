"""Sim3 geometry for loop closure: a RANSAC similarity between two keyframes' map points, and a Sim3
pose-graph optimization over keyframes.

Poses are similarities ``S_c_w`` (world -> camera, :class:`fusionkit.core.frames.Sim3`): monocular
drift is a drift of scale as well as of position and heading, so a loop correction moves keyframes by
similarities and is distributed along the graph with 7 degrees of freedom per keyframe.

Pose graph: each edge ``(i, j)`` carries a measured relative similarity ``S_ij = S_i_w S_j_w^-1`` (the
camera ``j`` seen from ``i``); its residual is the error similarity ``E = S_ij_meas^-1 S_i_w S_j_w^-1``
written as (rotation vector of ``E.R``, ``E.t``, ``log E.s``), zero when the edge is met.  Each free
keyframe is updated on the left, ``S_i_w <- Sim3(e^sigma, exp(phi), rho) S_i_w``; Levenberg-Marquardt
with the Jacobian blocks by forward differences batched over the edges, and sparse normal equations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import Sim3, exp_so3, inv_se3
from fusionkit.errors import InputError
from fusionkit.eval.align import umeyama

__all__ = ["PoseGraphEdge", "optimize_pose_graph", "ransac_sim3", "relative", "rigid_relative", "se3_from_sim3",
           "sim3_from_se3", "sim3_inliers"]

Arr = NDArray[np.float64]
CHI2_2DOF_99 = 9.21


def sim3_from_se3(T: Arr) -> Sim3:
    return Sim3(1.0, np.asarray(T[:3, :3], float), np.asarray(T[:3, 3], float))


def se3_from_sim3(S: Sim3) -> Arr:
    """The rigid pose ``T_c_w`` of a similarity ``S_c_w`` (the world scaled into the camera's units)."""
    T = np.eye(4)
    T[:3, :3] = S.R
    T[:3, 3] = S.t / S.s
    return T


def _project(P_c: Arr, K: Arr) -> tuple[Arr, Arr]:
    z = P_c[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    return np.stack([K[0, 0] * P_c[:, 0] / zs + K[0, 2], K[1, 1] * P_c[:, 1] / zs + K[1, 2]], axis=1), z


def sim3_inliers(S12: Sim3, P1: Arr, P2: Arr, uv1: Arr, uv2: Arr, sig2_1: Arr, sig2_2: Arr,
                 K: Arr, max_rel_3d: float = 0.2) -> NDArray[np.bool_]:
    """Matches whose points, mapped by ``S12`` (camera 2 -> camera 1) and back, reproject onto both
    keypoints within the 99 % chi-square gate (2 DoF) and land within ``max_rel_3d`` of their depth of
    the matched point.  The 3D gate matters when both cameras stand at the same place: then every
    scale reprojects alike, and only the points' depths tell the scale."""
    Q1 = S12.apply(P2)
    a, z1 = _project(Q1, K)
    b, z2 = _project(S12.inverse().apply(P1), K)
    e1 = ((a - uv1) ** 2).sum(1) / sig2_1
    e2 = ((b - uv2) ** 2).sum(1) / sig2_2
    near = np.linalg.norm(Q1 - P1, axis=1) < max_rel_3d * np.linalg.norm(P1, axis=1)
    return (z1 > 0) & (z2 > 0) & (e1 < CHI2_2DOF_99) & (e2 < CHI2_2DOF_99) & near


def ransac_sim3(P1: Arr, P2: Arr, uv1: Arr, uv2: Arr, sig2_1: Arr, sig2_2: Arr, K: Arr, *,
                iterations: int = 300, min_inliers: int = 20,
                rng: np.random.Generator | None = None) -> tuple[Sim3 | None, NDArray[np.bool_]]:
    """``S12`` (camera 2 -> camera 1) from matched points in each camera's frame (``P1[i] ~ S12 P2[i]``):
    Umeyama on random 3-point samples, inliers by reprojection in both images, refit on the inliers.
    Returns (None, mask) when fewer than ``min_inliers`` agree."""
    n = len(P1)
    best = np.zeros(n, dtype=bool)
    if n < max(3, min_inliers):
        return None, best
    rng = rng if rng is not None else np.random.default_rng(0)
    best_S: Sim3 | None = None
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        try:
            S = umeyama(P2[idx], P1[idx], with_scale=True)
        except InputError:
            continue
        if not np.isfinite(S.s) or S.s <= 0:
            continue
        inl = sim3_inliers(S, P1, P2, uv1, uv2, sig2_1, sig2_2, K)
        if inl.sum() > best.sum():
            best, best_S = inl, S
            if best.sum() > 0.9 * n:
                break
    if best_S is None or best.sum() < min_inliers:
        return None, best
    for _ in range(2):  # refit on the inliers
        try:
            S = umeyama(P2[best], P1[best], with_scale=True)
        except InputError:
            break
        inl = sim3_inliers(S, P1, P2, uv1, uv2, sig2_1, sig2_2, K)
        if inl.sum() < best.sum():
            break
        best, best_S = inl, S
    return best_S, best


@dataclass(frozen=True)
class PoseGraphEdge:
    """A relative similarity ``S_ij = S_i_w S_j_w^-1`` between keyframes ``i`` and ``j`` (node indices)."""

    i: int
    j: int
    S_ij: Sim3
    weight: float = 1.0


def _left_update(S0: Sim3, x: Arr) -> Sim3:
    R = exp_so3(x[:3])
    s = float(np.exp(x[6]))
    return Sim3(s * S0.s, R @ S0.R, s * R @ S0.t + x[3:6])


# ---- batched similarities: (s (E,), R (E,3,3), t (E,3))
_Batch = tuple[Arr, Arr, Arr]


def _stack(poses: list[Sim3]) -> _Batch:
    return (np.array([p.s for p in poses], dtype=float), np.stack([p.R for p in poses]),
            np.stack([p.t for p in poses]))


def _compose(a: _Batch, b: _Batch) -> _Batch:
    return a[0] * b[0], a[1] @ b[1], a[0][:, None] * np.einsum("nij,nj->ni", a[1], b[2]) + a[2]


def _inverse(a: _Batch) -> _Batch:
    Rt = np.transpose(a[1], (0, 2, 1))
    return 1.0 / a[0], Rt, -np.einsum("nij,nj->ni", Rt, a[2]) / a[0][:, None]


def _update(a: _Batch, x: Arr) -> _Batch:
    """Left update of each similarity by ``x`` (E, 7) = (phi, rho, sigma)."""
    R = Rotation.from_rotvec(x[:, :3]).as_matrix()
    s = np.exp(x[:, 6])
    return s * a[0], R @ a[1], s[:, None] * np.einsum("nij,nj->ni", R, a[2]) + x[:, 3:6]


def _edge_residuals(Minv: _Batch, Si: _Batch, Sj: _Batch) -> Arr:
    E = _compose(_compose(Minv, Si), _inverse(Sj))
    return np.concatenate([Rotation.from_matrix(E[1]).as_rotvec(), E[2], np.log(np.maximum(E[0], 1e-12))[:, None]],
                          axis=1)


def optimize_pose_graph(poses: list[Sim3], edges: list[PoseGraphEdge], fixed: set[int], *,
                        max_iterations: int = 20, max_nfev: int | None = None) -> list[Sim3]:
    """Similarities ``S_i_w`` that best meet the edges, the ``fixed`` nodes held; returns all nodes.

    Levenberg-Marquardt on the 7-vector left updates of the free nodes: the Jacobian blocks of each
    edge are forward differences, batched over all edges; the normal equations are sparse (scipy)."""
    from scipy.sparse import coo_matrix, diags
    from scipy.sparse.linalg import spsolve

    if max_nfev is not None:
        max_iterations = max_nfev
    n = len(poses)
    free = [i for i in range(n) if i not in fixed]
    if not free or not edges:
        return list(poses)
    slot = np.full(n, -1, dtype=np.int64)
    slot[free] = np.arange(len(free))
    ei = np.array([e.i for e in edges])
    ej = np.array([e.j for e in edges])
    sw = np.sqrt(np.array([e.weight for e in edges]))[:, None]
    Minv = _stack([e.S_ij.inverse() for e in edges])
    X = np.zeros((n, 7))
    base = _stack(poses)

    def take(b: _Batch, idx: NDArray[np.int64]) -> _Batch:
        return b[0][idx], b[1][idx], b[2][idx]

    def residuals(Xc: Arr) -> Arr:
        S = _update(base, Xc)
        return _edge_residuals(Minv, take(S, ei), take(S, ej)) * sw

    r = residuals(X)
    cost = float((r * r).sum())
    lam = 1e-4
    h = 1e-6
    E = len(edges)
    rows_b = (np.arange(E)[:, None, None] * 7 + np.arange(7)[None, :, None]) * np.ones((1, 1, 7), dtype=np.int64)
    for _ in range(max_iterations):
        S = _update(base, X)
        Si, Sj = take(S, ei), take(S, ej)
        r0 = _edge_residuals(Minv, Si, Sj) * sw
        rows, cols, vals = [], [], []
        for side, idx, other in ((0, ei, Sj), (1, ej, Si)):
            sl = slot[idx]
            keep = sl >= 0
            if not keep.any():
                continue
            J = np.empty((E, 7, 7))
            for d in range(7):
                Xp = X[idx].copy()
                Xp[:, d] += h
                Sp = _update(take(base, idx), Xp)
                rp = (_edge_residuals(Minv, Sp, other) if side == 0 else _edge_residuals(Minv, other, Sp)) * sw
                J[:, :, d] = (rp - r0) / h
            c = (sl[:, None, None] * 7 + np.arange(7)[None, None, :]) * np.ones((1, 7, 1), dtype=np.int64)
            rows.append(rows_b[keep].ravel())
            cols.append(c[keep].ravel())
            vals.append(J[keep].ravel())
        Jm = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(7 * E, 7 * len(free))).tocsr()
        g = Jm.T @ r0.ravel()
        Hm = (Jm.T @ Jm).tocsc()
        dH = Hm.diagonal()
        improved = False
        for _ in range(8):
            dx = spsolve((Hm + diags(lam * np.maximum(dH, 1e-9))).tocsc(), -g)
            Xn = X.copy()
            Xn[free] += dx.reshape(-1, 7)
            rn = residuals(Xn)
            cn = float((rn * rn).sum())
            if np.isfinite(cn) and cn < cost:
                improved = True
                rel = (cost - cn) / max(cost, 1e-300)
                X, cost = Xn, cn
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 5.0
        if not improved or rel < 1e-8:
            break
    S = _update(base, X)
    return [Sim3(float(S[0][i]), S[1][i], S[2][i]) for i in range(n)]


def relative(S_i: Sim3, S_j: Sim3) -> Sim3:
    """``S_ij = S_i S_j^-1``."""
    return S_i @ S_j.inverse()


def rigid_relative(T_i_w: Arr, T_j_w: Arr) -> Sim3:
    return sim3_from_se3(T_i_w @ inv_se3(T_j_w))
