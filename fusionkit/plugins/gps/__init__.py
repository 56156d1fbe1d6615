"""The ``gps`` source: fixes to gated positions in a local ENU frame; odometry-to-ENU alignment."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.gps.node import GpsSource


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [GpsSource]
