"""Schema of the ``carmen`` reader."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import FrameId, StrictModel


class CarmenConfig(StrictModel):
    laser_message: Literal["auto", "FLASER", "ROBOTLASER1"] = Field(
        "auto", description="Which laser lines make the 'laser' stream; auto: FLASER if the log has any, "
                            "else ROBOTLASER1")
    flaser_fov_deg: float = Field(180.0, gt=0, le=360, description="Field of view of an FLASER scan, degrees "
                                  "(the format does not store it; beams spread evenly from -fov/2, right, to "
                                  "+fov/2, left)")
    flaser_endpoints: Literal["auto", "inclusive", "exclusive"] = Field(
        "auto", description="FLASER beam spacing: inclusive = fov/(n-1) (both ends measured), exclusive = fov/n; "
                            "auto: inclusive for an odd beam count (181, 361), exclusive for an even one")
    no_return_m: float = Field(80.0, gt=0, description="Ranges at or beyond this are 'no return' (CARMEN writes "
                               "the sensor maximum, ~81.9 m), metres; becomes the scans' range_max_m")
    min_range_m: float = Field(0.0, ge=0, description="Ranges below this are invalid, metres")
    timestamp: Literal["ipc", "logger"] = Field(
        "ipc", description="Which of a line's two trailing timestamps to use (seconds in the log)")
    timestamps: Literal["auto", "log", "index"] = Field(
        "auto", description="log: the lines' own times; index: scan k at k * index_period_s (for logs whose "
                            "times are unusable); auto: index when fewer than half the scans have distinct "
                            "times (the CSAIL log), else log")
    index_period_s: float = Field(0.2, gt=0, description="Time between scans when timestamps are 'index', s")
    poses: Literal["auto", "truth", "odometry"] = Field(
        "auto", description="What the poses in laser and ODOM lines are: truth = a corrected reference (marked "
                            "is_truth, never shown to estimators), odometry = raw robot odometry; auto: truth "
                            "when the file name contains 'corrected'")
    laser_frame: FrameId = Field("laser", description="frame_id of the LaserScan records")
    world_frame: FrameId = Field("map", description="Frame the log's poses are expressed in")
    body_frame: FrameId = Field("base_link", description="Frame whose pose the log's poses give")
