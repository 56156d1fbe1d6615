"""Estimators behind one :class:`~fusionkit.core.filters.base.Filter` protocol.

* :mod:`.base`: the protocol, process/measurement model contracts, numeric Jacobians, gating.
* :mod:`.ekf`: an error-state EKF in numpy with the Joseph-form update.
* :mod:`.ukf`: an error-state UKF built on filterpy's sigma-point machinery.
* :mod:`.inertial`: IMU-driven prediction of the navigation state
  (:func:`~fusionkit.core.state.imu_state_layout`).
* :mod:`.measurements`: position, velocity, pose and scaled visual-pose measurement models.
"""

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.filters.base import (
    Filter,
    MeasurementModel,
    ProcessModel,
    UpdateResult,
    chi2_gate,
    numeric_measurement_jacobian,
    numeric_process_jacobian,
)
from fusionkit.core.filters.ekf import ErrorStateEKF
from fusionkit.core.filters.ukf import ErrorStateUKF
from fusionkit.core.state import State

__all__ = [
    "ErrorStateEKF",
    "ErrorStateUKF",
    "Filter",
    "MeasurementModel",
    "ProcessModel",
    "UpdateResult",
    "chi2_gate",
    "make_filter",
    "numeric_measurement_jacobian",
    "numeric_process_jacobian",
]


def make_filter(kind: str, x: State, P: NDArray[np.float64], **kwargs: float) -> Filter:
    """``"ekf"`` or ``"ukf"`` on initial state ``x`` with tangent covariance ``P``."""
    if kind == "ekf":
        return ErrorStateEKF(x, P)
    if kind == "ukf":
        return ErrorStateUKF(x, P, **kwargs)
    raise ValueError(f"unknown filter {kind!r}; expected 'ekf' or 'ukf'")
