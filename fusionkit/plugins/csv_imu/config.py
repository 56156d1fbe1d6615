"""Schema of the ``csv_imu`` reader (``input.params``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionkit.core.config import StrictModel

Column = int | str


class ImuColumns(StrictModel):
    t: Column = Field(0, description="Time column: 0-based index, or its name in the header row")
    accel_x: Column = Field(1, description="Accelerometer x column (index or header name)")
    accel_y: Column = Field(2, description="Accelerometer y column (index or header name)")
    accel_z: Column = Field(3, description="Accelerometer z column (index or header name)")
    gyro_x: Column | None = Field(None, description="Gyro x column; the three gyro columns are all given or "
                                                    "none (accelerometer-only files: gyro_rad_s is NaN)")
    gyro_y: Column | None = Field(None, description="Gyro y column")
    gyro_z: Column | None = Field(None, description="Gyro z column")

    @model_validator(mode="after")
    def _gyro_all_or_none(self) -> ImuColumns:
        given = [c is not None for c in (self.gyro_x, self.gyro_y, self.gyro_z)]
        if any(given) and not all(given):
            raise ValueError("give all three gyro columns (gyro_x, gyro_y, gyro_z) or none")
        return self


class StepColumn(StrictModel):
    column: Column = Field(description="Column of a cumulative step counter (index or header name); each "
                                       "increase by n gives n StepEvent records at that row's time")
    truth: bool = Field(True, description="The counter is ground truth (a separate step-counting device)")


class CsvImuConfig(StrictModel):
    columns: ImuColumns = Field(default_factory=ImuColumns,
                                description="Which column holds what (default: time, then accelerometer "
                                            "x, y, z in the first four columns, no gyro)")
    time_unit: Literal["ns", "us", "ms", "s"] = Field("ns", description="Unit of the time column")
    accel_unit: Literal["m/s^2", "g"] = Field("m/s^2", description="Unit of the accelerometer columns "
                                                                   "(g = 9.80665 m/s^2)")
    gyro_unit: Literal["rad/s", "deg/s"] = Field("rad/s", description="Unit of the gyro columns")
    header: Literal["auto", "yes", "no"] = Field("auto", description="Whether the first row names the "
                                                                     "columns (auto: it does when it is not "
                                                                     "all numbers)")
    delimiter: str = Field(",", min_length=1, max_length=1, description="Column separator")
    frame_id: str = Field("imu", description="Frame id of the samples")
    steps: dict[str, StepColumn] = Field(default_factory=dict,
                                         description="Stream name -> a cumulative step-counter column")
    on_bad_record: Literal["skip", "error"] = Field(
        "skip", description="A NaN value or a time going backwards: skip the row with a warning (counted), "
                            "or stop with an error naming file and line")
