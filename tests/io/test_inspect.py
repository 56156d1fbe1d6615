"""``fusionkit inspect`` on every recording in ../shared/data that a reader of this area reads."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from fusionkit.cli import main


def _inspect(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, Any]:
    assert main(["inspect", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)  # type: ignore[no-any-return]


def _bag_counts(path: Path) -> Counter[str]:
    with AnyReader([path]) as r:
        return Counter(c.topic for c, _, _ in r.messages())


def test_inspect_euroc(shared_data, capsys) -> None:  # type: ignore[no-untyped-def]
    root = shared_data("euroc_v101_micro")
    info = _inspect(capsys, str(root), "-p", "truth_file=groundtruth_openvins/V1_01_easy.csv")
    assert info["reader"] == "euroc"
    s = info["streams"]
    imu_t = [int(ln.split(",")[0]) for ln in (root / "mav0/imu0/data.csv").read_text().splitlines()[1:] if ln]
    assert s["imu0"]["count"] == len(imu_t) == 29120
    assert (s["imu0"]["t0_ns"], s["imu0"]["t1_ns"]) == (imu_t[0], imu_t[-1])
    assert s["imu0"]["max_gap_s"] == pytest.approx(max(np.diff(imu_t)) / 1e9)
    assert s["imu0"]["rate_hz"] == pytest.approx(200.0, rel=0.01)
    assert s["cam0"]["count"] == 20 and s["cam0"]["image_size"] == [752, 480]
    assert s["truth"]["truth"] and s["truth"]["count"] == 2895
    assert info["calibration"]["cameras"]["cam0"]["model"] == "pinhole+radtan"
    assert info["calibration"]["imus"]["imu0"]["gyro_noise_density"] == 1.6968e-04


def test_inspect_ros1_bags(shared_data, capsys) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("robot_localization_bags") / "test1.bag"  # (ROS_example.bag: tests/plugins/rosbag)
    info = _inspect(capsys, str(bag))
    assert info["reader"] == "rosbag"
    counts = _bag_counts(bag)
    s = info["streams"]
    assert {k: v["count"] for k, v in s.items() if not k.endswith(".twist")} == dict(counts)
    assert s["/husky_velocity_controller/odom.twist"]["count"] == counts["/husky_velocity_controller/odom"]
    # SOURCE.md's figures
    assert (s["/imu/data"]["type"], s["/fix"]["type"], s["/husky_velocity_controller/odom"]["type"]) == (
        "imu", "gps", "pose")
    assert s["/imu/data"]["rate_hz"] == pytest.approx(30, rel=0.05)
    assert s["/fix"]["frame_id"] == "gps"


def test_inspect_ros2_sqlite3_and_mcap(shared_data, capsys) -> None:  # type: ignore[no-untyped-def]
    d = shared_data("evo_test_data")
    info = _inspect(capsys, str(d / "tf_example"))
    assert info["streams"] == {} and len(info["extrinsics"]) >= 1  # only /tf and /tf_static
    assert info["other_topics"] == {"/tf": {"type": "tf2_msgs/msg/TFMessage", "count": 517},
                                    "/tf_static": {"type": "tf2_msgs/msg/TFMessage", "count": 1}}  # SOURCE.md
    with AnyReader([d / "tf_example"]) as r:
        tf = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages() if c.topic == "/tf"]
    pair = Counter((t.header.frame_id, t.child_frame_id) for m in tf for t in m.transforms).most_common(1)[0]
    (parent, child), n = pair
    info = _inspect(capsys, str(d / "tf_example"), "-p", f"tf_poses={{mocap: {{parent: {parent}, child: {child}}}}}")
    assert info["streams"]["mocap"]["count"] == n
    counts = _bag_counts(d / "nav2_turtlebot.mcap")
    info = _inspect(capsys, str(d / "nav2_turtlebot.mcap"))
    assert {k: v["count"] for k, v in info["streams"].items()} == {
        "/amcl_pose": counts["/amcl_pose"], "/odom": counts["/odom"], "/odom.twist": counts["/odom"]}
    assert counts["/odom"] == 2639 and counts["/amcl_pose"] == 135


def test_inspect_kitti_and_csv(shared_data, capsys) -> None:  # type: ignore[no-untyped-def]
    root = shared_data("kitti06_mono_51frames")
    info = _inspect(capsys, str(root), "-p", "times_file=kitti06_full_groundtruth/times.txt")
    assert info["reader"] == "kitti"
    assert info["streams"]["cam0"]["count"] == len(list((root / "image_l").glob("*.png"))) == 51
    assert info["streams"]["cam0"]["image_size"] == [1226, 370]
    assert info["streams"]["truth"]["count"] == 51
    times = [float(v) for v in (root / "kitti06_full_groundtruth/times.txt").read_text().split()[:51]]
    assert info["streams"]["cam0"]["span_s"] == pytest.approx(times[-1] - times[0], abs=1e-6)
    f = shared_data("oxford_step_counter") / "validation" / "user1_bag_1506423095164.csv"
    info = _inspect(capsys, str(f), "-r", "csv_imu", "-p", "columns={t: 0, accel_x: 1, accel_y: 2, accel_z: 3}",
                    "-p", "steps={steps_truth: {column: 5}}")
    raw = np.loadtxt(f, delimiter=",")
    assert info["streams"]["imu"]["count"] == len(raw) == 20605
    assert info["streams"]["steps_truth"]["count"] == int(raw[-1, 5]) == 346


def test_inspect_table_and_errors(shared_data, capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    assert main(["inspect", str(shared_data("robot_localization_bags") / "test2.bag")]) == 0
    out = capsys.readouterr().out
    assert "/imu/data" in out and "3061" in out and "/jackal_velocity_controller/odom.twist" in out
    assert main(["inspect", str(tmp_path / "nope.bag")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.bag: no such file or folder" in err
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    assert main(["inspect", str(bad)]) == 2
    assert "bad.bag: cannot open as a ROS bag" in capsys.readouterr().err
    assert main(["inspect", str(tmp_path), "-p", "oops"]) == 2
    assert "--param 'oops': expected KEY=VALUE" in capsys.readouterr().err


def _carmen_lines(path: Path) -> tuple[int, int, int, list[float]]:
    """Scan count, ODOM count (all, and those with a positive, increasing time: the reader documents that
    it drops the rest), and the scans' ipc timestamps, read from the raw log, not through the reader."""
    import gzip

    n_scan = n_odom = n_odom_kept = 0
    last = -1.0
    scan_t: list[float] = []
    with gzip.open(path, "rt") as f:
        for line in f:
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "FLASER":
                n_scan += 1
                scan_t.append(float(tok[int(tok[1]) + 8]))
            elif tok[0] == "ODOM":
                n_odom += 1
                t = float(tok[-3])
                if t > 0 and t > last:
                    n_odom_kept, last = n_odom_kept + 1, t
    return n_scan, n_odom, n_odom_kept, scan_t


