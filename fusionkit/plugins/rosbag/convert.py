"""ROS messages (as deserialized by rosbags) -> fusionkit records.  Plain functions, no I/O.

Each converter takes ``(msg, t_ns, ctx)`` and returns a record, or raises :class:`BadMessageError` with
what is wrong (the reader names the bag, topic and message).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.types import (
    CameraFrame,
    GpsFix,
    ImuSample,
    LaserScan,
    MagneticFieldSample,
    PoseEstimate,
    Record,
    TwistEstimate,
)

__all__ = ["CONVERTERS", "IMU_CDR_TYPES", "IMU_TYPE", "BadMessageError", "ConvertContext", "ImuFields", "frame",
           "imu_fields", "imu_fields_cdr", "imu_record", "stamp_ns", "transform_matrix"]


class BadMessageError(Exception):
    """A message that cannot become a record (reason in the message)."""


@dataclass(frozen=True)
class ConvertContext:
    stream: str
    body_frame: str = "base_link"
    image_mode: str = "grayscale"


def frame(frame_id: str) -> str:
    """ROS 1 frame ids may start with '/'; tf2 and fusionkit do not."""
    return frame_id.lstrip("/")


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _vec(v: Any) -> NDArray[np.float64]:
    return np.array((v.x, v.y, v.z), dtype=np.float64)


def _quat(q: Any) -> NDArray[np.float64]:
    return np.array((q.x, q.y, q.z, q.w), dtype=np.float64)


def transform_matrix(tf: Any) -> NDArray[np.float64]:
    """``T_parent_child`` of a geometry_msgs/Transform."""
    from fusionkit.core.frames import se3_from_pq

    q = _quat(tf.rotation)
    if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
        raise BadMessageError("transform rotation is not a unit quaternion")
    return se3_from_pq(_vec(tf.translation), q / np.linalg.norm(q))


def _cov6(c: Any) -> NDArray[np.float64] | None:
    m = np.asarray(c, dtype=float).reshape(6, 6)
    return None if not m.any() else m


#: What the IMU paths below pass on: ``(header stamp ns, frame id, gyro xyz, accel xyz, orientation xyzw or None)``.
ImuFields = tuple[int, str, tuple[float, float, float], tuple[float, float, float],
                  tuple[float, float, float, float] | None]

IMU_TYPE = "sensor_msgs/msg/Imu"

#: The message types whose layout :func:`imu_fields_cdr` decodes by hand; a bag whose own definitions
#: of these differ from rosbags' default ROS 2 store is deserialized by rosbags instead.
IMU_CDR_TYPES = (IMU_TYPE, "std_msgs/msg/Header", "builtin_interfaces/msg/Time", "geometry_msgs/msg/Quaternion",
                 "geometry_msgs/msg/Vector3")

_CDR_IMU_HEAD = struct.Struct("<4xiII")  # encapsulation header, stamp sec (int32), nanosec, frame_id length
_CDR_IMU_BODY = struct.Struct("<37d")  # orientation 4, cov 9, angular velocity 3, cov 9, acceleration 3, cov 9


def _orientation(o: tuple[float, float, float, float], cov0: float) -> tuple[float, float, float, float] | None:
    # REP-145: covariance[0] == -1 means no orientation estimate; all zeros means none either
    return o if cov0 != -1.0 and (o[0] or o[1] or o[2] or o[3]) else None


def imu_fields(msg: Any) -> ImuFields:
    """The fields fusionkit uses of a sensor_msgs/Imu deserialized by rosbags."""
    w, a, o = msg.angular_velocity, msg.linear_acceleration, msg.orientation
    return (stamp_ns(msg.header.stamp), frame(msg.header.frame_id), (w.x, w.y, w.z), (a.x, a.y, a.z),
            _orientation((o.x, o.y, o.z, o.w), float(msg.orientation_covariance[0])))


def imu_fields_cdr(raw: bytes | memoryview) -> ImuFields | None:
    """The same fields read straight from a little-endian CDR sensor_msgs/Imu (ROS 2), or None.

    sensor_msgs/Imu is a header (int32 sec, uint32 nanosec, a NUL-terminated string) followed by 37
    float64s aligned to 8 bytes, so its values can be unpacked in one call instead of building rosbags'
    nested message objects.  None (let rosbags deserialize it, and report any error) for anything else:
    big-endian or other encapsulation, a bad string, a size that is not this layout's.
    """
    n_raw = len(raw)
    if n_raw < 16 or raw[0] != 0 or raw[1] != 1:
        return None
    sec, nanosec, n = _CDR_IMU_HEAD.unpack_from(raw)
    str_end = 16 + n
    if n < 1 or str_end > n_raw or raw[str_end - 1] != 0:
        return None
    pos = 4 + ((12 + n + 7) & ~7)  # CDR aligns to the data after the 4-byte encapsulation header
    if not 0 <= n_raw - (pos + 296) <= 3:
        return None
    try:
        frame_id = bytes(raw[16:str_end - 1]).decode()
    except UnicodeDecodeError:
        return None
    v = _CDR_IMU_BODY.unpack_from(raw, pos)
    return (sec * 1_000_000_000 + nanosec, frame(frame_id), v[13:16], v[25:28], _orientation(v[0:4], v[4]))


def imu_record(f: ImuFields, t_ns: int) -> ImuSample:
    o = f[4]
    return ImuSample(t_ns, np.array(f[2], dtype=np.float64), np.array(f[3], dtype=np.float64), f[1],
                     None if o is None else np.array(o, dtype=np.float64))


def imu(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    return imu_record(imu_fields(msg), t_ns)


def odometry(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    pose = msg.pose.pose
    return PoseEstimate(t_ns, _vec(pose.position), _quat(pose.orientation), frame(msg.header.frame_id),
                        frame(msg.child_frame_id) or ctx.body_frame, _cov6(msg.pose.covariance))


def odometry_twist(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    child = frame(msg.child_frame_id) or ctx.body_frame
    tw = msg.twist.twist
    return TwistEstimate(t_ns, _vec(tw.linear), _vec(tw.angular), child, child, _cov6(msg.twist.covariance))


def pose_stamped(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    return PoseEstimate(t_ns, _vec(msg.pose.position), _quat(msg.pose.orientation), frame(msg.header.frame_id),
                        ctx.body_frame)


def pose_cov_stamped(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    pose = msg.pose.pose
    return PoseEstimate(t_ns, _vec(pose.position), _quat(pose.orientation), frame(msg.header.frame_id),
                        ctx.body_frame, _cov6(msg.pose.covariance))


def transform_stamped(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    tr = msg.transform
    return PoseEstimate(t_ns, _vec(tr.translation), _quat(tr.rotation), frame(msg.header.frame_id),
                        frame(msg.child_frame_id))


def navsatfix(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    cov = None
    if int(msg.position_covariance_type) != 0:  # COVARIANCE_TYPE_UNKNOWN
        cov = np.asarray(msg.position_covariance, dtype=float).reshape(3, 3)
    return GpsFix(t_ns, float(msg.latitude), float(msg.longitude), float(msg.altitude), cov,
                  int(msg.status.status), frame(msg.header.frame_id))


def laserscan(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    inten = np.asarray(msg.intensities, dtype=float)
    return LaserScan(t_ns, float(msg.angle_min), float(msg.angle_increment), np.asarray(msg.ranges, dtype=float),
                     float(msg.range_min), float(msg.range_max), frame(msg.header.frame_id),
                     inten if len(inten) else None)


def magnetic(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    return MagneticFieldSample(t_ns, _vec(msg.magnetic_field), frame(msg.header.frame_id))


_MONO = {"mono8": np.uint8, "8uc1": np.uint8, "mono16": np.uint16, "16uc1": np.uint16}
_COLOR = {"bgr8": None, "rgb8": "RGB2BGR", "bgra8": "BGRA2BGR", "rgba8": "RGBA2BGR"}
_BAYER = {"bayer_rggb8": "BayerRG2BGR", "bayer_bggr8": "BayerBG2BGR", "bayer_gbrg8": "BayerGB2BGR",
          "bayer_grbg8": "BayerGR2BGR"}


def _to_mode(img: NDArray[Any], mode: str) -> NDArray[Any]:
    import cv2

    if mode == "grayscale" and img.ndim == 3:
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    if mode == "color" and img.ndim == 2:
        if img.dtype != np.uint8:
            img = (img >> 8).astype(np.uint8)
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    if mode == "grayscale" and img.dtype != np.uint8:
        return (img >> 8).astype(np.uint8)
    return img


def image(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    import cv2

    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if len(data) < h * step:
        raise BadMessageError(f"image data has {len(data)} bytes, expected {h * step} ({h} rows of {step})")
    rows = data[: h * step].reshape(h, step)
    if enc in _MONO:
        dt = np.dtype(_MONO[enc]).newbyteorder(">" if msg.is_bigendian else "<")
        img = rows[:, : w * dt.itemsize].copy().view(dt).reshape(h, w).astype(_MONO[enc])
    elif enc in _COLOR or enc in _BAYER:
        ch = 4 if enc in ("bgra8", "rgba8") else (1 if enc in _BAYER else 3)
        img = rows[:, : w * ch].reshape(h, w, ch) if ch > 1 else rows[:, :w].copy()
        code = _COLOR.get(enc) if enc in _COLOR else _BAYER[enc]
        img = np.ascontiguousarray(img) if code is None else np.asarray(
            cv2.cvtColor(np.ascontiguousarray(img), getattr(cv2, f"COLOR_{code}")))
    else:
        raise BadMessageError(f"image encoding {msg.encoding!r} is not supported "
                         f"(supported: {', '.join([*_MONO, *_COLOR, *_BAYER])})")
    return CameraFrame(t_ns, ctx.stream, _to_mode(img, ctx.image_mode), frame(msg.header.frame_id))


def compressed_image(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    import cv2

    flag = {"unchanged": cv2.IMREAD_UNCHANGED, "grayscale": cv2.IMREAD_GRAYSCALE,
            "color": cv2.IMREAD_COLOR}[ctx.image_mode]
    img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), flag)
    if img is None:
        raise BadMessageError(f"compressed image ({msg.format!r}) cannot be decoded")
    return CameraFrame(t_ns, ctx.stream, img, frame(msg.header.frame_id))


Converter = Callable[[Any, int, ConvertContext], Record]

#: ROS message type -> (stream type, converter), for every message a topic may be read from.
CONVERTERS: Mapping[str, tuple[str, Converter]] = {
    "sensor_msgs/msg/Imu": ("imu", imu),
    "sensor_msgs/msg/Image": ("camera", image),
    "sensor_msgs/msg/CompressedImage": ("camera", compressed_image),
    "sensor_msgs/msg/NavSatFix": ("gps", navsatfix),
    "sensor_msgs/msg/LaserScan": ("laser", laserscan),
    "sensor_msgs/msg/MagneticField": ("magnetic", magnetic),
    "nav_msgs/msg/Odometry": ("pose", odometry),
    "geometry_msgs/msg/PoseStamped": ("pose", pose_stamped),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", pose_cov_stamped),
    "geometry_msgs/msg/TransformStamped": ("pose", transform_stamped),
}

#: Extra streams one topic gives: message type -> (name suffix, stream type, converter).
EXTRA_STREAMS: Mapping[str, tuple[str, str, Converter]] = {
    "nav_msgs/msg/Odometry": (".twist", "twist", odometry_twist),
}

TF_TYPE = "tf2_msgs/msg/TFMessage"
