"""The ``fusion_ekf`` estimator: IMU-driven error-state EKF/UKF with named measurement sources."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.fusion.node import FusionEkf


@hookimpl
def fusionkit_register_estimators() -> list[type]:
    return [FusionEkf]
