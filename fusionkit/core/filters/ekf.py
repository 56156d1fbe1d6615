"""An error-state extended Kalman filter in numpy.

Predict (nominal state moved by the model, error covariance by its Jacobian)::

    x⁻ = f(x, u, dt)
    P⁻ = F P Fᵀ + Q

Update with innovation ``y = z ⊟ h(x⁻)`` and the Joseph form, which keeps ``P`` symmetric and
positive semi-definite even with a suboptimal gain::

    S = H P⁻ Hᵀ + R
    K = P⁻ Hᵀ S⁻¹
    x = x⁻ ⊞ (K y)
    P = (I - K H) P⁻ (I - K H)ᵀ + K R Kᵀ
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.filters.base import (
    MeasurementModel,
    ProcessModel,
    UpdateResult,
    numeric_measurement_jacobian,
    numeric_process_jacobian,
)
from fusionkit.core.state import State, StateLayout

__all__ = ["ErrorStateEKF"]

F = NDArray[np.float64]


class ErrorStateEKF:
    """Error-state EKF over a :class:`~fusionkit.core.state.State` (see the module docstring)."""

    def __init__(self, x: State, P: F, iterations: int = 1) -> None:
        P = np.asarray(P, dtype=float)
        n = x.layout.size
        if P.shape != (n, n):
            raise ValueError(f"P has shape {P.shape}, expected ({n}, {n}) for blocks {x.layout.names()}")
        self.x = x
        self.P = P.copy()
        self._I = np.eye(n)
        self.iterations = iterations

    @property
    def layout(self) -> StateLayout:
        return self.x.layout

    def predict(self, model: ProcessModel, u: Any, dt: float) -> None:
        Q = model.noise(self.x, u, dt)
        both = getattr(model, "propagate_with_jacobian", None)
        if both is not None:  # one evaluation of the shared terms (the IMU model)
            x_new, Fm = both(self.x, u, dt)
        else:
            Fm = model.jacobian(self.x, u, dt)
            if Fm is None:
                Fm = numeric_process_jacobian(model, self.x, u, dt)
            x_new = model.propagate(self.x, u, dt)
        self.x = x_new
        P = Fm @ self.P @ Fm.T  # P⁻ = F P Fᵀ + Q
        P += Q
        self.P = P

    def update(self, model: MeasurementModel, z: Any, R: F, gate: float | None = None) -> UpdateResult:
        """One update; with ``iterations > 1`` an iterated EKF (Gauss-Newton on the same prior):
        ``y_i = z ⊟ h(x_i) + H_i (x_i ⊟ x⁻)``, ``x_i+1 = x⁻ ⊞ K_i y_i``.

        The Joseph form is evaluated expanded, ``P - K (P Hᵀ)ᵀ - (P Hᵀ) Kᵀ + K S Kᵀ`` (the same
        matrix for any gain, with rank-m products instead of n x n ones)."""
        x_prior = self.x
        xi = x_prior
        P = self.P
        d2 = 0.0
        y0 = np.zeros(model.dim)
        both = getattr(model, "predict_with_jacobian", None)
        for it in range(max(1, self.iterations)):
            if both is not None:  # h(x) and H from one evaluation
                z_hat, H = both(xi)
            else:
                H = model.jacobian(xi)
                z_hat = model.predict(xi)
            if H is None:
                H = numeric_measurement_jacobian(model, xi)
            y = model.residual(z, z_hat)  # y = z ⊟ h(x)
            if it == 0:
                y0 = y
            else:
                y = y + H @ xi.residual(x_prior)
            PHt = P @ H.T
            S = H @ PHt + R  # S = H P Hᵀ + R
            S = 0.5 * (S + S.T)
            try:
                Si = _inv_small(S)
            except np.linalg.LinAlgError:
                return UpdateResult(False, float("inf"), y0)
            if it == 0:
                d2 = float(y @ Si @ y)
                if not d2 >= 0.0:  # S not positive definite (or NaN)
                    return UpdateResult(False, float("inf"), y0)
                if gate is not None and not d2 <= gate:
                    return UpdateResult(False, d2, y)
            K = PHt @ Si  # K = P Hᵀ S⁻¹
            xi = x_prior.boxplus(K @ y)
        KPHt = K @ PHt.T
        P = P - KPHt
        P -= KPHt.T
        P += (K @ S) @ K.T  # = (I - K H) P (I - K H)ᵀ + K R Kᵀ
        self.P = P
        self.x = xi
        return UpdateResult(True, d2, y0)


def _inv_small(S: F) -> F:
    """``S⁻¹``; 1x1 and 3x3 in closed form (the adjugate: no LAPACK call for the common sizes)."""
    m = S.shape[0]
    if m == 1:
        d = float(S[0, 0])
        if d == 0.0 or not np.isfinite(d):
            raise np.linalg.LinAlgError("singular innovation covariance")
        return np.array([[1.0 / d]])
    if m != 3:
        return np.asarray(np.linalg.inv(S))
    a, b, c, d, e, f, g, h, i = S.ravel().tolist()
    A, B, C = e * i - f * h, c * h - b * i, b * f - c * e
    det = a * A + d * B + g * C
    if det == 0.0 or not np.isfinite(det):
        raise np.linalg.LinAlgError("singular innovation covariance")
    return np.array([[A, B, C], [f * g - d * i, a * i - c * g, c * d - a * f],
                     [d * h - e * g, b * g - a * h, a * e - b * d]]) / det
