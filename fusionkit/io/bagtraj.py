"""Trajectories in ROS bags: write geometry_msgs/PoseStamped plus /tf, read any pose topic back.

Formats (the names of :data:`fusionkit.io.trajectory.TRAJECTORY_FORMATS`):

* ``bag``: a ROS 1 bag file (``.bag``), messages serialized for ROS 1 Noetic;
* ``ros2bag``: a ROS 2 bag folder (sqlite3 ``.db3`` plus ``metadata.yaml``);
* ``mcap``: a single ROS 2 ``.mcap`` file.

Written with rosbags.  A bag is first written under a temporary name beside the target and renamed
into place when complete, so a failure leaves no half-written bag.  Header stamps and bag times are
the poses' exact integer nanoseconds.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.errors import InputError
from fusionkit.io.trajectory import Trajectory, check_finite

__all__ = ["POSE_MSGTYPES", "read_bag_trajectory", "write_bag_trajectory"]

#: Message types a pose trajectory can be read from.
POSE_MSGTYPES: frozenset[str] = frozenset({
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
})


def _typestore(ros1: bool) -> Any:
    """A fresh rosbags typestore; ROS 1 Noetic's lacks tf2_msgs/TFMessage, so it is added (its
    definition is the one-field message of ROS 1's tf2_msgs)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if not ros1:
        return get_typestore(Stores.LATEST)
    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        msgdef = "geometry_msgs/TransformStamped[] transforms"
        store.register(get_types_from_msg(msgdef, "tf2_msgs/msg/TFMessage"))
    return store


def _check(traj: Trajectory, path: Path) -> None:
    if len(traj) and int(traj.t_ns.min()) < 0:
        raise InputError(f"{path}: pose times must be >= 0 for a bag (first negative at index "
                         f"{int(np.argmax(traj.t_ns < 0))}); nothing written")
    check_finite(traj, path)


def _write_messages(writer: Any, ros1: bool, traj: Trajectory, topic: str, frame_id: str,
                    child_frame_id: str) -> None:
    ts = _typestore(ros1)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    Point = T["geometry_msgs/msg/Point"]
    Quaternion = T["geometry_msgs/msg/Quaternion"]
    Vector3 = T["geometry_msgs/msg/Vector3"]
    Pose = T["geometry_msgs/msg/Pose"]
    PoseStamped = T["geometry_msgs/msg/PoseStamped"]
    Transform = T["geometry_msgs/msg/Transform"]
    TransformStamped = T["geometry_msgs/msg/TransformStamped"]
    TFMessage = T["tf2_msgs/msg/TFMessage"]
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    pose_type, tf_type = PoseStamped.__msgtype__, TFMessage.__msgtype__
    c_pose = writer.add_connection(topic, pose_type, typestore=ts)
    c_tf = writer.add_connection("/tf", tf_type, typestore=ts)
    for seq, (t_ns, p, q) in enumerate(zip(traj.t_ns, traj.p_m, traj.quat_xyzw, strict=True)):
        t = int(t_ns)
        stamp = Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)

        def header(stamp: Any = stamp, seq: int = seq) -> Any:
            return Header(seq=seq, stamp=stamp, frame_id=frame_id) if ros1 else Header(stamp=stamp,
                                                                                       frame_id=frame_id)

        x, y, z = (float(v) for v in p)
        qx, qy, qz, qw = (float(v) for v in q)
        quat = Quaternion(x=qx, y=qy, z=qz, w=qw)
        msg = PoseStamped(header=header(), pose=Pose(position=Point(x=x, y=y, z=z), orientation=quat))
        writer.write(c_pose, t, serialize(msg, pose_type))
        tf = TransformStamped(header=header(), child_frame_id=child_frame_id,
                              transform=Transform(translation=Vector3(x=x, y=y, z=z), rotation=quat))
        writer.write(c_tf, t, serialize(TFMessage(transforms=[tf]), tf_type))


