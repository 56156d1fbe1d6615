"""Readers behind the pipeline runner: stream mapping, truth gating, truth.tum, one-line CLI errors."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from fusionkit.cli import main
from fusionkit.core.config import parse_pipeline
from fusionkit.errors import GraphError
from fusionkit.io.trajectory import Trajectory, read_euroc_csv, read_tum, write_trajectory
from fusionkit.plugins.rosbag.config import RosbagConfig
from fusionkit.plugins.rosbag.reader import RosbagReader
from fusionkit.runner import run_pipeline


def _pipeline(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "pipe.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def test_euroc_through_the_runner(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root = shared_data("euroc_v101_micro")
    pipe = _pipeline(tmp_path, """\
        name: euroc_streams
        input:
          reader: auto
          params: {truth_file: groundtruth_openvins/V1_01_easy.csv}
          streams:
            imu: {type: imu, source: imu0}
            cam: {type: camera, source: cam0}
          frames: [cam0, imu0, cam1]
        """)
    res = run_pipeline(pipe, str(root), tmp_path / "out")
    assert res.summary["input"]["reader"] == "euroc"
    st = res.summary["streams"]
    assert (st["imu"]["delivered"], st["cam"]["delivered"]) == (29120, 20)
    truth = read_tum(tmp_path / "out" / "truth.tum")
    ref = read_euroc_csv(root / "groundtruth_openvins" / "V1_01_easy.csv")
    np.testing.assert_array_equal(truth.t_ns, ref.t_ns)
    np.testing.assert_allclose(truth.p_m, ref.p_m, atol=1e-12)


def test_truth_stream_is_gated(shared_data, fk_registry) -> None:  # type: ignore[no-untyped-def]
    cfg = parse_pipeline({"input": {"params": {"truth_file": "groundtruth_openvins/V1_01_easy.csv"},
                                    "streams": {"gt": {"type": "pose", "source": "truth"}}}})
    with pytest.raises(GraphError, match="stream 'truth' is ground truth"):
        run_pipeline(cfg, str(shared_data("euroc_v101_micro")), None, registry=fk_registry)


def test_rosbag_mapping_and_cli_errors(shared_data, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bag = shared_data("robot_localization_bags") / "test2.bag"
    pipe = _pipeline(tmp_path, """\
        name: jackal
        input:
          reader: rosbag
          params:
            topics: {imu: /imu/data, wheels: /jackal_velocity_controller/odom}
          streams:
            imu: {type: imu}
            wheel_twist: {type: twist, source: wheels.twist}
        """)
    res = run_pipeline(pipe, str(bag), None)
    assert res.summary["streams"]["imu"]["delivered"] == 3061
    assert res.summary["streams"]["wheel_twist"]["delivered"] == 3060
    bad = _pipeline(tmp_path, """\
        input:
          reader: rosbag
          params: {topics: {imu: /imu/raw}}
          streams: {imu: {type: imu}}
        """)
    assert main(["run", str(bad), "-i", str(bag), "-o", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no topic '/imu/raw' in the bag" in err


def test_written_bags_are_read_by_the_rosbag_reader(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    traj = Trajectory.from_arrays(10**9 + np.arange(20) * 10**8, rng.normal(size=(20, 3)), q)
    for fmt, name in (("bag", "t.bag"), ("ros2bag", "t_ros2"), ("mcap", "t.mcap")):
        write_trajectory(tmp_path / name, traj, fmt, topic="/est", frame_id="map", child_frame_id="helmet")
        r = RosbagReader(str(tmp_path / name),
                         RosbagConfig(tf_poses={"tf": {"parent": "map", "child": "helmet"}}))  # type: ignore[dict-item]
        assert r.streams()["/est"].count == 20
        poses = list(r.iter_stream("/est"))
        tf = list(r.iter_stream("tf"))
        assert [p.t_ns for p in poses] == [p.t_ns for p in tf] == traj.t_ns.tolist()
        np.testing.assert_array_equal(np.array([p.p_m for p in tf]), traj.p_m)
        assert poses[0].frame_id == "map"
