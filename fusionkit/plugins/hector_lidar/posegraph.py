"""A small SE(2) pose-graph optimiser: sparse Gauss-Newton with a robust (Cauchy) weight per edge.

Nodes are poses ``(x, y, theta)``; an edge ``(i, j, z, sigma)`` says pose ``j`` seen from pose ``i`` is
``z`` (``relative(x_i, x_j)``), with standard deviations ``sigma = (s_xy, s_xy, s_theta)`` or a full
square-root information matrix ``W`` (3, 3) (whitened residual ``W e``: a corridor match is weak
along the corridor).  The
residual of an edge is ``e = (R_i^T (t_j - t_i) - z_t, wrap(theta_j - theta_i - z_theta)) / sigma``.  Each
iteration reweights every edge by the Cauchy weight ``1 / (1 + |e|^2 / c^2)`` of its whole residual
(iteratively reweighted least squares), so a wrong edge (a false loop, or an aliased scan-to-scan
step) loses its pull instead of bending the whole graph; the normal equations are sparse and solved
with ``scipy.sparse.linalg.spsolve``.  Node 0 is held fixed.

An edge may carry *alternative* measurements (an aliased scan match with two equally good poses):
each iteration uses, per edge, whichever of its measurements the current poses fit best (a
max-mixture, Olson & Agarwal, 2012), so loops elsewhere in the graph choose between the hypotheses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import spsolve

__all__ = ["edge_residuals", "graph_cost", "optimize_pose_graph", "sqrt_information"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray((a + np.pi) % (2.0 * np.pi) - np.pi)


def sqrt_information(S: FloatArray) -> FloatArray:
    """``W`` (M, 3, 3) with ``W e`` the whitened residual: from stds (M, 3), or already (M, 3, 3)."""
    S = np.asarray(S, dtype=np.float64)
    if S.ndim == 3:
        return S
    W = np.zeros((len(S), 3, 3))
    W[:, [0, 1, 2], [0, 1, 2]] = 1.0 / S
    return W


def edge_residuals(P: FloatArray, I: IntArray, J: IntArray, Z: FloatArray, S: FloatArray) -> FloatArray:
    """Whitened residuals (M, 3) of the edges ``I -> J`` with measurements ``Z``; ``S``: stds (M, 3) or
    square-root information matrices (M, 3, 3) (:func:`sqrt_information`)."""
    a, b = P[I], P[J]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    r = np.column_stack((c * dx + s * dy - Z[:, 0], -s * dx + c * dy - Z[:, 1], _wrap(b[:, 2] - a[:, 2] - Z[:, 2])))
    if np.ndim(S) == 2:
        return np.asarray(r / S)
    return np.asarray(np.einsum("mij,mj->mi", S, r))


def graph_cost(P: FloatArray, I: IntArray, J: IntArray, Z: FloatArray, S: FloatArray,
               robust_c: FloatArray | float) -> float:
    """The robust cost ``sum c^2 log(1 + |e|^2 / c^2)`` (``|e|^2`` where ``c`` is inf) of the edges."""
    e2 = np.sum(edge_residuals(P, I, J, Z, S) ** 2, axis=1)
    C = np.broadcast_to(np.asarray(robust_c, dtype=np.float64), e2.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(np.isfinite(C), C * C * np.log1p(e2 / (C * C)), e2)
    return float(np.sum(rho))


def optimize_pose_graph(poses: FloatArray, I: IntArray, J: IntArray, Z: FloatArray, S: FloatArray,
                        robust_c: FloatArray | float = 3.0, iterations: int = 20, tol: float = 1e-5,
                        alt_edge: IntArray | None = None,
                        alt_Z: FloatArray | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Optimise ``poses`` (N, 3) over the edges; returns ``(poses, Cauchy weight per edge, Z used)``.

    :param robust_c: Cauchy scale in whitened units, one for all edges or one per edge (``inf``: plain
        least squares for that edge).
    :param alt_edge: for each alternative measurement, the index of its edge; ``alt_Z`` the measurements.
    """
    P = np.array(poses, dtype=np.float64)
    n, m = len(P), len(I)
    Z = np.array(Z, dtype=np.float64)
    if n < 2 or m == 0:
        return P, np.ones(m), Z
    Z0 = Z.copy()
    has_alt = alt_edge is not None and alt_Z is not None and len(alt_edge) > 0
    C = np.broadcast_to(np.asarray(robust_c, dtype=np.float64), (m,))
    w = np.ones(m)
    rows = np.concatenate([3 * I[:, None] + np.arange(3), 3 * J[:, None] + np.arange(3)], axis=1)  # (m, 6)
    ri = np.repeat(rows, 6, axis=1).reshape(-1)
    ci = np.tile(rows, (1, 6)).reshape(-1)
    for _ in range(iterations):
        if has_alt:
            assert alt_edge is not None and alt_Z is not None
            Z = Z0.copy()
            best = np.sum(edge_residuals(P, I, J, Z, S) ** 2, axis=1)
            for a, z in zip(alt_edge, alt_Z, strict=True):
                e = edge_residuals(P, I[a:a + 1], J[a:a + 1], z[None, :], S[a:a + 1])
                e2 = float(np.sum(e * e))
                if e2 < best[a]:
                    best[a], Z[a] = e2, z
        r = edge_residuals(P, I, J, Z, S)
        e2 = np.sum(r * r, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(np.isfinite(C), 1.0 / (1.0 + e2 / (C * C)), 1.0)
        a, b = P[I], P[J]
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
        # Jacobian of the unwhitened residual w.r.t. (x_i, y_i, th_i, x_j, y_j, th_j), per edge (m, 3, 6)
        Jm = np.zeros((m, 3, 6))
        Jm[:, 0, 0], Jm[:, 0, 1], Jm[:, 0, 2] = -c, -s, -s * dx + c * dy
        Jm[:, 1, 0], Jm[:, 1, 1], Jm[:, 1, 2] = s, -c, -c * dx - s * dy
        Jm[:, 2, 2] = -1.0
        Jm[:, 0, 3], Jm[:, 0, 4] = c, s
        Jm[:, 1, 3], Jm[:, 1, 4] = -s, c
        Jm[:, 2, 5] = 1.0
        Jw = Jm / S[:, :, None] if S.ndim == 2 else np.einsum("mij,mjk->mik", S, Jm)
        H_e = np.einsum("mki,mkj->mij", Jw, Jw) * w[:, None, None]
        g_e = np.einsum("mki,mk->mi", Jw, r) * w[:, None]
        H = coo_matrix((H_e.reshape(-1), (ri, ci)), shape=(3 * n, 3 * n)).tocsc()
        g = np.zeros(3 * n)
        np.add.at(g, rows.reshape(-1), g_e.reshape(-1))
        H = H + coo_matrix((np.r_[np.full(3, 1e9), np.full(3 * n - 3, 1e-9)],
                            (np.arange(3 * n), np.arange(3 * n))), shape=(3 * n, 3 * n)).tocsc()
        dx_all = -spsolve(H, g)
        if not np.all(np.isfinite(dx_all)):
            break
        P += dx_all.reshape(-1, 3)
        P[:, 2] = _wrap(P[:, 2])
        if float(np.max(np.abs(dx_all))) < tol:
            break
    return P, w, Z