def write_bag_trajectory(path: str | Path, traj: Trajectory, fmt: str = "bag", *, topic: str = "/pose",
                         frame_id: str = "world", child_frame_id: str = "base_link") -> None:
    """Write ``traj`` as a bag: ``topic`` (PoseStamped in ``frame_id``) and ``/tf`` (``frame_id`` ->
    ``child_frame_id``), one message of each per pose.  Replaces ``path`` if it exists."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    path = Path(path)
    if fmt not in ("bag", "ros2bag", "mcap"):
        raise InputError(f"{path}: {fmt!r} is not a bag format (expected bag, ros2bag or mcap)")
    _check(traj, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        if fmt == "bag":
            staged = tmpdir / path.name
            w1 = Writer1(staged)
            w1.open()
            try:
                _write_messages(w1, True, traj, topic, frame_id, child_frame_id)
            finally:
                w1.close()
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            bagdir = tmpdir / (path.stem if fmt == "mcap" else path.name)
            w2 = Writer2(bagdir, version=8, storage_plugin=plugin)
            w2.open()
            try:
                _write_messages(w2, False, traj, topic, frame_id, child_frame_id)
            finally:
                w2.close()
            if fmt == "mcap":
                files = sorted(bagdir.glob("*.mcap"))
                if len(files) != 1:
                    raise InputError(f"{path}: rosbags wrote {len(files)} mcap files, expected one")
                staged = files[0]
            else:
                staged = bagdir
        _replace(staged, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def _replace(staged: Path, path: Path) -> None:
    """Move ``staged`` (file or folder) over ``path``; an old folder is removed only after the move."""
    if path.is_dir() and not path.is_symlink():
        old = path.with_name(f".{path.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
        try:
            os.replace(staged, path)
        except BaseException:
            os.replace(old, path)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staged, path)


def _pose_of(msg: Any, msgtype: str) -> tuple[list[float], list[float]]:
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tr, rot = msg.transform.translation, msg.transform.rotation
    else:
        pose = msg.pose.pose if msgtype in ("geometry_msgs/msg/PoseWithCovarianceStamped",
                                            "nav_msgs/msg/Odometry") else msg.pose
        tr, rot = pose.position, pose.orientation
    return [tr.x, tr.y, tr.z], [rot.x, rot.y, rot.z, rot.w]


def read_bag_trajectory(path: str | Path, topic: str | None = None) -> Trajectory:
    """Read the poses on ``topic`` (header stamps), or ``/tf:parent.child`` for one transform on /tf.

    With ``topic=None`` the bag must hold exactly one pose topic of :data:`POSE_MSGTYPES`.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=_typestore(False))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for a bad bag
        raise InputError(f"{path}: cannot open as a ROS bag: {exc}") from None
    ts: list[int] = []
    ps: list[list[float]] = []
    qs: list[list[float]] = []
    with contextlib.closing(reader):
        tf_pair: tuple[str, str] | None = None
        if topic is not None and topic.startswith("/tf:"):
            parent, _, child = topic[4:].partition(".")
            tf_pair = (parent, child)
            topic = "/tf"
        if topic is None:
            cands = sorted({c.topic for c in reader.connections if c.msgtype in POSE_MSGTYPES})
            if len(cands) != 1:
                raise InputError(f"{path}: {len(cands)} pose topics ({', '.join(cands) or 'none'}); "
                                 "name the one to read")
            topic = cands[0]
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = ", ".join(sorted({c.topic for c in reader.connections}))
            raise InputError(f"{path}: no topic {topic!r} (topics: {have})")
        msgtype = conns[0].msgtype
        if tf_pair is None and msgtype not in POSE_MSGTYPES:
            raise InputError(f"{path}: topic {topic!r} carries {msgtype}, not a pose message")
        for conn, _, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            items = msg.transforms if tf_pair is not None else [msg]
            for m in items:
                if tf_pair is not None and (m.header.frame_id.lstrip("/"), m.child_frame_id.lstrip("/")) != (
                        tf_pair[0].lstrip("/"), tf_pair[1].lstrip("/")):
                    continue
                p, q = _pose_of(m, "geometry_msgs/msg/TransformStamped" if tf_pair else msgtype)
                ts.append(int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec))
                ps.append(p)
                qs.append(q)
    if not ts:
        which = f" for {tf_pair[0]} -> {tf_pair[1]}" if tf_pair else ""
        raise InputError(f"{path}: no poses on {topic!r}{which}")
    return Trajectory.from_arrays(ts, ps, qs)
