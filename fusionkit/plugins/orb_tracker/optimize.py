"""Geometry and optimization: triangulation, pose-only Gauss-Newton (Huber), local bundle adjustment.

Poses here are ``T_c_w`` (world -> camera, 4x4).  Reprojection residuals are in ideal pinhole pixels,
whitened by the keypoint's octave sigma (``sigma^2 = scale^(2 * octave)``), so the chi-square
thresholds of ORB-SLAM apply: 5.991 for 2 degrees of freedom at 95 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import exp_so3

__all__ = [
    "CHI2_2DOF",
    "BAProblem",
    "optimize_pose",
    "orthonormalize",
    "project_points",
    "solve_local_ba",
    "solve_local_ba_scipy",
    "triangulate",
]

Arr = NDArray[np.float64]
CHI2_2DOF = 5.991


def orthonormalize(T: Arr) -> Arr:
    """``T`` with its rotation block projected back onto SO(3) (SVD): products of poses drift off it."""
    out = np.array(T, dtype=float, copy=True)
    if out.ndim == 2:  # one pose (the common case): cv2's SVD, without numpy's per-call overhead
        _, U, Vt = cv2.SVDecomp(out[:3, :3])
        R = U @ Vt
        if np.linalg.det(R) < 0:
            R = (U * np.array([1.0, 1.0, -1.0])) @ Vt
        out[:3, :3] = R
        return out
    U, _, Vt = np.linalg.svd(out[..., :3, :3])
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    out[..., :3, :3] = (U * D[..., None, :]) @ Vt
    return out


def project_points(T_c_w: Arr, X_w: Arr, K: Arr) -> tuple[Arr, Arr]:
    """World points (N, 3) seen from ``T_c_w``: ideal pixels (N, 2) and depths (N,)."""
    X_c = X_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
    z = X_c[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([K[0, 0] * X_c[:, 0] / zs + K[0, 2], K[1, 1] * X_c[:, 1] / zs + K[1, 2]], axis=1)
    return uv, z


def triangulate(T1_c_w: Arr, T2_c_w: Arr, xn1: Arr, xn2: Arr) -> Arr:
    """Linear (DLT) triangulation of normalized image points (N, 2) in two views -> world points (N, 3)."""
    P1, P2 = T1_c_w[:3], T2_c_w[:3]
    # Each view gives two rows: x * P[2] - P[0], y * P[2] - P[1]; solve A X = 0 by SVD, batched.
    A = np.empty((len(xn1), 4, 4))
    A[:, 0] = xn1[:, :1] * P1[2] - P1[0]
    A[:, 1] = xn1[:, 1:2] * P1[2] - P1[1]
    A[:, 2] = xn2[:, :1] * P2[2] - P2[0]
    A[:, 3] = xn2[:, 1:2] * P2[2] - P2[1]
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1]
    w = X[:, 3:4]
    w = np.where(np.abs(w) > 1e-12, w, 1e-12)
    return X[:, :3] / w


def optimize_pose(T_c_w: Arr, X_w: Arr, uv: Arr, inv_sigma2: Arr, K: Arr, *, rounds: int = 4,
                  iterations: int = 10, prior_T_c_w: Arr | None = None,
                  prior_information: Arr | None = None) -> tuple[Arr, NDArray[np.bool_]]:
    """Pose-only Gauss-Newton with a Huber kernel; outliers re-classified each round (chi2 5.991).

    Update on the left: ``R <- exp(phi) R``, ``t <- exp(phi) t + rho``; the Jacobian of the residual
    ``r = pi(X_c) - uv`` is ``J_pi(X_c) @ [I | -hat(X_c)]``.
    ``prior_T_c_w`` with ``prior_information`` (6x6, ``[rho | phi]`` in the camera frame) adds a
    weighted pose prior (e.g. the IMU's prediction): the residual ``e = [t - R R_p^T t_p ; log(R R_p^T)]``
    of ``T T_p^-1``, Jacobian ``[[I, -hat(e_rho)], [0, I]]``, with a Huber kernel at chi2 12.59 (6 dof).
    Returns the optimized pose and the inlier mask.
    """
    T = np.array(T_c_w, dtype=np.float64, copy=True)
    n = len(X_w)
    inlier = np.ones(n, dtype=bool)
    if n < 4:
        return T, np.zeros(n, dtype=bool)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    delta2 = CHI2_2DOF
    Xh = np.ones((4, n))  # homogeneous world points as rows: one product gives the camera coordinates
    Xh[:3] = np.asarray(X_w, dtype=np.float64).T
    f = np.array([[fx], [fy]])
    c0 = np.array([[cx], [cy]]) - uv.T  # r = f * (x/z, y/z) + c0
    isig2 = np.ascontiguousarray(inv_sigma2, dtype=np.float64)
    # The Jacobian rows of the u and v residuals of a point are (fx/z) Bu and (fy/z) Bv with
    #   Bu = [1, 0, -x', -x'y, z + x'x, -y],  Bv = [0, 1, -y', -y'y - z, y'x, x]   (x' = x/z, y' = y/z),
    # which is J_pi(X_c) @ [I | -hat(X_c)] written out; B holds them as (6, {u, v}, n).
    B = np.zeros((6, 2, n))
    B[0, 0] = 1.0
    B[1, 1] = 1.0
    Bf = B.reshape(6, 2 * n)
    damp = 1e-9 * np.eye(6)
    ff = f * f
    res = np.empty((2, n))
    s2 = np.empty((2, n))
    BfS = np.empty_like(Bf)
    e2 = np.empty(n)
    w = np.empty(n)
    for _round in range(rounds):
        w_in = isig2 * inlier
        for _ in range(iterations):
            R, t = T[:3, :3], T[:3, 3]
            Xc = T[:3] @ Xh
            x, y = Xc[0], Xc[1]
            z = np.maximum(Xc[2], 1e-6)
            iz = 1.0 / z
            N = Xc[:2] * iz
            np.multiply(N, f, out=res)
            res += c0
            np.multiply(res[0], res[0], out=e2)  # (the same sums as einsum("ij,ij->j", res, res))
            e2 += res[1] * res[1]
            e2 *= isig2
            # Huber IRLS weight on the whitened error (sqrt(delta2 / e2) beyond delta2); outliers weigh nothing
            np.maximum(e2, 1e-300, out=w)
            np.divide(delta2, w, out=w)
            np.sqrt(w, out=w)
            np.minimum(1.0, w, out=w)
            w *= w_in
            np.negative(N, out=B[2])
            np.multiply(N, y, out=B[3])
            B[3, 1] += z
            np.negative(B[3], out=B[3])
            np.multiply(N, x, out=B[4])
            B[4, 0] += z
            np.negative(y, out=B[5, 0])
            B[5, 1] = x
            wz = w * iz
            np.multiply(ff, wz * iz, out=s2)
            np.multiply(Bf, s2.reshape(-1), out=BfS)
            H = BfS @ Bf.T  # sum of w J^T J
            np.multiply(res, f, out=s2)
            s2 *= wz
            g = Bf @ s2.reshape(-1)  # sum of w J^T r
            if prior_T_c_w is not None and prior_information is not None:
                Hp, gp = _pose_prior_terms(T, prior_T_c_w, prior_information)
                H = H + Hp
                g = g + gp
            # 6x6 normal equations by Cholesky (cv2: a fraction of numpy's per-call cost at this size)
            solved, sol = cv2.solve(H + damp, g.reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
            if not solved:
                try:
                    sol = np.linalg.solve(H + damp, g)
                except np.linalg.LinAlgError:
                    break
            dx = -sol.ravel()
            dR = cv2.Rodrigues(dx[3:])[0]  # exp_so3
            T[:3, 3] = dR @ t + dx[:3]
            T[:3, :3] = dR @ R
            if float(dx @ dx) < 1e-12:
                break
        uvp, z = project_points(T, X_w, K)
        e2 = ((uvp - uv) ** 2).sum(1) * isig2
        previous, inlier = inlier, (e2 < CHI2_2DOF) & (z > 0)
        if inlier.sum() < 6:
            break
        if np.array_equal(inlier, previous):
            break  # the same inliers again: another round would start where this one converged
    return orthonormalize(T), inlier


#: chi-square at 95 % for 6 degrees of freedom: the Huber threshold of a whitened pose prior
CHI2_6DOF = 12.592


def _pose_prior_terms(T: Arr, T_p: Arr, info: Arr) -> tuple[Arr, Arr]:
    """Normal-equation terms ``(J^T W J, J^T W e)`` of a pose prior on ``T`` (see :func:`optimize_pose`)."""
    E_R = T[:3, :3] @ T_p[:3, :3].T
    e_rho = T[:3, 3] - E_R @ T_p[:3, 3]
    e = np.concatenate([e_rho, cv2.Rodrigues(E_R)[0].ravel()])
    J = np.eye(6)
    J[0, 4], J[0, 5], J[1, 3], J[1, 5], J[2, 3], J[2, 4] = e_rho[2], -e_rho[1], -e_rho[2], e_rho[0], e_rho[1], -e_rho[0]
    chi2 = float(e @ info @ e)
    w = min(1.0, float(np.sqrt(CHI2_6DOF / chi2))) if chi2 > 0 else 1.0
    JW = J.T @ info * w
    return JW @ J, JW @ e


@dataclass
class BAProblem:
    """A local bundle adjustment: keyframe poses, points and the observations linking them.

    ``fixed`` marks poses held constant (gauge and the keyframes that only see local points).
    ``obs_kf``/``obs_pt`` index ``poses``/``points``; ``uv`` are ideal pixels, ``inv_sigma`` their 1/sigma.
    """

    poses: Arr  # (K, 4, 4) T_c_w
    fixed: NDArray[np.bool_]  # (K,)
    points: Arr  # (P, 3)
    obs_kf: NDArray[np.intp]
    obs_pt: NDArray[np.intp]
    uv: Arr  # (M, 2)
    inv_sigma: Arr  # (M,)
    #: relative-pose priors ``(i, j, T_p, information)``: ``T_i T_j^-1`` should be ``T_p`` (e.g. the IMU's
    #: motion between two keyframes), information 6x6 over ``[rho | phi]``; :func:`solve_local_ba` only
    rel_priors: tuple[tuple[int, int, Arr, Arr], ...] = ()


def solve_local_ba_scipy(prob: BAProblem, K: Arr, *, max_nfev: int = 15, sparse: bool = True,
                         should_stop: object = None) -> tuple[Arr, Arr, NDArray[np.bool_]]:
    """Refine free poses and all points with scipy's sparse trust-region least squares (Huber loss).

    ``sparse=False`` uses a dense Jacobian and an exact trust-region solve (small problems, as a reference).
    Parameters: per free keyframe a rotation vector ``phi`` (``R = exp(phi) R0``) and its translation;
    per point its 3 coordinates.  The Jacobian is finite-differenced with ``jac_sparsity`` (each
    residual depends on one pose and one point), so a handful of column groups suffice.
    Returns the new poses, points and the mask of observations whose chi-square is below 5.991.
    """
    free = np.flatnonzero(~prob.fixed)
    n_free, n_pts = len(free), len(prob.points)
    slot = -np.ones(len(prob.poses), dtype=np.intp)
    slot[free] = np.arange(n_free)
    R0 = prob.poses[:, :3, :3]
    x0 = np.concatenate([np.hstack([np.zeros((n_free, 3)), prob.poses[free, :3, 3]]).ravel(),
                         prob.points.ravel()])
    obs_slot = slot[prob.obs_kf]
    m = len(prob.obs_kf)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    def unpack(x: Arr) -> tuple[Arr, Arr, Arr]:
        pose_p = x[: 6 * n_free].reshape(n_free, 6)
        pts = x[6 * n_free:].reshape(n_pts, 3)
        R = R0.copy()
        t = prob.poses[:, :3, 3].copy()
        if n_free:
            R[free] = Rotation.from_rotvec(pose_p[:, :3]).as_matrix() @ R0[free]
            t[free] = pose_p[:, 3:]
        return R, t, pts

    def residuals(x: Arr) -> Arr:
        R, t, pts = unpack(x)
        Xc = np.einsum("mij,mj->mi", R[prob.obs_kf], pts[prob.obs_pt]) + t[prob.obs_kf]
        z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
        u = fx * Xc[:, 0] / z + cx
        v = fy * Xc[:, 1] / z + cy
        return (np.stack([u - prob.uv[:, 0], v - prob.uv[:, 1]], axis=1) * prob.inv_sigma[:, None]).ravel()

    rows = np.arange(2 * m)
    row_obs = rows // 2
    cols_list = []
    rows_list = []
    has_pose = obs_slot[row_obs] >= 0
    for k in range(6):
        rows_list.append(rows[has_pose])
        cols_list.append(6 * obs_slot[row_obs[has_pose]] + k)
    for k in range(3):
        rows_list.append(rows)
        cols_list.append(6 * n_free + 3 * prob.obs_pt[row_obs] + k)
    rr = np.concatenate(rows_list)
    cc = np.concatenate(cols_list)
    sparsity = csr_matrix((np.ones(len(rr), dtype=np.int8), (rr, cc)), shape=(2 * m, len(x0)))

    callback = None
    if callable(should_stop):
        def callback(intermediate_result: object) -> None:
            if should_stop():
                raise StopIteration

    res = least_squares(residuals, x0, jac="2-point", jac_sparsity=sparsity if sparse else None, method="trf",
                        loss="huber", f_scale=float(np.sqrt(CHI2_2DOF)), x_scale="jac", max_nfev=max_nfev,
                        tr_solver="lsmr" if sparse else "exact", xtol=1e-10, ftol=1e-10, callback=callback)
    R, t, pts = unpack(res.x)
    poses = prob.poses.copy()
    poses[:, :3, :3] = R
    poses[:, :3, 3] = t
    r = residuals(res.x).reshape(-1, 2)
    ok = (r * r).sum(1) < CHI2_2DOF
    return poses, pts, ok


def _rel_prior_terms(poses: Arr, priors: tuple[tuple[int, int, Arr, Arr], ...]) -> tuple[
        float, list[tuple[int, int, Arr, Arr, Arr, Arr]]]:
    """Huber cost of the relative-pose priors at ``poses`` and, per prior, ``(i, j, J_i, J_j, w W e)``
    pieces: the residual is the pose prior's of ``E = T_i T_j^-1`` against ``T_p`` (:func:`optimize_pose`);
    a left update of ``T_j`` moves ``E`` by ``-Ad_E`` of it."""
    cost = 0.0
    out = []
    delta = float(np.sqrt(CHI2_6DOF))
    for i, j, T_p, info in priors:
        E = poses[i] @ _inv(poses[j])
        E_R = E[:3, :3] @ T_p[:3, :3].T
        e_rho = E[:3, 3] - E_R @ T_p[:3, 3]
        e = np.concatenate([e_rho, cv2.Rodrigues(E_R)[0].ravel()])
        Ji = np.eye(6)
        Ji[0, 4], Ji[0, 5], Ji[1, 3] = e_rho[2], -e_rho[1], -e_rho[2]
        Ji[1, 5], Ji[2, 3], Ji[2, 4] = e_rho[0], e_rho[1], -e_rho[0]
        Ad = np.zeros((6, 6))
        Ad[:3, :3] = Ad[3:, 3:] = E[:3, :3]
        t = E[:3, 3]
        Ad[:3, 3:] = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]]) @ E[:3, :3]
        chi2 = float(e @ info @ e)
        c, w = _huber(np.array([chi2]), delta)
        cost += float(c[0])
        out.append((i, j, Ji, -Ji @ Ad, float(w[0]) * info, e))
    return cost, out


def _inv(T: Arr) -> Arr:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _segment_sum(index: NDArray[np.intp], values: Arr, n: int) -> Arr:
    """Rows of ``values`` summed by ``index`` into ``n`` rows (a sparse product: fast, unlike np.add.at)."""
    m = len(index)
    A = csr_matrix((np.ones(m), (index, np.arange(m))), shape=(n, m))
    return np.asarray(A @ values.reshape(m, -1))


def _huber(e2: Arr, delta: float) -> tuple[Arr, Arr]:
    """Huber cost of whitened squared errors and its IRLS weight."""
    e = np.sqrt(e2)
    cost = np.where(e <= delta, e2, 2.0 * delta * e - delta * delta)
    w = np.where(e <= delta, 1.0, delta / np.maximum(e, 1e-12))
    return cost, w


#: above this many entries (6 x free keyframes by 3 x points) the pose-point block W is kept sparse
DENSE_W_MAX = 4_000_000


def apply_pose_steps(poses: Arr, free: NDArray[np.intp], steps: Arr) -> Arr:
    """Poses ``(n, 4, 4)`` with the LM step ``(len(free), 6)`` = (translation, rotation) applied on the
    left to the free ones (the local and the global BA's update); a new array."""
    new_poses = poses.copy()
    for s_i, k in enumerate(free.tolist()):
        dR = exp_so3(steps[s_i, 3:])
        new_poses[k, :3, :3] = dR @ poses[k, :3, :3]
        new_poses[k, :3, 3] = dR @ poses[k, :3, 3] + steps[s_i, :3]
    return new_poses


def solve_local_ba(prob: BAProblem, K: Arr, *, max_iterations: int = 10,
                   should_stop: object = None) -> tuple[Arr, Arr, NDArray[np.bool_]]:
    """Levenberg-Marquardt over free poses and points, points eliminated by the Schur complement.

    Each observation's whitened residual ``r = (pi(R X + t) - uv) / sigma`` has the Jacobians
    ``J_c = J_pi [I | -hat(X_c)]`` (pose, left update as in :func:`optimize_pose`) and
    ``J_p = J_pi R`` (point).  Normal equations ``[U W; W^T V] [dc; dp] = -[g_c; g_p]`` are reduced
    to ``(U - W V^-1 W^T) dc = -g_c + W V^-1 g_p`` (dense, 6 x free keyframes), then
    ``dp = V^-1 (-g_p - W^T dc)``.  Huber weights (delta = sqrt(5.991)) are refreshed every iteration.

    The observations are put in keyframe order once, free keyframes first, so that each keyframe's
    rows are one slice: its camera-frame points and point Jacobians are one product with its rotation,
    its block of ``U`` one product of its rows, and the pose Jacobians exist only for the free
    keyframes' rows.  The per-observation 3 x 3 and 6 x 3 blocks are stacked matrix products, and the
    heavy products are few and large (BLAS on the (6 free keyframes x 3 points) block ``W``, dense
    unless it passes :data:`DENSE_W_MAX` entries, then scipy sparse), so the solver spends little time
    holding the GIL.  Same inputs and outputs as :func:`solve_local_ba_scipy`.
    """
    poses = prob.poses.copy()
    pts = prob.points.copy()
    n_kf, n_pt = len(poses), len(pts)
    free = np.flatnonzero(~prob.fixed)
    slot = -np.ones(n_kf, dtype=np.intp)
    slot[free] = np.arange(len(free))
    nf = len(free)
    m = len(prob.obs_kf)
    # keyframe order: the free keyframes (by slot) first, then the fixed ones
    rank = np.where(slot >= 0, slot, nf + np.arange(n_kf))
    order = np.argsort(rank[prob.obs_kf], kind="stable")
    okf, opt = prob.obs_kf[order], prob.obs_pt[order]
    uv, isg = prob.uv[order], prob.inv_sigma[order]
    kf_order = np.argsort(rank, kind="stable")  # keyframe indices in that order
    kf_bounds = np.searchsorted(rank[okf], rank[kf_order], side="left")
    kf_bounds = np.append(kf_bounds, m)
    mc = int(kf_bounds[nf]) if nf else 0  # the free keyframes' observations are rows [0, mc)
    s_hc, p_hc = slot[okf[:mc]], opt[:mc]
    delta = float(np.sqrt(CHI2_2DOF))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    sum_by_point = csr_matrix((np.ones(m), (opt, np.arange(m))), shape=(n_pt, m))
    # where each free observation's 6 x 3 block of W sits in the (6 nf, 3 n_pt) matrix
    w_rows = ((6 * s_hc[:, None, None] + np.arange(6)[None, :, None]) + np.zeros((1, 1, 3), np.intp)).ravel()
    w_cols = ((3 * p_hc[:, None, None] + np.arange(3)[None, None, :]) + np.zeros((1, 6, 1), np.intp)).ravel()
    dense = 18 * nf * n_pt <= DENSE_W_MAX
    w_flat = w_rows * (3 * n_pt) + w_cols
    blk = np.arange(nf)

    def as_matrix(blocks: Arr) -> Any:
        if dense:
            M = np.zeros(18 * nf * n_pt)
            M[w_flat] = blocks.ravel()
            return M.reshape(6 * nf, 3 * n_pt)
        return csr_matrix((blocks.ravel(), (w_rows, w_cols)), shape=(6 * nf, 3 * n_pt))

    def residuals(P: Arr, X: Arr) -> tuple[Arr, Arr]:
        """Whitened residuals (m, 2) and camera-frame points (m, 3), keyframe by keyframe."""
        Xw = X[opt]
        Xc = np.empty((m, 3))
        for j, k in enumerate(kf_order.tolist()):
            lo, hi = kf_bounds[j], kf_bounds[j + 1]
            if hi > lo:
                np.matmul(Xw[lo:hi], P[k, :3, :3].T, out=Xc[lo:hi])
                Xc[lo:hi] += P[k, :3, 3]
        z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
        r = np.empty((m, 2))
        r[:, 0] = (fx * Xc[:, 0] / z + cx - uv[:, 0]) * isg
        r[:, 1] = (fy * Xc[:, 1] / z + cy - uv[:, 1]) * isg
        return r, Xc

    rel = tuple(p for p in prob.rel_priors if slot[p[0]] >= 0 or slot[p[1]] >= 0)

    def total_cost(r: Arr, P: Arr) -> float:
        c = float(_huber((r * r).sum(1), delta)[0].sum())
        return c + _rel_prior_terms(P, rel)[0] if rel else c

    r, Xc = residuals(poses, pts)
    cost = total_cost(r, poses)
    lam = 1e-3
    for _ in range(max_iterations):
        if callable(should_stop) and should_stop():
            break
        w = _huber((r * r).sum(1), delta)[1]
        # whitened d(pi)/d(Xc) = [[a, 0, c], [0, d, e]]; J_p = d(pi)/d(Xc) R; J_c = d(pi)/d(Xc) [I | -hat(Xc)]
        x, y = Xc[:, 0], Xc[:, 1]
        z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
        iz = 1.0 / z
        a = fx * iz * isg
        c = -a * x * iz
        d = fy * iz * isg
        e = -d * y * iz
        Jpi = np.zeros((m, 2, 3))
        Jpi[:, 0, 0], Jpi[:, 0, 2], Jpi[:, 1, 1], Jpi[:, 1, 2] = a, c, d, e
        Jp = np.empty((m, 2, 3))
        for j, k in enumerate(kf_order.tolist()):
            lo, hi = kf_bounds[j], kf_bounds[j + 1]
            np.matmul(Jpi[lo:hi], poses[k, :3, :3], out=Jp[lo:hi])
        wJpT = (Jp * w[:, None, None]).transpose(0, 2, 1)
        V = np.asarray(sum_by_point @ (wJpT @ Jp).reshape(m, 9)).reshape(n_pt, 3, 3)
        gp = np.asarray(sum_by_point @ (wJpT @ r[:, :, None])[:, :, 0])
        off: list[tuple[int, int, Arr]] = []  # relative priors' off-diagonal blocks of the reduced system
        if nf:
            xc, yc, zc, ac, cc, dc_, ec = x[:mc], y[:mc], z[:mc], a[:mc], c[:mc], d[:mc], e[:mc]
            Jc = np.zeros((mc, 2, 6))
            Jc[:, 0, 0], Jc[:, 0, 2], Jc[:, 0, 3] = ac, cc, cc * yc
            Jc[:, 0, 4], Jc[:, 0, 5] = ac * zc - cc * xc, -ac * yc
            Jc[:, 1, 1], Jc[:, 1, 2], Jc[:, 1, 3] = dc_, ec, ec * yc - dc_ * zc
            Jc[:, 1, 4], Jc[:, 1, 5] = -ec * xc, dc_ * xc
            wJc = Jc * w[:mc, None, None]
            U = np.empty((nf, 6, 6))
            gc = np.empty((nf, 6))
            for s_i in range(nf):
                lo, hi = kf_bounds[s_i], kf_bounds[s_i + 1]
                wA = wJc[lo:hi].reshape(-1, 6)
                U[s_i] = wA.T @ Jc[lo:hi].reshape(-1, 6)
                gc[s_i] = wA.T @ r[lo:hi].reshape(-1)
            for i, j, Ji, Jj, Wp, ep in (_rel_prior_terms(poses, rel)[1] if rel else []):
                si, sj = int(slot[i]), int(slot[j])
                if si >= 0:
                    U[si] += Ji.T @ Wp @ Ji
                    gc[si] += Ji.T @ Wp @ ep
                if sj >= 0:
                    U[sj] += Jj.T @ Wp @ Jj
                    gc[sj] += Jj.T @ Wp @ ep
                if si >= 0 and sj >= 0:
                    off.append((si, sj, Ji.T @ Wp @ Jj))
            W_obs = wJc.transpose(0, 2, 1) @ Jp[:mc]  # (mc, 6, 3)
            Wm: Any = as_matrix(W_obs)
        while True:
            Vd = V + (lam * np.einsum("nii->ni", V) + 1e-9)[:, :, None] * np.eye(3)
            Vinv = np.linalg.inv(Vd)
            if nf:
                Ym = as_matrix(W_obs @ Vinv[p_hc])  # W V^-1, block by block
                WVW = Ym @ Wm.T
                S = -(WVW if dense else WVW.toarray())
                S4 = S.reshape(nf, 6, nf, 6)
                S4[blk, :, blk, :] += U + (lam * np.einsum("nii->ni", U) + 1e-9)[:, :, None] * np.eye(6)
                for si, sj, B_ij in off:
                    S4[si, :, sj, :] += B_ij
                    S4[sj, :, si, :] += B_ij.T
                b = -gc.ravel() + Ym @ gp.ravel()
                try:
                    dcam = np.linalg.solve(S, b).reshape(nf, 6)
                except np.linalg.LinAlgError:
                    dcam = np.zeros((nf, 6))
                rhs = -gp - (Wm.T @ dcam.ravel()).reshape(n_pt, 3)
            else:
                dcam = np.zeros((0, 6))
                rhs = -gp
            dp = np.einsum("nij,nj->ni", Vinv, rhs)
            new_poses = apply_pose_steps(poses, free, dcam)
            new_pts = pts + dp
            r_new, Xc_new = residuals(new_poses, new_pts)
            c_new = total_cost(r_new, new_poses)
            if np.isfinite(c_new) and c_new < cost:
                converged = (cost - c_new) < 1e-6 * cost
                poses, pts, r, Xc, cost = new_poses, new_pts, r_new, Xc_new, c_new
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
            if lam > 1e4:
                converged = True
                break
        if converged:
            break
    ok = np.empty(m, dtype=bool)
    ok[order] = ((r * r).sum(1) < CHI2_2DOF) & (Xc[:, 2] > 0)
    return orthonormalize(poses), pts, ok
