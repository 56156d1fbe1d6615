"""The ``carmen`` reader on the shared CARMEN logs and on small hand-written logs.

Expected counts and first/last values were computed independently with zcat + awk on the logs
(``zcat LOG | awk '$1=="FLASER"{...}'``), not with this reader.
"""

from __future__ import annotations

import gzip
import logging
from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.types import LaserScan, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.plugin import make_registry
from fusionkit.plugins.carmen.config import CarmenConfig
from fusionkit.plugins.carmen.reader import CarmenReader

# log -> (scans, beams, first range, first pose x y theta, first time s, last pose x y theta)
EXPECTED = {
    "intel": (910, 180, 1.09, (0.600266, -0.0320327, -0.354665), 32.9068, (-0.596494, -0.101202, 0.0119294)),
    "freiburg-079": (4791, 360, 1.65, (0.00123601, -0.00106807, 2.85e-05), 0.227623,
                     (0.0319692, -0.94701, -1.8314)),
    "csail": (406, 361, 81.91, (0.154, 0.068, 0.562729), None, (-0.53, -0.093, 0.874611)),
}


def _yaw(q: np.ndarray) -> float:
    return float(np.arctan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2)))


@pytest.fixture(scope="module")
def carmen_dir(shared_data) -> Path:  # type: ignore[no-untyped-def]
    return shared_data("carmen_2d_laser")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_shared_logs_counts_and_values(carmen_dir: Path, name: str) -> None:
    n, beams, r0, pose0, t0, pose_last = EXPECTED[name]
    path = carmen_dir / f"{name}-corrected.log.gz"
    assert CarmenReader.probe(str(path))
    reader = CarmenReader(str(path), CarmenConfig())
    streams = reader.streams()
    assert streams["laser"].count == n
    assert streams["scan_pose"].is_truth and streams["odom"].is_truth  # "corrected" logs: references
    assert not streams["laser"].is_truth
    scans = list(reader.iter_stream("laser"))
    poses = list(reader.iter_stream("scan_pose"))
    assert len(scans) == len(poses) == n
    assert all(isinstance(s, LaserScan) and len(s.ranges_m) == beams for s in scans)
    assert all(isinstance(p, PoseEstimate) for p in poses)
    t = np.array([s.t_ns for s in scans])
    assert np.all(np.diff(t) > 0), "scan times must increase strictly (file order kept)"
    first = scans[0]
    if r0 >= 80.0:  # a no-return reading becomes +inf
        assert np.isinf(first.ranges_m[0])
    else:
        assert first.ranges_m[0] == pytest.approx(r0)
    assert first.angle_min_rad == pytest.approx(-np.pi / 2)
    assert first.angle_min_rad + first.angle_increment_rad * (beams - 1) == pytest.approx(
        np.pi / 2 if beams % 2 else np.pi / 2 - np.pi / beams)
    for pose, want in ((poses[0], pose0), (poses[-1], pose_last)):
        assert pose.p_m[:2] == pytest.approx(want[:2], abs=1e-9)
        assert _yaw(pose.quat_xyzw) == pytest.approx(want[2], abs=1e-9)
        assert pose.p_m[2] == 0.0
    if t0 is not None:
        assert reader.timestamps == "log"
        assert scans[0].t_ns == round(t0 * 1e9)
    else:  # CSAIL: times written as 1.13486e+09, two distinct values: timed by index
        assert reader.timestamps == "index"
        assert np.allclose(np.diff(t), 0.2e9)
    odom_t = np.array([p.t_ns for p in reader.iter_stream("odom")])
    assert len(odom_t) == streams["odom"].count and np.all(np.diff(odom_t) > 0)


