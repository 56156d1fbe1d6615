"""ROS messages (as deserialized by rosbags) -> fusionkit records.  Plain functions, no I/O.

Each converter takes ``(msg, t_ns, ctx)`` and returns a record, or raises :class:`BadMessageError` with
what is wrong (the reader names the bag, topic and message).
"""

from __future__ import annotations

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

__all__ = ["CONVERTERS", "BadMessageError", "ConvertContext", "frame", "stamp_ns", "transform_matrix"]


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


def imu(msg: Any, t_ns: int, ctx: ConvertContext) -> Record:
    # this runs for every IMU message: attribute reads and tuple-built arrays keep it cheap
    w, a, o = msg.angular_velocity, msg.linear_acceleration, msg.orientation
    orient = None
    # REP-145: covariance[0] == -1 means no orientation estimate; all zeros means none either
    if msg.orientation_covariance[0] != -1.0 and (o.x or o.y or o.z or o.w):
        orient = np.array((o.x, o.y, o.z, o.w), dtype=np.float64)
    return ImuSample(t_ns, np.array((w.x, w.y, w.z), dtype=np.float64), np.array((a.x, a.y, a.z), dtype=np.float64),
                     frame(msg.header.frame_id), orient)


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
