"""The ``carmen`` reader: CARMEN log files (plain or gzip) with FLASER / ROBOTLASER1 / ODOM lines."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.carmen.reader import CarmenReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [CarmenReader]
