"""Schema of the ``rosbag`` reader (``input.params``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import StrictModel


class TfPoseDecl(StrictModel):
    parent: str = Field(description="Parent frame id of the transform on /tf (e.g. the mocap world)")
    child: str = Field(description="Child frame id (e.g. the tracked rigid body)")


class RosbagConfig(StrictModel):
    topics: dict[str, str] = Field(
        default_factory=dict,
        description="Stream name -> topic.  Empty: every topic of a readable type is a stream named "
                    "after the topic.  A nav_msgs/Odometry topic also gives '<stream>.twist'")
    truth: list[str] = Field(default_factory=list,
                             description="Streams that are ground truth (a mocap topic): estimators never "
                                         "see them unless the pipeline allows it")
    tf_poses: dict[str, TfPoseDecl] = Field(
        default_factory=dict,
        description="Stream name -> parent/child frames: the poses of one transform published on /tf "
                    "(mocap truth published as tf), as a pose stream")
    time_source: Literal["header", "bag"] = Field(
        "header", description="Record time: the message header stamp, or the time the bag recorded it")
    body_frame: str = Field("base_link", description="Child frame id of PoseStamped / "
                                                     "PoseWithCovarianceStamped poses (they name none)")
    image_mode: Literal["unchanged", "grayscale", "color"] = Field(
        "grayscale", description="Images: as encoded, 8-bit grey, or 8-bit BGR")
    calibration: list[str] = Field(
        default_factory=list,
        description="Calibration files recorded with the bag (Kalibr camchain / imu / imucam YAML, EuRoC "
                    "sensor.yaml, URDF); relative paths are relative to the bag's folder.  Their extrinsics "
                    "join /tf_static's (a file wins where both give the same frame pair)")
    on_bad_record: Literal["skip", "error"] = Field(
        "skip", description="A NaN value, a time going backwards or an undecodable image: skip the message "
                            "with a warning (counted), or stop with an error naming bag, topic and message")
