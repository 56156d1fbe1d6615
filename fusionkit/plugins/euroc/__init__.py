"""The ``euroc`` reader: EuRoC / ASL dataset folders (``mav0/imu0``, ``cam0``, ground truth, sensor.yaml)."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.euroc.reader import EurocReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [EurocReader]
