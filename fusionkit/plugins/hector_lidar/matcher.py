"""Scan-to-map matching: Gauss-Newton on the interpolated occupancy, and a bounded correlative search.

Poses are ``xi = (x, y, theta)``: the scan frame in the map frame, ``S(p) = R(theta) p + (x, y)``.

Gauss-Newton (as in Kohlbrecher et al., 2011): minimise ``sum_i (1 - M(S(p_i)))^2`` where ``M`` is the
bilinearly interpolated occupancy probability.  With ``J_i = dM/dS . dS/dxi`` each step solves
``H dxi = sum_i J_i^T (1 - M_i)`` with ``H = sum_i J_i^T J_i``; coarse levels first, each level starting
from the pose the coarser one found.  ``H^-1`` (scaled by the residual variance) is the covariance.

Correlative search (as in Olson, 2009): every pose of a bounded grid of rotations and translations
around the prediction is scored by the sum of a blurred hit map at the scan's end points; the best one
seeds Gauss-Newton.  It is what lets sparse logs (a scan per metre, tens of degrees of turn) be matched
without odometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from fusionkit.plugins.hector_lidar.grid import GridLevel, MultiResGrid, bilinear_with_gradient

__all__ = ["MatchResult", "SearchResult", "correlative_search", "gauss_newton_level", "match_scan",
           "transform_points"]

FloatArray = NDArray[np.float64]


def transform_points(xi: FloatArray, pts: FloatArray) -> FloatArray:
    """``R(theta) p + t`` for every row of ``pts`` (N, 2)."""
    c, s = np.cos(xi[2]), np.sin(xi[2])
    return np.column_stack((c * pts[:, 0] - s * pts[:, 1] + xi[0], s * pts[:, 0] + c * pts[:, 1] + xi[1]))


@dataclass(frozen=True)
class MatchResult:
    xi: FloatArray
    covariance: FloatArray  # 3x3 over (x, y, theta)
    score: float  # mean occupancy probability at the end points on the finest level, 0..1
    iterations: int


def _gn_terms(level: GridLevel, xi: FloatArray, pts: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Residuals (1 - M), Jacobian rows dM/dxi (N, 3) and M at the end points."""
    w = transform_points(xi, pts)
    u, v = level.to_cell(w)
    M, dMu, dMv = bilinear_with_gradient(level.match_values(), u, v,
                                         0.5 if level.field_sigma_cells <= 0 else 0.0)
    gx = dMu / level.res
    gy = dMv / level.res
    c, s = np.cos(xi[2]), np.sin(xi[2])
    dx_dth = -s * pts[:, 0] - c * pts[:, 1]
    dy_dth = c * pts[:, 0] - s * pts[:, 1]
    J = np.column_stack((gx, gy, gx * dx_dth + gy * dy_dth))
    return 1.0 - M, J, M


def gauss_newton_level(level: GridLevel, xi0: FloatArray, pts: FloatArray, iterations: int,
                       max_step_m: float = 0.5) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """Gauss-Newton iterations on one level; returns ``(xi, H, M, iterations done)``."""
    xi = np.array(xi0, dtype=np.float64)
    H = np.zeros((3, 3))
    M = np.zeros(len(pts))
    done = 0
    for it in range(iterations):
        r, J, M = _gn_terms(level, xi, pts)
        H = J.T @ J
        g = J.T @ r
        tr = float(np.trace(H))
        if not np.isfinite(tr) or tr < 1e-9 or abs(float(np.linalg.det(H))) < 1e-12 * tr**3:
            break  # no gradient (points off the map) or a degenerate direction
        try:
            dxi = np.linalg.solve(H, g)  # r = 1 - M, dr/dxi = -J: H dxi = J^T r
        except np.linalg.LinAlgError:
            break
        norm = float(np.hypot(dxi[0], dxi[1]))
        if norm > max_step_m:  # keep a wild step on a coarse level from jumping away
            dxi *= max_step_m / norm
        xi += dxi
        done = it + 1
        if abs(dxi[0]) < 2e-4 and abs(dxi[1]) < 2e-4 and abs(dxi[2]) < 2e-4:
            break
    return xi, H, M, done


def match_scan(grid: MultiResGrid, xi0: FloatArray, pts: FloatArray, iterations: int,
               coarse_stride: int = 1, cov_floor: tuple[float, float, float] = (1e-6, 1e-6, 1e-6)) -> MatchResult:
    """Gauss-Newton from the coarsest level to the finest, starting at ``xi0``.

    :param coarse_stride: use every ``coarse_stride**level``-th point on coarser levels (speed).
    """
    xi = np.asarray(xi0, dtype=np.float64)
    total = 0
    H = np.eye(3)
    M = np.zeros(len(pts))
    for li in range(len(grid.levels) - 1, -1, -1):
        stride = max(1, coarse_stride**li)
        sub = pts[::stride] if stride > 1 else pts
        xi, H, M, n = gauss_newton_level(grid.levels[li], xi, sub, iterations)
        total += n
    r, J, M = _gn_terms(grid.finest, xi, pts)
    H = J.T @ J
    dof = max(len(pts) - 3, 1)
    sigma2 = max(float(r @ r) / dof, 1e-4)
    try:
        cov = sigma2 * np.linalg.inv(H + 1e-9 * np.eye(3))
    except np.linalg.LinAlgError:
        cov = np.diag([1.0, 1.0, 1.0])
    cov = 0.5 * (cov + cov.T) + np.diag(cov_floor)
    return MatchResult(xi, cov, float(M.mean()) if len(M) else 0.0, total)


