"""The ``imu_deadreckoning`` source: strapdown integration of a gravity- and bias-compensated IMU."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.imu_deadreckoning.node import ImuDeadReckoning


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [ImuDeadReckoning]
