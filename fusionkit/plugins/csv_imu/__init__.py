"""The ``csv_imu`` reader: accelerometer / IMU CSV files with the columns named in the pipeline."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.csv_imu.reader import CsvImuReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [CsvImuReader]
