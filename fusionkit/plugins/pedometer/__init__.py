"""The ``pedometer`` source (steps from the accelerometer magnitude) and the ``steps_csv`` sink."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.pedometer.node import Pedometer, StepsCsv


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [Pedometer]


@hookimpl
def fusionkit_register_sinks() -> list[type]:
    return [StepsCsv]
