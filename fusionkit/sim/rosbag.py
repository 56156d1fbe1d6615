"""Write a simulated recording as a ROS 1 bag or a ROS 2 bag (sqlite3), with rosbags' writers.

Topics (header stamps = sample times; frame ids as in :mod:`fusionkit.sim.recording`):

========================  ==========================  ==========================================
``/cam0/image_raw``       sensor_msgs/Image (mono8)   ray-cast camera frames
``/cam0/camera_info``     sensor_msgs/CameraInfo      intrinsics and distortion, once per frame
``/imu0``                 sensor_msgs/Imu             the helmet IMU (no orientation)
``/ins``                  sensor_msgs/Imu             the INS: orientation in its own world
``/scan``                 sensor_msgs/LaserScan       2D LIDAR (``inf``: no return)
``/gps/fix``              sensor_msgs/NavSatFix       GPS fixes (trail)
``/vicon/helmet``         geometry_msgs/PoseStamped   mocap marker body in the y-up mocap world
``/groundtruth/pose``     geometry_msgs/PoseStamped   exact body pose in ``world``
``/tf_static``            tf2_msgs/TFMessage          ``base_link`` -> every sensor, ``world`` -> ``mocap``
========================  ==========================  ==========================================

The bag is written beside its destination and moved into place when complete.
"""

from __future__ import annotations

import contextlib
import heapq
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.errors import InputError
from fusionkit.sim.recording import Recording

__all__ = ["TOPICS", "write_rosbag"]

TOPICS: dict[str, str] = {
    "cam0": "/cam0/image_raw", "imu": "/imu0", "ins": "/ins", "scan": "/scan", "gps": "/gps/fix",
    "mocap": "/vicon/helmet", "truth": "/groundtruth/pose",
}


def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if not ros1:
        return get_typestore(Stores.LATEST)
    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return store