@dataclass(frozen=True)
class SearchResult:
    xi: FloatArray
    score: float  # mean hit-map value at the end points of the best pose, 0..1
    candidates: int
    alternatives: tuple[FloatArray, ...] = ()  # the next best distinct poses, best first


class HitMapCache:
    """A blurred map of occupied cells for one level, rebuilt only after the level changed."""

    def __init__(self, sigma_cells: float) -> None:
        self.sigma = sigma_cells
        self._key: tuple[int, int, tuple[int, int]] | None = None
        self.values: NDArray[np.float32] = np.zeros((1, 1), np.float32)

    def get(self, level: GridLevel) -> NDArray[np.float32]:
        key = (id(level), level.updates, level.shape)
        if key != self._key:
            hit = (level.logodds > 0).astype(np.float32)
            if self.sigma > 0:
                blurred = ndimage.gaussian_filter(hit, self.sigma, mode="constant")
                peak = float(ndimage.gaussian_filter(np.pad(np.ones((1, 1), np.float32), 8), self.sigma).max())
                hit = np.minimum(blurred / peak, 1.0).astype(np.float32)
            self.values = hit
            self._key = key
        return self.values


def correlative_search(hits: NDArray[np.float32], level: GridLevel, xi0: FloatArray, pts: FloatArray,
                       window_m: float, window_rad: float, step_rad: float,
                       motion_penalty: float = 0.0, alternatives: int = 0) -> SearchResult:
    """Score every pose in ``xi0 +- (window_m, window_m, window_rad)`` on ``level``'s cell lattice.

    :param hits: the blurred hit map of ``level`` (see :class:`HitMapCache`).
    :param step_rad: rotation step; translations step one cell of ``level``.
    :param motion_penalty: score subtracted per metre and per radian of distance from ``xi0`` (ties in
        corridors go to the pose nearest the prediction).
    :param alternatives: also return up to this many next-best poses, each at least 5 degrees or
        0.3 m from the ones already taken (seeds for Gauss-Newton to choose from).
    """
    ny, nx = hits.shape
    W = max(int(np.ceil(window_m / level.res)), 0)
    offs = np.arange(-W, W + 1)
    n_rot = max(int(np.ceil(window_rad / step_rad)), 0)
    dths = np.arange(-n_rot, n_rot + 1) * step_rad
    pad = W + 1
    padded = np.pad(hits, pad)
    flat = padded.reshape(-1)
    pnx = nx + 2 * pad
    n = len(pts)
    grid_off = (offs[:, None] * pnx + offs[None, :]).reshape(-1)  # row (dy) major, column dx
    dist = np.hypot(offs[:, None], offs[None, :]).reshape(-1) * level.res
    all_scores = np.full((len(dths), len(grid_off)), -np.inf)
    for i, dth in enumerate(dths):
        w = transform_points(np.array([xi0[0], xi0[1], xi0[2] + dth]), pts)
        u, v = level.to_cell(w)
        iu = np.rint(u).astype(np.intp) + pad
        iv = np.rint(v).astype(np.intp) + pad
        ok = (iu >= W + 1) & (iv >= W + 1) & (iu < nx + pad - W - 1) & (iv < ny + pad - W - 1)
        if not ok.any():
            continue
        base = iv[ok] * pnx + iu[ok]
        scores = flat[base[:, None] + grid_off[None, :]].sum(axis=0) / n
        if motion_penalty > 0:
            scores = scores - motion_penalty * (dist + abs(dth))
        all_scores[i] = scores
    if not np.isfinite(all_scores).any():
        return SearchResult(np.asarray(xi0, dtype=np.float64).copy(), 0.0, 0)
    # greedy non-maximum suppression in (rotation, translation): distinct seeds, best first
    sep_rot = max(int(np.ceil(np.deg2rad(5.0) / step_rad)), 1)
    sep_cells = max(int(np.ceil(0.3 / level.res)), 1)
    dy_of = np.repeat(offs, len(offs))
    dx_of = np.tile(offs, len(offs))
    work = all_scores.copy()
    poses: list[FloatArray] = []
    best_score = float(np.max(all_scores))
    for _ in range(max(alternatives, 0) + 1):
        flat_k = int(np.argmax(work))
        i, k = divmod(flat_k, work.shape[1])
        if not np.isfinite(work[i, k]):
            break
        dy, dx = int(dy_of[k]), int(dx_of[k])
        # the search snapped points to cell centres: the translation offset is exact in cells
        poses.append(np.array([xi0[0] + dx * level.res, xi0[1] + dy * level.res, xi0[2] + dths[i]]))
        near = (np.abs(dy_of - dy) <= sep_cells) & (np.abs(dx_of - dx) <= sep_cells)
        work[max(i - sep_rot, 0):i + sep_rot + 1, near] = -np.inf
    return SearchResult(poses[0], best_score, len(dths) * len(offs) ** 2, tuple(poses[1:]))
