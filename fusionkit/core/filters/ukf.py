"""An error-state unscented Kalman filter on filterpy's sigma-point machinery.

filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` runs on the *error* vector ``δx`` around
the nominal state ``x`` (so rotations never leave their manifold and means of sigma points are plain
averages of small tangent vectors):

* predict: ``fx(δx) = f(x ⊞ δx, u, dt) ⊟ f(x, u, dt)``; afterwards the mean error is folded into the
  nominal state (``x ← f(x) ⊞ mean``) and reset to zero;
* update: sigma points are drawn from ``(0, P)`` afresh, ``hx(δx) = h(x ⊞ δx) ⊟ h(x)`` and the
  measurement becomes ``z ⊟ h(x)``; the posterior mean error is folded in and reset again.

A gated-out update is undone (filterpy applies the update before its Mahalanobis distance is known).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.filters.base import MeasurementModel, ProcessModel, UpdateResult
from fusionkit.core.state import State, StateLayout

__all__ = ["ErrorStateUKF"]

F = NDArray[np.float64]


class ErrorStateUKF:
    """Error-state UKF; ``alpha``, ``beta``, ``kappa`` are Van der Merwe's sigma-point parameters."""

    def __init__(self, x: State, P: F, alpha: float = 0.5, beta: float = 2.0, kappa: float = 0.0) -> None:
        n = x.layout.size
        P = np.asarray(P, dtype=float)
        if P.shape != (n, n):
            raise ValueError(f"P has shape {P.shape}, expected ({n}, {n}) for blocks {x.layout.names()}")
        self.x = x
        # imported here: filterpy.kalman imports scipy.stats (seconds at start-up), which an EKF run never needs
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        self._points = MerweScaledSigmaPoints(n, alpha=alpha, beta=beta, kappa=kappa)
        self._ukf = UnscentedKalmanFilter(dim_x=n, dim_z=1, dt=1.0, hx=_unused, fx=_unused,
                                          points=self._points)
        self._ukf.x = np.zeros(n)
        self._ukf.P = P.copy()

    @property
    def layout(self) -> StateLayout:
        return self.x.layout

    @property
    def P(self) -> F:
        return np.asarray(self._ukf.P)

    @P.setter
    def P(self, value: F) -> None:
        self._ukf.P = np.asarray(value, dtype=float).copy()

    def predict(self, model: ProcessModel, u: Any, dt: float) -> None:
        x0 = self.x
        x_pred = model.propagate(x0, u, dt)

        def fx(dx: F, dt: float) -> F:
            return model.propagate(x0.boxplus(dx), u, dt).residual(x_pred)

        ukf = self._ukf
        ukf.x = np.zeros(self.layout.size)
        ukf.Q = model.noise(x0, u, dt)
        ukf.predict(dt=dt, fx=fx)
        self.x = x_pred.boxplus(ukf.x)
        ukf.x = np.zeros(self.layout.size)

    def update(self, model: MeasurementModel, z: Any, R: F, gate: float | None = None) -> UpdateResult:
        ukf = self._ukf
        x0 = self.x
        z_hat = model.predict(x0)
        y0 = model.residual(z, z_hat)

        def hx(dx: F) -> F:
            return model.residual(model.predict(x0.boxplus(dx)), z_hat)

        P_before = ukf.P.copy()
        ukf.x = np.zeros(self.layout.size)
        ukf.sigmas_f = self._points.sigma_points(ukf.x, ukf.P)
        ukf._dim_z = model.dim
        ukf.residual_z = np.subtract
        try:
            ukf.update(y0, R=np.asarray(R, dtype=float), hx=hx)
        except np.linalg.LinAlgError:
            ukf.P = P_before
            ukf.x = np.zeros(self.layout.size)
            return UpdateResult(False, float("inf"), y0)
        y = np.asarray(ukf.y, dtype=float)
        d2 = float(y @ ukf.SI @ y)
        if gate is not None and not d2 <= gate:
            ukf.P = P_before
            ukf.x = np.zeros(self.layout.size)
            return UpdateResult(False, d2, y)
        self.x = x0.boxplus(np.asarray(ukf.x, dtype=float))
        ukf.x = np.zeros(self.layout.size)
        ukf.P = 0.5 * (ukf.P + ukf.P.T)
        return UpdateResult(True, d2, y)


def _unused(*_: Any, **__: Any) -> Any:
    raise RuntimeError("ErrorStateUKF passes fx/hx explicitly")
