"""Loop closure for the scan matcher: correlative matching against older scans, and a pose graph.

The Hector grid (:mod:`fusionkit.plugins.hector_lidar.slam`) gives each scan a pose.  :class:`LoopCloser`
makes every scan a node of an SE(2) pose graph, tied to the one before by the front end's motion.
Every few scans, when the estimate comes near an older scan (a search radius that grows with the
distance driven since the last closure), the scan is matched against a *submap* of the older scans
there: their end points at their poses, turned into a likelihood field ``exp(-d^2 / 2 sigma^2)`` of
the distance ``d`` to the nearest end point.  The match is a correlative search (in the spirit of
Olson, 2009): exhaustive over ``x, y, theta`` on a coarse field, the best distinct poses searched again
on a fine field, then Gauss-Newton on the bilinearly interpolated fine field.  A match that scores
high and has no distinct alternative nearly as good (an aliased corridor) becomes a loop edge; at the
end the graph is optimised with ``scipy.optimize.least_squares`` (sparse Jacobian, robust loss).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from fusionkit.plugins.hector_lidar.grid import bilinear_with_gradient
from fusionkit.plugins.hector_lidar.matcher import transform_points

__all__ = ["LikelihoodField", "LoopCloser", "LoopConfig", "PoseGraph", "correlative_match", "refine"]

FloatArray = NDArray[np.float64]


def _wrap(a: FloatArray | float) -> FloatArray:
    return np.asarray((np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi)


def _compose(a: FloatArray, b: FloatArray) -> FloatArray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(_wrap(a[2] + b[2]))])


def _relative(a: FloatArray, b: FloatArray) -> FloatArray:
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(_wrap(b[2] - a[2]))])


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


@dataclass
class PoseGraph:
    """SE(2) pose graph; edges ``(i, j, z_ij, sqrt information diag)``; node 0 fixed."""

    poses: list[FloatArray] = field(default_factory=list)
    edges: list[tuple[int, int, FloatArray, FloatArray, bool]] = field(default_factory=list)

    def optimize(self, iterations: int = 30, loss: str = "huber", f_scale: float = 3.0) -> None:
        n = len(self.poses)
        if n < 2 or not self.edges:
            return
        x0 = np.array(self.poses[1:]).reshape(-1)
        first = self.poses[0]
        I = np.array([e[0] for e in self.edges])
        J = np.array([e[1] for e in self.edges])
        Z = np.array([e[2] for e in self.edges])
        Wt = np.array([e[3] for e in self.edges])

        def residual(x: FloatArray) -> FloatArray:
            P = np.vstack((first, x.reshape(-1, 3)))
            a, b = P[I], P[J]
            c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
            dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
            r = np.column_stack((c * dx + s * dy - Z[:, 0], -s * dx + c * dy - Z[:, 1],
                                 _wrap(b[:, 2] - a[:, 2] - Z[:, 2])))
            return (r * Wt).reshape(-1)

        m = len(self.edges)
        sp = lil_matrix((3 * m, 3 * (n - 1)), dtype=int)
        for k, (i, j) in enumerate(zip(I, J, strict=True)):
            for node in (i, j):
                if node > 0:
                    sp[3 * k:3 * k + 3, 3 * (node - 1):3 * node] = 1
        sol = least_squares(residual, x0, jac_sparsity=sp, loss=loss, f_scale=f_scale, max_nfev=iterations,
                            x_scale="jac", method="trf")
        P = sol.x.reshape(-1, 3)
        for k in range(1, n):
            self.poses[k] = np.array([P[k - 1, 0], P[k - 1, 1], float(_wrap(P[k - 1, 2]))])


@dataclass
class LoopConfig:
    every: int = 3
    min_separation: int = 50
    radius_m: float = 3.0
    radius_growth: float = 0.02
    window_m: float = 2.0
    window_rad: float = 0.5
    submap_half: int = 6
    min_score: float = 0.6
    min_margin: float = 0.05
    min_conditioning: float = 0.1
    coarse_res_m: float = 0.1
    coarse_sigma_m: float = 0.2
    fine_res_m: float = 0.05
    fine_sigma_m: float = 0.1
    coarse_step_rad: float = 0.03
    candidates: int = 6
    odo_sigma_m: float = 0.2
    odo_sigma_rad: float = 0.08
    loop_sigma_m: float = 0.05
    loop_sigma_rad: float = 0.02
    iterations: int = 300


class LoopCloser:
    """A pose graph over a front end's scan poses, closed by correlative matching against older scans.

    :meth:`add` takes each scan's body-frame points and the front end's pose; consecutive scans are tied
    by the front end's motion, and every ``every``-th scan is matched against the older scans near it.
    :meth:`optimize` (at the end) returns the corrected poses of all scans.
    """

    def __init__(self, config: LoopConfig | None = None) -> None:
        self.c = config or LoopConfig()
        self.graph = PoseGraph()
        self.pts: list[FloatArray] = []
        self._front_prev: FloatArray | None = None
        self._since_loop = 0.0
        self.loops = 0
        self.tries = 0
        self.rejected_ambiguous = 0

    def add(self, pts: FloatArray, front_pose: FloatArray) -> FloatArray:
        c = self.c
        g = self.graph
        front = np.asarray(front_pose, dtype=np.float64)
        if self._front_prev is None:
            g.poses.append(front.copy())
        else:
            z = _relative(self._front_prev, front)
            g.edges.append((len(g.poses) - 1, len(g.poses), z,
                            1.0 / np.array([c.odo_sigma_m, c.odo_sigma_m, c.odo_sigma_rad]), False))
            g.poses.append(_compose(g.poses[-1], z))
            self._since_loop += float(np.hypot(z[0], z[1]))
        self._front_prev = front
        self.pts.append(np.asarray(pts, dtype=np.float64))
        i = len(g.poses) - 1
        if i % c.every == 0 and i > c.min_separation:
            self._try(i)
        return g.poses[-1].copy()

    def _match(self, keys: list[int], pts: FloatArray,
               center: FloatArray) -> list[tuple[float, FloatArray, FloatArray]]:
        c = self.c
        world = np.vstack([transform_points(self.graph.poses[k], self.pts[k]) for k in keys])
        coarse = LikelihoodField(world, c.coarse_res_m, c.coarse_sigma_m, 0.5)
        fine = LikelihoodField(world, c.fine_res_m, c.fine_sigma_m, 0.5)
        sub = pts[::2] if len(pts) > 100 else pts
        out = []
        for _, seed in correlative_match(coarse, sub, center, c.window_m + c.radius_growth * self._since_loop,
                                         c.window_rad, c.coarse_res_m, c.coarse_step_rad, keep=c.candidates):
            best = correlative_match(fine, pts, seed, c.coarse_res_m, c.coarse_step_rad, c.fine_res_m,
                                     c.coarse_step_rad / 6)[0][1]
            xi, score, H = refine_with_hessian(fine, pts, best)
            out.append((score, xi, H))
        out.sort(key=lambda t: -t[0])
        return out

    def _try(self, i: int) -> None:
        c = self.c
        g = self.graph
        old = np.array(g.poses[:i - c.min_separation])
        d = np.hypot(old[:, 0] - g.poses[i][0], old[:, 1] - g.poses[i][1])
        radius = c.radius_m + c.radius_growth * self._since_loop
        if d.min() > radius:
            return
        k = int(np.argmin(d))
        keys = list(range(max(0, k - c.submap_half), min(i - c.min_separation, k + c.submap_half + 1)))
        self.tries += 1
        found = self._match(keys, self.pts[i], g.poses[i])
        if not found or found[0][0] < c.min_score:
            return
        # a direction the match does not constrain (a corridor, or points running off the old scans)
        if translation_conditioning(found[0][2]) < c.min_conditioning:
            self.rejected_ambiguous += 1
            return
        # distinct alternatives nearly as good: an aliased place; do not trust it
        for s, xi, _ in found[1:]:
            far = np.hypot(*(xi[:2] - found[0][1][:2])) > 0.3 or abs(float(_wrap(xi[2] - found[0][1][2]))) > 0.07
            if far and s > found[0][0] - c.min_margin:
                self.rejected_ambiguous += 1
                return
        z = _relative(g.poses[k], found[0][1])
        g.edges.append((k, i, z, 1.0 / np.array([c.loop_sigma_m, c.loop_sigma_m, c.loop_sigma_rad]), True))
        self.loops += 1
        self._since_loop = 0.0

    def optimize(self) -> FloatArray:
        """Optimise the graph (robust soft-L1 loss); returns the poses of every added scan (N, 3)."""
        if self.loops:
            self.graph.optimize(self.c.iterations, "soft_l1", 2.0)
        return np.array(self.graph.poses)
