"""An error-state extended Kalman filter in numpy.

Predict (nominal state moved by the model, error covariance by its Jacobian)::

    x⁻ = f(x, u, dt)
    P⁻ = F P Fᵀ + Q

Only the rows of ``F`` that differ from the identity are used when the model says which they are
(``propagate_with_jacobian_block``: the IMU model moves only ``p, v, θ``).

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
from scipy.linalg import lapack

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

_dposv = lapack.dposv  # S X = B by Cholesky (one call: factor and solve)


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
        self._rhs: dict[int, F] = {}  # LAPACK right-hand sides [H P | y], one per measurement size

    @property
    def layout(self) -> StateLayout:
        return self.x.layout

    def predict(self, model: ProcessModel, u: Any, dt: float) -> None:
        Q = model.noise(self.x, u, dt)
        block = getattr(model, "propagate_with_jacobian_block", None)
        if block is not None:  # F = I but for a few rows (the IMU model: p, v, θ by p, v, θ, b_a, b_g)
            x_new, r, c, Fb = block(self.x, u, dt)
            self.x = x_new
            self.P = _predict_rows(self.P, r, c, Fb, Q)
            return
        both = getattr(model, "propagate_with_jacobian", None)
        if both is not None:  # one evaluation of the shared terms
            x_new, Fm = both(self.x, u, dt)
        else:
            Fm = model.jacobian(self.x, u, dt)
            if Fm is None:
                Fm = numeric_process_jacobian(model, self.x, u, dt)
            x_new = model.propagate(self.x, u, dt)
        self.x = x_new
        Fm = np.asarray(Fm, dtype=float)
        P = Fm.dot(self.P).dot(Fm.T)  # P⁻ = F P Fᵀ + Q
        P += Q
        self.P = P

    def update(self, model: MeasurementModel, z: Any, R: F, gate: float | None = None) -> UpdateResult:
        """One update; with ``iterations > 1`` an iterated EKF (Gauss-Newton on the same prior):
        ``y_i = z ⊟ h(x_i) + H_i (x_i ⊟ x⁻)``, ``x_i+1 = x⁻ ⊞ K_i y_i``.

        ``S`` is factored once (Cholesky, LAPACK ``dposv``), which solves for ``Kᵀ = S⁻¹ H P`` and
        ``S⁻¹ y`` together (``P`` is symmetric, so ``H P = (P Hᵀ)ᵀ``); a non-positive-definite ``S``
        rejects the update.  The Joseph form is evaluated expanded and exactly symmetric,
        ``P + T + Tᵀ`` with ``T = K (½ S Kᵀ - H P)``: the same matrix as
        ``(I - K H) P (I - K H)ᵀ + K R Kᵀ`` for any gain, with rank-m products instead of n x n ones."""
        x_prior = self.x
        xi = x_prior
        P = self.P
        n = P.shape[0]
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
                y = y + H.dot(xi.residual(x_prior))
            HP = H.dot(P)  # H P = (P Hᵀ)ᵀ
            S = HP.dot(H.T) + R  # S = H P Hᵀ + R
            m = S.shape[0]
            B = self._rhs.get(m)
            if B is None or B.shape[1] != n + 1:
                B = self._rhs[m] = np.empty((m, n + 1), order="F")
            B[:, :n] = HP
            B[:, n] = y
            _, X, info = _dposv(S, B, overwrite_a=0, overwrite_b=1)  # S X = [H P | y]
            if info != 0:  # S not positive definite
                return UpdateResult(False, float("inf"), y0)
            Kt = X[:, :n]  # Kᵀ = S⁻¹ H P
            if it == 0:
                d2 = float(y.dot(X[:, n]))  # yᵀ S⁻¹ y
                if not d2 >= 0.0:  # NaN
                    return UpdateResult(False, float("inf"), y0)
                if gate is not None and not d2 <= gate:
                    return UpdateResult(False, d2, y)
            xi = x_prior.boxplus(HP.T.dot(X[:, n]) if it == 0 else Kt.T.dot(y))  # x⁻ ⊞ K y
        T = Kt.T.dot(S.dot(Kt) * 0.5 - HP)  # T = K (½ S Kᵀ - H P)
        Pn = P + T
        Pn += T.T  # P - K H P - P Hᵀ Kᵀ + K S Kᵀ
        self.P = Pn
        self.x = xi
        return UpdateResult(True, d2, y0)


def _predict_rows(P: F, r: slice, c: slice, Fb: F, Q: F) -> F:
    """``F P Fᵀ + Q`` for ``F`` = I but ``F[r] = 0`` outside ``c`` and ``F[r, c] = Fb`` (``r ⊆ c``):
    ``M = Fb P[c]`` gives rows and columns ``r``, and ``(F P Fᵀ)[r, r] = M[:, c] Fbᵀ``; the rest of
    ``P`` is unchanged.  Returns a new array (``P`` itself may be held elsewhere)."""
    M = Fb.dot(P[c])
    Pn = P.copy()
    Pn[r] = M
    Pn[:, r] = M.T
    Mrr = M[:, c].dot(Fb.T)
    Mrr += Mrr.T
    Mrr *= 0.5  # exactly symmetric
    Pn[r, r] = Mrr
    Pn += Q  # P⁻ = F P Fᵀ + Q
    return Pn
