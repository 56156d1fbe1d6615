"""A multi-resolution log-odds occupancy grid that grows as the robot explores, with bilinear lookup.

Cell ``(iy, ix)`` of a level covers ``[ox + ix*res, ox + (ix+1)*res) x [oy + iy*res, ...)``; its value is
taken at the cell centre.  ``to_cell`` maps world metres to continuous cell coordinates in which the
centre of cell ``(iy, ix)`` is exactly ``(ix, iy)``, the form bilinear interpolation wants.

The occupancy probability used for matching is ``M = sigmoid(log-odds)``: 0.5 for unknown cells.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

__all__ = ["GridLevel", "MultiResGrid", "bilinear_with_gradient", "logit", "ray_cells"]

FloatArray = NDArray[np.float64]


def ray_cells(o: FloatArray, e: FloatArray, nx: int,
              dtype: type[np.floating] = np.float64) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Flat indices (row-major, ``nx`` columns) of the cells the rays ``o`` (2,) -> ``e`` (N, 2) pass
    before their ends, and of their end cells; coordinates in cell units, all >= 0.

    Sample ``j`` of a ray with ``n`` steps sits at ``o + d * j / n``, ``j = 0..n-1``, computed in ``dtype``
    (float32 is exact enough below 2^24 cells and halves the memory of long rays)."""
    d = e - o
    steps = np.maximum(np.ceil(np.abs(d).max(axis=1)).astype(np.intp), 1)
    starts = np.cumsum(steps) - steps
    k = np.arange(int(steps.sum()), dtype=dtype) - np.repeat(starts.astype(dtype), steps)
    step_d = (d / steps[:, None]).astype(dtype)
    px = dtype(o[0]) + np.repeat(step_d[:, 0], steps) * k
    py = dtype(o[1]) + np.repeat(step_d[:, 1], steps) * k
    ends = np.floor(e).astype(np.intp)
    return py.astype(np.intp) * nx + px.astype(np.intp), ends[:, 1] * nx + ends[:, 0]  # >= 0: truncation floors


def logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


