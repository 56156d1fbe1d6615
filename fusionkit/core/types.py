"""Frozen, typed, timestamped records that flow between nodes.

Every record has ``t_ns``: integer nanoseconds on the recording's own clock.  Vectors are numpy arrays
of float64; frame ids name frames of the transform tree (see :mod:`fusionkit.core.frames`).

Records are immutable containers: a node never changes a record it received, it emits a new one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "STREAM_TYPES",
    "CameraFrame",
    "ControlMessage",
    "GpsFix",
    "ImuSample",
    "LaserScan",
    "MagneticFieldSample",
    "MapRescale",
    "PoseEstimate",
    "PosePrior",
    "Record",
    "ResetCommand",
    "StepEvent",
    "TwistEstimate",
    "VelocitySync",
    "stream_type_name",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Record:
    """Base of every record: a timestamp in integer nanoseconds."""

    t_ns: int

    type_name: ClassVar[str] = "record"


@dataclass(frozen=True, slots=True)
class ImuSample(Record):
    """One inertial sample in the IMU frame ``frame_id``.

    ``gyro_rad_s`` is the angular rate, ``accel_m_s2`` the specific force (reads +9.81 m/s^2 up at rest).
    ``orientation_quat_xyzw`` is an optional INS attitude (IMU frame in the INS world frame).
    """

    gyro_rad_s: FloatArray
    accel_m_s2: FloatArray
    frame_id: str = "imu"
    orientation_quat_xyzw: FloatArray | None = None

    type_name: ClassVar[str] = "imu"


@dataclass(frozen=True, slots=True)
class CameraFrame(Record):
    """One image from camera ``camera_id`` (8-bit grey HxW or colour HxWx3, as decoded)."""

    camera_id: str
    image: NDArray[Any]
    frame_id: str = "cam0"

    type_name: ClassVar[str] = "camera"


@dataclass(frozen=True, slots=True)
class GpsFix(Record):
    """A GNSS fix: WGS-84 latitude/longitude in degrees, ellipsoidal altitude in metres.

    ``covariance_enu_m2`` is the 3x3 position covariance in the local east-north-up frame, or None
    when the receiver gave none.  ``status`` < 0 means no fix (ROS NavSatStatus convention).
    """

    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    covariance_enu_m2: FloatArray | None = None
    status: int = 0
    frame_id: str = "gps"

    type_name: ClassVar[str] = "gps"


@dataclass(frozen=True, slots=True)
class LaserScan(Record):
    """A planar laser scan: beam ``i`` points at ``angle_min_rad + i * angle_increment_rad``."""

    angle_min_rad: float
    angle_increment_rad: float
    ranges_m: FloatArray
    range_min_m: float = 0.0
    range_max_m: float = float("inf")
    frame_id: str = "laser"
    intensities: FloatArray | None = None

    type_name: ClassVar[str] = "laser"

    def angles_rad(self) -> FloatArray:
        """Angle of every beam, in radians."""
        return np.asarray(self.angle_min_rad + self.angle_increment_rad * np.arange(len(self.ranges_m)),
                          dtype=np.float64)


@dataclass(frozen=True, slots=True)
class MagneticFieldSample(Record):
    """A magnetometer sample in tesla, in frame ``frame_id``."""

    field_T: FloatArray
    frame_id: str = "imu"

    type_name: ClassVar[str] = "magnetic"


@dataclass(frozen=True, slots=True)
class PoseEstimate(Record):
    """The pose of ``child_frame_id`` in ``frame_id``: ``T_frame_child`` as position and quaternion.

    ``covariance`` is 6x6 over (x, y, z, rx, ry, rz) with the rotation part in the child frame's tangent
    space, or None.  ``status`` says how the producer is doing ("ok", "initializing", "lost", ...).
    """

    p_m: FloatArray
    quat_xyzw: FloatArray
    frame_id: str = "world"
    child_frame_id: str = "base_link"
    covariance: FloatArray | None = None
    status: str = "ok"

    type_name: ClassVar[str] = "pose"

    def matrix(self) -> FloatArray:
        """The 4x4 homogeneous transform ``T_frame_child``."""
        from fusionkit.core.frames import se3_from_pq

        return se3_from_pq(self.p_m, self.quat_xyzw)


@dataclass(frozen=True, slots=True)
class TwistEstimate(Record):
    """Linear (m/s) and angular (rad/s) velocity of ``child_frame_id``, expressed in ``frame_id``."""

    linear_m_s: FloatArray
    angular_rad_s: FloatArray
    frame_id: str = "base_link"
    child_frame_id: str = "base_link"
    covariance: FloatArray | None = None

    type_name: ClassVar[str] = "twist"


@dataclass(frozen=True, slots=True)
class StepEvent(Record):
    """One detected step: stride length in metres and the heading (rad, ENU yaw) it was walked along.

    ``displacement_m`` is the 2D (east, north) displacement the step implies, with ``covariance_m2``.
    """

    stride_m: float
    heading_rad: float = 0.0
    displacement_m: FloatArray = field(default_factory=lambda: np.zeros(2))
    covariance_m2: FloatArray | None = None
    frame_id: str = "world"

    type_name: ClassVar[str] = "step"


@dataclass(frozen=True, slots=True)
class ControlMessage(Record):
    """Base of the messages one node sends another to steer it (delivered on feedback edges)."""

    type_name: ClassVar[str] = "control"


@dataclass(frozen=True, slots=True)
class ResetCommand(ControlMessage):
    """Reset position and velocity to zero at ``t_ns`` (e.g. at the tracker's first keyframe)."""

    reason: str = ""


@dataclass(frozen=True, slots=True)
class VelocitySync(ControlMessage):
    """Take this velocity (m/s, in ``frame_id``) as the receiver's own, e.g. from the fused estimate."""

    velocity_m_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    covariance_m2_s2: FloatArray | None = None
    frame_id: str = "world"


@dataclass(frozen=True, slots=True)
class PosePrior(ControlMessage):
    """The receiver's own pose as another node predicts it, for its motion model: ``child_frame_id`` in
    ``frame_id`` (e.g. the fusion graph's estimate of a tracker's camera in the tracker's map, in that
    map's units; a receiver ignores priors in a frame it does not know)."""

    p_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    quat_xyzw: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    frame_id: str = "map"
    child_frame_id: str = "cam0"


@dataclass(frozen=True, slots=True)
class MapRescale(ControlMessage):
    """Multiply the receiver's map ``frame_id`` by ``factor`` (every point and pose position), from the
    record's time on: e.g. the fusion graph making a monocular tracker's map metric.  A receiver ignores
    a rescale of a map it does not hold."""

    frame_id: str = "map"
    factor: float = 1.0


#: Stream type names used in pipeline YAML, mapped to the record class a stream carries.
#: Plugins may add their own through the ``fusionkit_register_record_types`` hook.
STREAM_TYPES: MappingProxyType[str, type[Record]] = MappingProxyType({
    cls.type_name: cls
    for cls in (
        ImuSample,
        CameraFrame,
        GpsFix,
        LaserScan,
        MagneticFieldSample,
        PoseEstimate,
        TwistEstimate,
        StepEvent,
        ControlMessage,
    )
})


def stream_type_name(cls: type[Record]) -> str:
    """The pipeline name of a record class (``ImuSample`` -> ``"imu"``)."""
    return cls.type_name