class _Msgs:
    """Builds the messages of one typestore (ROS 1 headers carry a sequence number, ROS 2 ones do not)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = _typestore(ros1)
        self.T = self.store.types
        self.serialize = self.store.serialize_ros1 if ros1 else self.store.serialize_cdr
        self._seq: dict[str, int] = {}

    def header(self, t_ns: int, frame_id: str) -> Any:
        T = self.T
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.ros1:
            seq = self._seq.get(frame_id, 0)
            self._seq[frame_id] = seq + 1
            return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame_id)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def vec(self, v: Any) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(self, q: Any) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def pose_stamped(self, t: int, frame_id: str, p: Any, q: Any) -> Any:
        T = self.T
        pt = T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))
        pose = T["geometry_msgs/msg/Pose"](position=pt, orientation=self.quat(q))
        return T["geometry_msgs/msg/PoseStamped"](header=self.header(t, frame_id), pose=pose)

    def imu(self, t: int, frame_id: str, w: Any, a: Any, q: Any | None, q_var: float) -> Any:
        T = self.T
        cov_o = np.zeros(9)
        if q is None:
            q = (0.0, 0.0, 0.0, 1.0)
            cov_o[0] = -1.0  # REP-145: no orientation estimate
        else:
            cov_o[[0, 4, 8]] = q_var
        return T["sensor_msgs/msg/Imu"](header=self.header(t, frame_id), orientation=self.quat(q),
                                         orientation_covariance=cov_o, angular_velocity=self.vec(w),
                                         angular_velocity_covariance=np.zeros(9), linear_acceleration=self.vec(a),
                                         linear_acceleration_covariance=np.zeros(9))


def _camera_info(m: _Msgs, rec: Recording, t: int) -> Any:
    cam = rec.camera
    K = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], float)
    P = np.array([cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], float)
    model = "equidistant" if cam.distortion_model == "equidistant" else "plumb_bob"
    D = np.array(list(cam.distortion) + ([0.0] if model == "plumb_bob" and len(cam.distortion) == 4 else []))
    T = m.T
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    R = np.eye(3).ravel()
    kw = {"D": D, "K": K, "R": R, "P": P} if m.ros1 else {"d": D, "k": K, "r": R, "p": P}
    return T["sensor_msgs/msg/CameraInfo"](header=m.header(t, "cam0"), height=cam.height, width=cam.width,
                                            distortion_model=model, binning_x=0, binning_y=0, roi=roi, **kw)


def _messages(rec: Recording, m: _Msgs) -> Iterator[tuple[int, str, str, Any]]:
    """Every message as ``(t_ns, topic, msgtype, message)``, stream by stream (merged by the caller)."""
    T = m.T
    streams = rec.streams()

    def imu_msgs() -> Iterator[tuple[int, str, str, Any]]:
        d = rec.imu
        for k in range(len(d.t_ns)):
            t = int(d.t_ns[k])
            yield t, "/imu0", "sensor_msgs/msg/Imu", m.imu(t, "imu0", d.gyro_rad_s[k], d.accel_m_s2[k], None, 0.0)

    def ins_msgs() -> Iterator[tuple[int, str, str, Any]]:
        d = rec.ins
        assert d is not None
        var = rec.config.ins.attitude_noise_rad ** 2
        for k in range(len(d.t_ns)):
            t = int(d.t_ns[k])
            yield t, "/ins", "sensor_msgs/msg/Imu", m.imu(t, "ins0", d.gyro_rad_s[k], d.accel_m_s2[k],
                                                          d.quat_xyzw[k], var)

    def truth_msgs() -> Iterator[tuple[int, str, str, Any]]:
        t_ns, p, q, _ = rec.truth()
        for k in range(len(t_ns)):
            t = int(t_ns[k])
            yield t, "/groundtruth/pose", "geometry_msgs/msg/PoseStamped", m.pose_stamped(t, "world", p[k], q[k])

    def mocap_msgs() -> Iterator[tuple[int, str, str, Any]]:
        d = rec.mocap
        assert d is not None
        for k in range(len(d.t_ns)):
            t = int(d.t_ns[k])
            yield t, "/vicon/helmet", "geometry_msgs/msg/PoseStamped", m.pose_stamped(t, "mocap", d.p_m[k],
                                                                                       d.quat_xyzw[k])

    def scan_msgs() -> Iterator[tuple[int, str, str, Any]]:
        d = rec.laser
        assert d is not None
        n = d.ranges_m.shape[1]
        dt_scan = 1.0 / rec.config.lidar.rate_hz
        for k in range(len(d.t_ns)):
            t = int(d.t_ns[k])
            yield t, "/scan", "sensor_msgs/msg/LaserScan", T["sensor_msgs/msg/LaserScan"](
                header=m.header(t, "scan0"), angle_min=d.angle_min_rad,
                angle_max=d.angle_min_rad + d.angle_increment_rad * (n - 1), angle_increment=d.angle_increment_rad,
                time_increment=0.0, scan_time=dt_scan, range_min=d.range_min_m, range_max=d.range_max_m,
                ranges=d.ranges_m[k].astype(np.float32), intensities=np.zeros(0, np.float32))

    def gps_msgs() -> Iterator[tuple[int, str, str, Any]]:
        d = rec.gps
        assert d is not None
        s2 = d.sigma_m ** 2
        cov = np.diag([s2, s2, rec.config.gps.vertical_factor ** 2 * s2]).ravel()
        for k in range(len(d.t_ns)):
            t = int(d.t_ns[k])
            status = T["sensor_msgs/msg/NavSatStatus"](status=0, service=1)
            yield t, "/gps/fix", "sensor_msgs/msg/NavSatFix", T["sensor_msgs/msg/NavSatFix"](
                header=m.header(t, "gps0"), status=status, latitude=float(d.latitude_deg[k]),
                longitude=float(d.longitude_deg[k]), altitude=float(d.altitude_m[k]), position_covariance=cov,
                position_covariance_type=2)  # COVARIANCE_TYPE_DIAGONAL_KNOWN

    def camera_msgs() -> Iterator[tuple[int, str, str, Any]]:
        for t, img in rec.iter_images():
            h, w = img.shape
            msg = T["sensor_msgs/msg/Image"](header=m.header(t, "cam0"), height=h, width=w, encoding="mono8",
                                             is_bigendian=0, step=w, data=img.ravel())
            yield t, "/cam0/image_raw", "sensor_msgs/msg/Image", msg
            yield t, "/cam0/camera_info", "sensor_msgs/msg/CameraInfo", _camera_info(m, rec, t)

    gens = {"imu": imu_msgs, "ins": ins_msgs, "truth": truth_msgs, "mocap": mocap_msgs, "scan": scan_msgs,
            "gps": gps_msgs, "cam0": camera_msgs}
    iters = [gens[s]() for s in streams]
    yield from heapq.merge(*iters, key=lambda x: x[0])


def _tf_static(rec: Recording, m: _Msgs) -> Any:
    T = m.T
    t0 = int(rec.config.start_time_ns)
    tfs = []
    for child, E in rec.extrinsics.items():
        q = Rotation.from_matrix(E[:3, :3]).as_quat()
        tfs.append(T["geometry_msgs/msg/TransformStamped"](
            header=m.header(t0, "base_link"), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=m.vec(E[:3, 3]), rotation=m.quat(q))))
    if rec.mocap is not None:  # where the y-up mocap world sits in the world
        E = rec.mocap.T_world_mocap
        tfs.append(T["geometry_msgs/msg/TransformStamped"](
            header=m.header(t0, "world"), child_frame_id="mocap",
            transform=T["geometry_msgs/msg/Transform"](translation=m.vec(E[:3, 3]),
                                                        rotation=m.quat(Rotation.from_matrix(E[:3, :3]).as_quat()))))
    return T["tf2_msgs/msg/TFMessage"](transforms=tfs)


def write_rosbag(rec: Recording, path: str | Path, version: Literal[1, 2] = 1, *, overwrite: bool = False) -> Path:
    """Write ``rec`` as a ROS 1 ``.bag`` file (``version=1``) or a ROS 2 sqlite3 bag folder (2)."""
    import tempfile

    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"{path}: exists (pass --overwrite to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    staged = tmpdir / path.name
    m = _Msgs(version == 1)
    try:
        writer: Any = Writer1(staged) if version == 1 else Writer2(staged, version=8)
        writer.open()
        try:
            conns: dict[str, Any] = {}

            def write(t: int, topic: str, msgtype: str, msg: Any) -> None:
                if topic not in conns:
                    extra = {"latching": 1} if (topic == "/tf_static" and version == 1) else {}
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=m.store, **extra)
                writer.write(conns[topic], t, m.serialize(msg, msgtype))

            write(int(rec.config.start_time_ns), "/tf_static", "tf2_msgs/msg/TFMessage", _tf_static(rec, m))
            for t, topic, msgtype, msg in _messages(rec, m):
                write(t, topic, msgtype, msg)
        finally:
            writer.close()
        if path.exists():
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
        staged.rename(path)
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmpdir)
    return path