@pytest.mark.parametrize("name", ["intel", "freiburg-079", "csail"])
def test_inspect_carmen_logs(shared_data, capsys, name: str) -> None:  # type: ignore[no-untyped-def]
    path = shared_data("carmen_2d_laser") / f"{name}-corrected.log.gz"
    info = _inspect(capsys, str(path))
    assert info["reader"] == "carmen"
    s = info["streams"]
    n_scan, n_odom, n_odom_kept, scan_t = _carmen_lines(path)
    assert (s["laser"]["type"], s["scan_pose"]["type"], s["odom"]["type"]) == ("laser", "pose", "pose")
    assert s["laser"]["count"] == s["scan_pose"]["count"] == n_scan
    timed_by_log = len(set(scan_t)) > 2  # CSAIL's times are written too coarsely: timed by index, none dropped
    assert s["odom"]["count"] == (n_odom_kept if timed_by_log else n_odom)
    assert s["scan_pose"]["truth"] and s["odom"]["truth"] and not s["laser"]["truth"]
    if timed_by_log:
        assert s["laser"]["t0_ns"] == round(scan_t[0] * 1e9)
        # a few Intel scans step backwards and are nudged 1 us after the one before
        assert s["laser"]["t1_ns"] == pytest.approx(max(scan_t) * 1e9, abs=1e4)
