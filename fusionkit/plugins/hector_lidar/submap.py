"""Scan-to-submap matching for the graph back end (:mod:`fusionkit.plugins.hector_lidar.graphslam`).

A *submap* is a set of scans' end points at their poses, turned into a likelihood field
``exp(-d^2 / 2 sigma^2)`` of the distance ``d`` to the nearest end point.  A scan is matched against it
by a correlative search (in the spirit of Olson, 2009): exhaustive over ``x, y, theta`` on a coarse
field (:func:`correlative_match`, keeping several distinct best poses), each searched again on a
fine field, then Gauss-Newton on the bilinearly interpolated fine field (:func:`refine`), whose
``J^T J`` tells a well-constrained match from a corridor (:func:`translation_conditioning`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from fusionkit.plugins.hector_lidar.grid import bilinear_with_gradient
from fusionkit.plugins.hector_lidar.matcher import transform_points

__all__ = ["LikelihoodField", "correlative_match", "refine", "refine_with_hessian", "translation_conditioning"]

FloatArray = NDArray[np.float64]


def _wrap(a: FloatArray | float) -> FloatArray:
    return np.asarray((np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi)


class LikelihoodField:
    """``exp(-d^2 / 2 sigma^2)`` on a square lattice over a set of world points (0 far from them)."""

    def __init__(self, points: FloatArray, res: float, sigma: float, margin: float) -> None:
        self.res = res
        lo = points.min(axis=0) - margin
        hi = points.max(axis=0) + margin
        self.origin = lo
        shape = (int(np.ceil((hi[1] - lo[1]) / res)) + 1, int(np.ceil((hi[0] - lo[0]) / res)) + 1)
        occ = np.ones(shape, bool)
        iu = np.clip(np.rint((points[:, 0] - lo[0]) / res).astype(np.intp), 0, shape[1] - 1)
        iv = np.clip(np.rint((points[:, 1] - lo[1]) / res).astype(np.intp), 0, shape[0] - 1)
        occ[iv, iu] = False
        d = ndimage.distance_transform_edt(occ) * res
        self.values = np.exp(-0.5 * (d / sigma) ** 2).astype(np.float64)
        self.values[d > 3 * sigma] = 0.0

    def cells(self, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        return (w[:, 0] - self.origin[0]) / self.res, (w[:, 1] - self.origin[1]) / self.res


def correlative_match(field: LikelihoodField, pts: FloatArray, center: FloatArray, window_m: float,
                      window_rad: float, step_m: float, step_rad: float, pred: FloatArray | None = None,
                      penalty: float = 0.0, keep: int = 1) -> list[tuple[float, FloatArray]]:
    """Exhaustive search of ``center +- (window_m, window_m, window_rad)``; the ``keep`` best distinct poses.

    Scores are the mean field value at the scan's end points (0..1), minus ``penalty`` per metre and
    radian away from ``pred`` (when given).  Translations step ``step_m`` (a multiple of the field's
    cell), rotations ``step_rad``.
    """
    vals = field.values
    ny, nx = vals.shape
    k = max(round(step_m / field.res), 1)
    W = int(np.ceil(window_m / (k * field.res)))
    offs = np.arange(-W, W + 1) * k  # in cells
    n_rot = int(np.ceil(window_rad / step_rad))
    dths = np.arange(-n_rot, n_rot + 1) * step_rad
    pad = int(offs.max()) + 1 if len(offs) else 1
    flat = np.pad(vals, pad).reshape(-1)
    pnx = nx + 2 * pad
    grid_off = (offs[:, None] * pnx + offs[None, :]).reshape(-1)
    dy_c = np.repeat(offs, len(offs)) * field.res
    dx_c = np.tile(offs, len(offs)) * field.res
    scores = np.full((len(dths), len(grid_off)), -np.inf)
    n = max(len(pts), 1)
    for i, dth in enumerate(dths):
        w = transform_points(np.array([center[0], center[1], center[2] + dth]), pts)
        u, v = field.cells(w)
        iu = np.rint(u).astype(np.intp)
        iv = np.rint(v).astype(np.intp)
        ok = (iu >= 0) & (iv >= 0) & (iu < nx) & (iv < ny)  # points off the field score 0
        base = (iv[ok] + pad) * pnx + iu[ok] + pad
        scores[i] = flat[base[:, None] + grid_off[None, :]].sum(axis=0) / n
    if pred is not None and penalty > 0:
        rel = np.asarray(center) - np.asarray(pred)
        dist = np.hypot(rel[0] + dx_c, rel[1] + dy_c)
        scores -= penalty * (dist[None, :] + np.abs(_wrap(rel[2] + dths))[:, None])
    out: list[tuple[float, FloatArray]] = []
    sep_r = max(int(np.ceil(np.deg2rad(4.0) / step_rad)), 1)
    sep_t = 0.25
    for _ in range(keep):
        j = int(np.argmax(scores))
        i, c = divmod(j, scores.shape[1])
        if not np.isfinite(scores[i, c]):
            break
        out.append((float(scores[i, c]),
                    np.array([center[0] + dx_c[c], center[1] + dy_c[c], float(_wrap(center[2] + dths[i]))])))
        near = (np.abs(dx_c - dx_c[c]) <= sep_t) & (np.abs(dy_c - dy_c[c]) <= sep_t)
        scores[max(i - sep_r, 0):i + sep_r + 1, near] = -np.inf
    return out


def refine(field: LikelihoodField, pts: FloatArray, xi0: FloatArray, iterations: int = 8) -> tuple[FloatArray, float]:
    """Gauss-Newton on ``sum (1 - F(S(p)))^2`` with the bilinear field; returns the pose and the mean F."""
    xi, score, _ = refine_with_hessian(field, pts, xi0, iterations)
    return xi, score


def translation_conditioning(H: FloatArray) -> float:
    """Smallest over largest eigenvalue of the translation block of a match's ``J^T J`` (0: a corridor)."""
    ev = np.linalg.eigvalsh(0.5 * (H[:2, :2] + H[:2, :2].T))
    return float(max(ev[0], 0.0) / ev[1]) if ev[1] > 0 else 0.0