def test_intel_backward_times_are_nudged_not_reordered(carmen_dir: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        reader = CarmenReader(str(carmen_dir / "intel-corrected.log.gz"), CarmenConfig())
    assert reader.stats["scan_times_nudged"] == 4  # the four backward steps found with awk
    assert "step backwards" in caplog.text


LINES = [
    "# CARMEN Logfile",
    "PARAM robot_frontlaser_offset 0.25 nohost 0",
    "FLASER 5 1.0 2.0 3.0 4.0 81.9 0.5 0.25 0.1 0.5 0.25 0.1 10.0 host 10.0",
    "ODOM 0.5 0.25 0.1 0 0 0 10.05 host 10.05",
    "ODOM 0 0 0 0 0 0 0 host 0",
    "FLASER 5 1.5 2.5 3.5 4.5 5.5 0.6 0.3 0.2 0.6 0.3 0.2 10.2 host 10.2",
    "FLASER 5 1.5 2.5 nan",
    "NEFF 30",
]


def _write(path: Path, lines: list[str], gz: bool) -> Path:
    text = "\n".join(lines) + "\n"
    if gz:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


@pytest.mark.parametrize("gz", [False, True])
def test_small_log_plain_and_gzip(tmp_path: Path, gz: bool, caplog: pytest.LogCaptureFixture) -> None:
    path = _write(tmp_path / ("run.log.gz" if gz else "run.log"), LINES, gz)
    assert CarmenReader.probe(str(path))
    with caplog.at_level(logging.WARNING):
        reader = CarmenReader(str(path), CarmenConfig())
    assert f"{path}:7: malformed" in caplog.text  # the cut-short FLASER, named by line
    assert reader.stats["malformed_lines"] == 1
    streams = reader.streams()
    assert not streams["scan_pose"].is_truth  # the file name does not say "corrected": odometry
    scans = list(reader.iter_stream("laser"))
    assert [s.t_ns for s in scans] == [10_000_000_000, 10_200_000_000]
    assert np.isinf(scans[0].ranges_m[4]) and scans[0].ranges_m[3] == 4.0
    assert scans[0].angle_increment_rad == pytest.approx(np.pi / 4)  # 5 beams over 180 deg, ends inclusive
    odom = list(reader.iter_stream("odom"))
    assert len(odom) == 1 and reader.stats["odom_dropped"] == 1  # the zero-time ODOM line
    (parent, child, T), = reader.frames()
    assert (parent, child) == ("base_link", "laser") and T[0, 3] == 0.25


def test_robotlaser1_line(tmp_path: Path) -> None:
    # type start fov res maxrange acc remission n r.. m e.. laser_xyt robot_xyt tv rv fwd side turn t host t
    line = ("ROBOTLASER1 0 -1.0 2.0 0.5 30.0 0.01 0 5 1 2 3 40 5 2 0.1 0.2 "
            "1.0877582562 2.0479425539 0.5 1.0 2.0 0.5 0 0 0 0 0 3.5 host 3.5")
    path = _write(tmp_path / "robot.log", [line], gz=False)
    reader = CarmenReader(str(path), CarmenConfig())
    assert reader.laser_message == "ROBOTLASER1"
    scan, = reader.iter_stream("laser")
    assert isinstance(scan, LaserScan)
    assert (scan.angle_min_rad, scan.angle_increment_rad, scan.range_max_m) == (-1.0, 0.5, 30.0)
    assert np.isinf(scan.ranges_m[3])  # 40 m is beyond the line's 30 m maximum
    pose, = reader.iter_stream("scan_pose")
    assert pose.p_m[:2] == pytest.approx([1.0, 2.0])
    (_, _, T), = reader.frames()
    # the laser sits 0.1 m ahead of the robot along its heading (0.5 rad)
    assert T[0, 3] == pytest.approx(0.1, abs=1e-9) and T[1, 3] == pytest.approx(0.0, abs=1e-9)


def test_bad_inputs_raise_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.log: no such file"):
        CarmenReader(str(tmp_path / "nope.log"), CarmenConfig())
    odom_only = _write(tmp_path / "odom.log", ["ODOM 0 0 0 0 0 0 1 h 1"], gz=False)
    with pytest.raises(InputError, match=r"odom\.log: no FLASER or ROBOTLASER1 line"):
        CarmenReader(str(odom_only), CarmenConfig())
    only_flaser = _write(tmp_path / "f.log", LINES[:3], gz=False)
    with pytest.raises(InputError, match="laser_message is 'ROBOTLASER1' but the log has no ROBOTLASER1"):
        CarmenReader(str(only_flaser), CarmenConfig(laser_message="ROBOTLASER1"))
    truncated = tmp_path / "cut.log.gz"
    truncated.write_bytes(gzip.compress(("\n".join(LINES) + "\n").encode())[:40])
    with pytest.raises(InputError, match=r"cut\.log\.gz: cannot read"):
        CarmenReader(str(truncated), CarmenConfig())
    other = tmp_path / "data.csv"
    other.write_text("t,x,y\n0,1,2\n")
    assert not CarmenReader.probe(str(other))
    assert not CarmenReader.probe(str(tmp_path))


def test_registered_through_the_plugin_manager(tmp_path: Path) -> None:
    reg = make_registry()
    assert reg.reader("carmen").cls is CarmenReader
    path = _write(tmp_path / "run.log", LINES, gz=False)
    hits = [name for name, info in reg.readers.items() if info.cls.probe(str(path))]
    assert hits == ["carmen"]
