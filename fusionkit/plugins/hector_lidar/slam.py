"""Hector-style 2D SLAM on levelled scan points: predict, seed, match, update the map.

:class:`HectorSlam` holds the map and the pose; it takes scan end points already in the level body
plane (see :mod:`fusionkit.plugins.hector_lidar.attitude`) and an optional motion prediction.  It does no
I/O and knows nothing of records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.hector_lidar.config import HectorConfig
from fusionkit.plugins.hector_lidar.grid import MultiResGrid
from fusionkit.plugins.hector_lidar.matcher import (
    HitMapCache,
    MatchResult,
    correlative_search,
    match_scan,
    transform_points,
)

__all__ = ["HectorSlam", "StepResult", "compose", "relative", "wrap_angle"]

FloatArray = NDArray[np.float64]


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a (+) b``: the SE(2) pose ``b``, given in frame ``a``, expressed in ``a``'s parent."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def relative(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a^-1 (+) b``: pose ``b`` seen from pose ``a``."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[2] - a[2])])


@dataclass(frozen=True)
class StepResult:
    xi: FloatArray
    covariance: FloatArray  # 3x3 over (x, y, theta)
    score: float
    searched: bool
    map_updated: bool
    first: bool


class HectorSlam:
    """Scan-to-map matching against a multi-resolution grid, the map updated past motion thresholds."""

    def __init__(self, config: HectorConfig, initial_pose: FloatArray | None = None) -> None:
        self.c = config
        self.grid = MultiResGrid(config.resolution_m, config.levels, config.initial_size_m, config.p_occupied,
                                 config.p_free, config.logodds_clamp,
                                 config.likelihood_sigma_cells if config.match_field == "likelihood" else 0.0)
        self.xi: FloatArray | None = None
        self.prev_xi: FloatArray | None = None
        self._steps: list[FloatArray] = []  # recent scan-to-scan motions, body frame
        self._map_xi: FloatArray | None = None
        self._initial = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        self._hits = HitMapCache(config.search_blur_cells)
        self.searches = 0
        self.map_updates = 0

    def predict(self) -> FloatArray:
        """The pose the motion model expects at the next scan."""
        if self.xi is None:
            return self._initial.copy()
        if self.c.motion_model == "constant_velocity" and self.prev_xi is not None:
            return compose(self.xi, relative(self.prev_xi, self.xi))
        if self.c.motion_model == "mean_forward" and self._steps:
            # the mean recent translation, no turn: a robot that drives on between sparse scans
            step = np.mean(self._steps, axis=0)
            return compose(self.xi, np.array([step[0], step[1], 0.0]))
        return self.xi.copy()

    def step(self, pts: FloatArray, prediction: FloatArray | None = None,
             sensor_xy: FloatArray | None = None) -> StepResult:
        """Match the level scan points ``pts`` (N, 2, body frame) and update the map.

        :param prediction: the expected pose (from a prior); default: the motion model.
        :param sensor_xy: the scanner's position in the body frame (the rays' origin), default 0.
        """
        c = self.c
        sensor = np.zeros(2) if sensor_xy is None else np.asarray(sensor_xy, dtype=np.float64)
        if self.xi is None:
            xi = self._initial.copy() if prediction is None else np.asarray(prediction, dtype=np.float64)
            self._integrate(xi, pts, sensor)
            self.xi = xi
            cov = np.diag(c.covariance_floor).astype(np.float64)
            return StepResult(xi.copy(), cov, 1.0, False, True, True)
        pred = self.predict() if prediction is None else np.asarray(prediction, dtype=np.float64)
        res = self._match(pred, pts)
        searched = False
        if c.search == "always" or (c.search == "on_poor_match" and res.score < c.poor_match_score):
            res = self._search(pred, pts, res if c.search == "on_poor_match" else None)
            searched = True
        xi = res.xi.copy()
        xi[2] = wrap_angle(xi[2])
        self.prev_xi, self.xi = self.xi, xi
        self._steps = [*self._steps[-(self.c.motion_window - 1):], relative(self.prev_xi, xi)]
        updated = False
        assert self._map_xi is not None
        moved = relative(self._map_xi, xi)
        if np.hypot(moved[0], moved[1]) >= c.map_update_distance_m or abs(moved[2]) >= c.map_update_angle_rad:
            self._integrate(xi, pts, sensor)
            updated = True
        return StepResult(xi.copy(), res.covariance, res.score, searched, updated, False)

    def _search(self, pred: FloatArray, pts: FloatArray, incumbent: MatchResult | None) -> MatchResult:
        """Correlative search seeds; Gauss-Newton from each; the best final match wins."""
        c = self.c
        level = self.grid.levels[min(c.search_level, len(self.grid.levels) - 1)]
        found = correlative_search(self._hits.get(level), level, pred, pts, c.search_window_m,
                                   c.search_window_rad, c.search_step_rad, c.search_motion_penalty,
                                   c.search_candidates - 1)
        self.searches += 1
        best = incumbent
        best_value = -np.inf if incumbent is None else self._value(incumbent, pred)
        for seed in (found.xi, *found.alternatives):
            cand = self._match(seed, pts)
            value = self._value(cand, pred)
            if value > best_value:
                best, best_value = cand, value
        assert best is not None
        return best

    def _value(self, res: MatchResult, pred: FloatArray) -> float:
        d = relative(pred, res.xi)
        return res.score - self.c.search_motion_penalty * (float(np.hypot(d[0], d[1])) + abs(float(d[2])))

    def _match(self, xi0: FloatArray, pts: FloatArray) -> MatchResult:
        return match_scan(self.grid, xi0, pts, self.c.gn_iterations, self.c.coarse_stride, self.c.covariance_floor)

    def _integrate(self, xi: FloatArray, pts: FloatArray, sensor: FloatArray) -> None:
        ends = transform_points(xi, pts)
        origin = transform_points(xi, sensor[None, :])[0]
        self.grid.integrate(origin, ends, np.ones(len(ends), bool))
        self._map_xi = xi.copy()
        self.map_updates += 1