def refine_with_hessian(field: LikelihoodField, pts: FloatArray, xi0: FloatArray,
                        iterations: int = 8) -> tuple[FloatArray, float, FloatArray]:
    """:func:`refine`, also returning ``J^T J`` at the final pose (its conditioning flags aliasing)."""
    xi = np.array(xi0, dtype=np.float64)
    for _ in range(iterations):
        w = transform_points(xi, pts)
        u, v = field.cells(w)
        F, du, dv = bilinear_with_gradient(field.values, u, v, 0.0)
        gx, gy = du / field.res, dv / field.res
        c, s = np.cos(xi[2]), np.sin(xi[2])
        J = np.column_stack((gx, gy, gx * (-s * pts[:, 0] - c * pts[:, 1]) + gy * (c * pts[:, 0] - s * pts[:, 1])))
        H = J.T @ J + 1e-6 * np.eye(3)
        step = np.linalg.solve(H, J.T @ (1.0 - F))
        if np.hypot(step[0], step[1]) > 0.1 or abs(step[2]) > 0.05:
            break  # leave the search's pose alone rather than jump
        xi += step
        if np.all(np.abs(step) < 1e-4):
            break
    w = transform_points(xi, pts)
    F, du, dv = bilinear_with_gradient(field.values, *field.cells(w), 0.0)
    gx, gy = du / field.res, dv / field.res
    c, s = np.cos(xi[2]), np.sin(xi[2])
    J = np.column_stack((gx, gy, gx * (-s * pts[:, 0] - c * pts[:, 1]) + gy * (c * pts[:, 0] - s * pts[:, 1])))
    return xi, float(F.mean()), J.T @ J
