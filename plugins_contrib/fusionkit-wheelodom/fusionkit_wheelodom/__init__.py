"""fusionkit-wheelodom: registers the ``wheel_odometry`` source with fusionkit."""

from __future__ import annotations

from fusionkit import hookimpl
from fusionkit_wheelodom.node import WheelOdometry

__all__ = ["WheelOdometry"]


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [WheelOdometry]
