"""hector_lidar on a ROS 2 bag with sensor_msgs/LaserScan: the scans of a CARMEN log prefix written into a
bag with rosbags, then configs/lidar_hector.yaml's node run on it with the ``rosbag`` reader."""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fusionkit.runner import run_pipeline


def _ate_2d(E: np.ndarray, R: np.ndarray) -> float:
    me, mr = E.mean(0), R.mean(0)
    U, _, Vt = np.linalg.svd((E - me).T @ (R - mr))
    Rot = Vt.T @ np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return float(np.sqrt(np.mean(np.sum(((E - me) @ Rot.T + mr - R) ** 2, axis=1))))


def test_laserscan_bag_through_the_lidar_hector_pipeline(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from fusionkit.plugins.carmen.config import CarmenConfig
    from fusionkit.plugins.carmen.reader import CarmenReader

    src = shared_data("carmen_2d_laser") / "freiburg-079-corrected.log.gz"
    with gzip.open(src, "rt") as f:
        head = [next(f) for _ in range(300)]  # the first ~55 scans (5 m)
    log = tmp_path / "fr079-prefix-corrected.log"
    log.write_text("".join(head))
    reader = CarmenReader(str(log), CarmenConfig())
    scans = list(reader.iter_stream("laser"))
    poses = list(reader.iter_stream("scan_pose"))

    ts = get_typestore(Stores.LATEST)
    T = ts.types

    def header(t_ns: int, frame_id: str) -> Any:
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9,
                                                                              nanosec=t_ns % 10**9),
                                        frame_id=frame_id)

    bag = tmp_path / "fr079_scans"
    with Writer(bag, version=8) as w:
        c_scan = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        c_truth = w.add_connection("/truth", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for s, p in zip(scans, poses, strict=True):
            r = np.asarray(s.ranges_m, dtype=np.float32)
            msg = T["sensor_msgs/msg/LaserScan"](
                header=header(s.t_ns, "laser"), angle_min=s.angle_min_rad,
                angle_max=s.angle_min_rad + s.angle_increment_rad * (len(r) - 1),
                angle_increment=s.angle_increment_rad, time_increment=0.0, scan_time=0.0,
                range_min=s.range_min_m, range_max=min(s.range_max_m, 80.0), ranges=r,
                intensities=np.zeros(0, np.float32))
            w.write(c_scan, s.t_ns, ts.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
            q = p.quat_xyzw
            pose = T["geometry_msgs/msg/PoseStamped"](
                header=header(s.t_ns, "map"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p.p_m[0], y=p.p_m[1], z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
            w.write(c_truth, s.t_ns, ts.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))

    root = Path(__file__).resolve().parents[3]
    cfg = yaml.safe_load((root / "configs" / "lidar_hector.yaml").read_text())
    cfg["input"] = {"reader": "rosbag",
                    "params": {"topics": {"laser": "/scan", "truth_pose": "/truth"}, "truth": ["truth_pose"]},
                    "streams": {"laser": {"type": "laser", "source": "laser"}}}
    cfg_path = tmp_path / "lidar_hector_bag.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    result = run_pipeline(cfg_path, str(bag), out, keep_poses=True)
    assert result.summary["status"] == "ok"
    for name in ("trajectory.tum", "trajectory_optimized.tum", "truth.tum", "map.pgm", "map.yaml",
                 "map_grid.npz", "map_session.json"):
        assert (out / name).is_file(), name
    est = np.loadtxt(out / "trajectory.tum")
    truth = np.loadtxt(out / "truth.tum")
    assert len(est) == len(scans) and np.array_equal(est[:, 0], truth[:, 0])
    # no laser extrinsic in the bag (no /tf_static): the 4 cm mount offset is not applied, still well within
    assert _ate_2d(est[:, 1:3], truth[:, 1:3]) < 0.15
    assert _ate_2d(np.loadtxt(out / "trajectory_optimized.tum")[:, 1:3], truth[:, 1:3]) < 0.15