def bilinear_with_gradient(values: NDArray[np.floating], u: FloatArray, v: FloatArray,
                           outside: float = 0.5) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Bilinear interpolation of ``values[v, u]`` at continuous cell coordinates, and its gradient.

    :param values: a 2-D array indexed ``[row = v, column = u]``.
    :param u: column coordinates (float), ``v``: row coordinates; same shape.
    :param outside: value where any of the four neighbours lies outside the array (gradient 0 there).
    :return: ``(M, dM/du, dM/dv)`` with the derivatives per cell.
    """
    ny, nx = values.shape
    u0 = np.floor(u)
    v0 = np.floor(v)
    fu = u - u0
    fv = v - v0
    iu = u0.astype(np.intp)
    iv = v0.astype(np.intp)
    inside = (iu >= 0) & (iv >= 0) & (iu < nx - 1) & (iv < ny - 1)
    iu = np.where(inside, iu, 0)
    iv = np.where(inside, iv, 0)
    flat = values.reshape(-1)
    base = iv * nx + iu
    m00 = flat[base]
    m10 = flat[base + 1]
    m01 = flat[base + nx]
    m11 = flat[base + nx + 1]
    gu = 1.0 - fu
    gv = 1.0 - fv
    M = gv * (gu * m00 + fu * m10) + fv * (gu * m01 + fu * m11)
    dMu = gv * (m10 - m00) + fv * (m11 - m01)
    dMv = gu * (m01 - m00) + fu * (m11 - m10)
    M = np.where(inside, M, outside)
    dMu = np.where(inside, dMu, 0.0)
    dMv = np.where(inside, dMv, 0.0)
    return M, dMu, dMv


class GridLevel:
    """One resolution of the map: a log-odds array that grows in chunks when points fall outside."""

    def __init__(self, resolution_m: float, size_m: float, l_occ: float, l_free: float, l_clamp: float,
                 grow_m: float = 10.0) -> None:
        self.res = float(resolution_m)
        n = max(int(np.ceil(size_m / self.res)), 4)
        self.logodds = np.zeros((n, n), np.float32)
        self.origin = np.array([-0.5 * n * self.res, -0.5 * n * self.res])
        self.l_occ = np.float32(l_occ)
        self.l_free = np.float32(l_free)
        self.l_clamp = np.float32(l_clamp)
        self.grow_cells = max(int(np.ceil(grow_m / self.res)), 4)
        self._prob: NDArray[np.float32] | None = None
        self._field: NDArray[np.float32] | None = None
        self._hit_flag = np.zeros(0, bool)
        self.field_sigma_cells = 0.0  # > 0: match on a likelihood field of this width instead
        self.updates = 0

    @property
    def shape(self) -> tuple[int, int]:
        ny, nx = self.logodds.shape
        return int(ny), int(nx)

    def to_cell(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Continuous cell coordinates ``(u, v)`` of world points ``xy`` (N, 2)."""
        return (xy[:, 0] - self.origin[0]) / self.res - 0.5, (xy[:, 1] - self.origin[1]) / self.res - 0.5

    def match_values(self) -> NDArray[np.float32]:
        """What scan matching interpolates: the occupancy probability, or the likelihood field."""
        if self.field_sigma_cells <= 0:
            return self.prob()
        if self._field is None:
            occupied = self.logodds > 0
            if occupied.any():
                d = ndimage.distance_transform_edt(~occupied)
                self._field = np.exp(-0.5 * (d / self.field_sigma_cells) ** 2).astype(np.float32)
            else:
                self._field = np.zeros(self.logodds.shape, np.float32)
        return self._field

    def prob(self) -> NDArray[np.float32]:
        """Occupancy probability of every cell (cached until the next update)."""
        if self._prob is None:
            self._prob = (1.0 / (1.0 + np.exp(-self.logodds))).astype(np.float32)
        return self._prob

    def _ensure(self, xy_min: FloatArray, xy_max: FloatArray) -> None:
        ny, nx = self.logodds.shape
        lo = np.floor((xy_min - self.origin) / self.res).astype(int) - 2
        hi = np.ceil((xy_max - self.origin) / self.res).astype(int) + 2
        g = self.grow_cells
        pad_x0 = -lo[0] + g if lo[0] < 0 else 0
        pad_y0 = -lo[1] + g if lo[1] < 0 else 0
        pad_x1 = hi[0] - nx + g if hi[0] > nx else 0
        pad_y1 = hi[1] - ny + g if hi[1] > ny else 0
        if pad_x0 or pad_y0 or pad_x1 or pad_y1:
            self.logodds = np.pad(self.logodds, ((pad_y0, pad_y1), (pad_x0, pad_x1)))
            self.origin = self.origin - np.array([pad_x0, pad_y0]) * self.res
            self._prob = None
            self._field = None

    def integrate(self, origin_xy: FloatArray, end_xy: FloatArray, hit: NDArray[np.bool_]) -> None:
        """Update with rays from ``origin_xy`` (2,) to ``end_xy`` (N, 2).

        Every cell a ray passes gets ``l_free`` once per call; the end cell of a ray with ``hit``
        gets ``l_occ`` (a beam without a return clears its ray only).  Values stay in ``±l_clamp``.
        """
        if len(end_xy) == 0:
            return
        self._ensure(np.minimum(end_xy.min(axis=0), origin_xy), np.maximum(end_xy.max(axis=0), origin_xy))
        nx = self.logodds.shape[1]
        o = (origin_xy - self.origin) / self.res
        e = (end_xy - self.origin) / self.res
        free_idx, end_idx = ray_cells(o, e, nx, np.float32)
        occ_idx = end_idx[hit]
        flat = self.logodds.reshape(-1)
        # Each cell changes once per update, a hit winning over a pass.  ``flat[i] = f(flat[i])`` with
        # repeated indices writes the same value for every repeat, so no sorting is needed; the hit
        # cells are masked out of the passed ones with a persistent flag array.
        if self._hit_flag.shape != flat.shape:
            self._hit_flag = np.zeros(flat.shape, bool)
        self._hit_flag[occ_idx] = True
        free = free_idx[~self._hit_flag[free_idx]]
        self._hit_flag[occ_idx] = False
        flat[free] = np.maximum(flat[free] + self.l_free, -self.l_clamp)
        flat[occ_idx] = np.minimum(flat[occ_idx] + self.l_occ, self.l_clamp)
        self._prob = None
        self._field = None
        self.updates += 1


class MultiResGrid:
    """``levels`` grids, level 0 the finest, each coarser one twice the cell size of the one before."""

    def __init__(self, finest_resolution_m: float, levels: int, size_m: float, p_occ: float, p_free: float,
                 l_clamp: float, field_sigma_cells: float = 0.0) -> None:
        self.levels = [GridLevel(finest_resolution_m * 2**i, size_m, logit(p_occ), logit(p_free), l_clamp)
                       for i in range(levels)]
        for lvl in self.levels:
            lvl.field_sigma_cells = field_sigma_cells

    def integrate(self, origin_xy: FloatArray, end_xy: FloatArray, hit: NDArray[np.bool_]) -> None:
        for lvl in self.levels:
            lvl.integrate(origin_xy, end_xy, hit)

    @property
    def finest(self) -> GridLevel:
        return self.levels[0]
