"""The ``fusion_ekf`` estimator (IMU-driven error-state EKF/UKF with named measurement sources) and the
``truth_scaled_pose`` experiment source."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.fusion.truth_source import TruthScaledPose


@hookimpl
def fusionkit_register_estimators() -> list[type]:
    return [FusionEkf]


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [TruthScaledPose]
