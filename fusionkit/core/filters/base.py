"""The Filter protocol and the model contracts every estimator shares.

A filter keeps a nominal :class:`~fusionkit.core.state.State` ``x`` and the covariance ``P`` of the
error ``δx`` in the layout's tangent space (true state = ``x ⊞ δx``).  Models describe the physics:

* a :class:`ProcessModel` moves the nominal state, ``x_k+1 = f(x_k, u, dt)``, gives the error-state
  Jacobian ``F = ∂(f(x ⊞ δx) ⊟ f(x))/∂δx`` (or None: central differences are used) and the discrete
  process noise ``Q`` in the tangent space;
* a :class:`MeasurementModel` predicts ``h(x)``, forms the innovation ``y = z ⊟ h(x)`` and gives
  ``H = ∂(h(x ⊞ δx) ⊟ h(x))/∂δx`` (or None).

Updates are gated on the Mahalanobis distance ``d² = yᵀ S⁻¹ y`` with ``S = H P Hᵀ + R`` against a
chi-square quantile (:func:`chi2_gate`); a rejected update leaves the filter unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from scipy.special import gammaincinv

from fusionkit.core.state import State, StateLayout

__all__ = [
    "Filter",
    "MeasurementModel",
    "ProcessModel",
    "UpdateResult",
    "chi2_gate",
    "initialize_block",
    "numeric_measurement_jacobian",
    "numeric_process_jacobian",
]

F = NDArray[np.float64]


class ProcessModel(Protocol):
    """Nominal propagation, its error-state Jacobian and the discrete process noise."""

    def propagate(self, x: State, u: Any, dt: float) -> State: ...

    def jacobian(self, x: State, u: Any, dt: float) -> F | None: ...

    def noise(self, x: State, u: Any, dt: float) -> F: ...


class MeasurementModel(Protocol):
    """``h(x)``, the innovation ``z ⊟ h(x)`` and ``H`` (None: central differences)."""

    dim: int

    def predict(self, x: State) -> Any: ...

    def residual(self, z: Any, z_hat: Any) -> F: ...

    def jacobian(self, x: State) -> F | None: ...


@dataclass(frozen=True)
class UpdateResult:
    """What one update did: accepted or gated out, the innovation and its squared Mahalanobis distance."""

    accepted: bool
    mahalanobis2: float
    y: F


@runtime_checkable
class Filter(Protocol):
    """What the fusion node needs from an estimator (EKF and UKF both satisfy it)."""

    x: State
    P: F

    @property
    def layout(self) -> StateLayout: ...

    def predict(self, model: ProcessModel, u: Any, dt: float) -> None:
        """Move the state by ``dt`` seconds driven by input ``u`` (e.g. an IMU sample)."""
        ...

    def update(self, model: MeasurementModel, z: Any, R: F, gate: float | None = None) -> UpdateResult:
        """Fuse measurement ``z`` with noise ``R`` unless ``d²`` exceeds ``gate``."""
        ...


def chi2_gate(dim: int, probability: float) -> float:
    """The squared Mahalanobis distance below which a ``dim``-dimensional innovation is accepted.

    The chi-square quantile ``2 P⁻¹(dim/2, probability)`` with ``P⁻¹`` the inverse regularised lower
    incomplete gamma function (the same number as ``scipy.stats.chi2.ppf``, without importing
    ``scipy.stats``: about 1.5 s of CPU at every pipeline start on these machines)."""
    return float(2.0 * gammaincinv(0.5 * dim, probability))


def numeric_process_jacobian(model: ProcessModel, x: State, u: Any, dt: float, eps: float = 1e-6) -> F:
    """``F`` by central differences through ``⊞`` and ``⊟``."""
    n = x.layout.size
    fx = model.propagate(x, u, dt)
    J = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (model.propagate(x.boxplus(e), u, dt).residual(fx)
                   - model.propagate(x.boxplus(-e), u, dt).residual(fx)) / (2 * eps)
    return J


def numeric_measurement_jacobian(model: MeasurementModel, x: State, eps: float = 1e-6) -> F:
    """``H`` by central differences through ``⊞`` and the model's residual."""
    n = x.layout.size
    hx = model.predict(x)
    J = np.zeros((model.dim, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (model.residual(model.predict(x.boxplus(e)), hx)
                   - model.residual(model.predict(x.boxplus(-e)), hx)) / (2 * eps)
    return J


def initialize_block(x: State, P: F, name: str, value_of: Any, z: Any, R: F,
                     z_boxplus: Any, eps: float = 1e-6) -> tuple[State, F]:
    """Set block ``name`` from a measurement and give it a consistent covariance.

    ``value_of(x, z)`` computes the block's value from the rest of the state and the measurement
    ``z``; ``z_boxplus(z, dz)`` perturbs the measurement in its tangent (noise ``R``).  With
    ``J = ∂value/∂δx`` (the block's own columns zeroed) and ``Jz = ∂value/∂δz``, the block's rows of P
    become ``J P`` and its own covariance ``J P Jᵀ + Jz R Jzᵀ``: the landmark-initialisation rule, so
    that the new block is correlated with the state it was computed from.
    """
    layout = x.layout
    block = layout.block(name)
    sl = layout.slice(name)
    x0 = x.copy()
    x0[name] = value_of(x, z)
    v0 = x0[name]
    n = layout.size
    J = np.zeros((block.size, n))
    for i in range(n):
        if sl.start <= i < sl.stop:
            continue
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (block.residual(value_of(x.boxplus(e), z), v0)
                   - block.residual(value_of(x.boxplus(-e), z), v0)) / (2 * eps)
    m = R.shape[0]
    Jz = np.zeros((block.size, m))
    for i in range(m):
        e = np.zeros(m)
        e[i] = eps
        Jz[:, i] = (block.residual(value_of(x, z_boxplus(z, e)), v0)
                    - block.residual(value_of(x, z_boxplus(z, -e)), v0)) / (2 * eps)
    P = P.copy()
    P[sl, :] = 0.0
    P[:, sl] = 0.0
    cross = J @ P
    P_block = cross @ J.T + Jz @ R @ Jz.T
    P[sl, :] = cross
    P[:, sl] = cross.T
    P[sl, sl] = P_block
    return x0, 0.5 * (P + P.T)
