"""``fusionkit simulate`` end to end, and the ROS bags it writes read back by the rosbag reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.cli import main
from fusionkit.io.trajectory import read_tum
from fusionkit.sim import simulate
from fusionkit.sim.rosbag import write_rosbag

SMALL = ["--set", "camera.width=188", "--set", "camera.height=120"]


def test_simulate_writes_an_euroc_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "room"
    rc = main(["simulate", "--scenario", "room", "--pattern", "square_ccw", "--seconds", "1.5", "--seed", "3",
               "-o", str(out), *SMALL])
    assert rc == 0
    assert "cam0 30" in capsys.readouterr().out
    for f in ("mav0/cam0/data.csv", "mav0/cam0/sensor.yaml", "mav0/imu0/data.csv", "mav0/imu0/sensor.yaml",
              "mav0/state_groundtruth_estimate0/data.csv", "mav0/vicon0/data.csv", "mav0/scan0/data.csv",
              "truth.tum", "simulation.yaml"):
        assert (out / f).is_file(), f
    assert len(list((out / "mav0/cam0/data").glob("*.png"))) == 30
    assert not list(tmp_path.glob(".*partial"))  # the staging folder is gone
    again = simulate("room", "square_ccw", 1.5, 3)
    assert len(read_tum(out / "truth.tum")) == len(again.truth_t_ns)


@pytest.mark.parametrize(("argv", "match"), [
    (["--scenario", "moon"], "scenario: unknown value 'moon'"),
    (["--pattern", "cartwheel"], "pattern: unknown value 'cartwheel'"),
    (["--seconds", "-3"], "seconds: input should be greater than 0"),
    (["--set", "imu.rate_hz=-200"], "imu.rate_hz: input should be greater than 0, got -200"),
    (["--set", "imu.gyro_limit_rad_s=-8.5"], "imu.gyro_limit_rad_s: input should be greater than 0"),
    (["--set", "lidar.rate_hz=0"], "lidar.rate_hz: input should be greater than 0"),
    (["--set", "imu.rate"], "expected KEY=VALUE"),
    (["--format", "hdf5"], "unknown format 'hdf5'"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                          match: str) -> None:
    rc = main(["simulate", "-o", str(tmp_path / "x"), "--seconds", "1", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert match in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("version", [1, 2])
def test_bags_read_back_through_the_rosbag_reader(tmp_path: Path, version: int) -> None:
    from fusionkit.plugins.rosbag.config import RosbagConfig
    from fusionkit.plugins.rosbag.reader import RosbagReader

    rec = simulate("trail", "trail", seconds=1.5, seed=2, still_s=0.5,
                   **{"camera.width": 188, "camera.height": 120, "gps.dropout_rate_hz": 0.0, "gps.rate_hz": 10.0})
    path = write_rosbag(rec, tmp_path / ("sim.bag" if version == 1 else "sim"), version)  # type: ignore[arg-type]
    reader = RosbagReader(str(path), RosbagConfig())
    streams = reader.streams()
    assert streams["/imu0"].count == len(rec.imu.t_ns)
    assert streams["/cam0/image_raw"].count == len(rec.camera_t_ns)
    assert rec.gps is not None and streams["/gps/fix"].count == len(rec.gps.t_ns)
    imu = list(reader.iter_stream("/imu0"))
    assert [s.t_ns for s in imu] == rec.imu.t_ns.tolist()
    assert np.array_equal(np.array([s.accel_m_s2 for s in imu]), rec.imu.accel_m_s2)
    frames = list(reader.iter_stream("/cam0/image_raw"))
    assert np.array_equal(frames[7].image, rec.image(7))
    scans = list(reader.iter_stream("/scan"))
    assert rec.laser is not None
    assert np.allclose(scans[3].ranges_m, rec.laser.ranges_m[3], rtol=1e-6)  # float32 in the message
    fixes = list(reader.iter_stream("/gps/fix"))
    assert fixes[2].latitude_deg == rec.gps.latitude_deg[2]
    tree = {(p, c): T for p, c, T in reader.frames()}
    assert np.allclose(tree[("base_link", "cam0")], rec.extrinsics["cam0"], atol=1e-9)


def test_simulation_yaml_reproduces_the_recording(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", "-q", "-o", str(first), "--seconds", "1", "--pattern", "jumping", "--mode", "cart",
                 "--seed", "4", "--set", "camera.enabled=false", "--set", "imu.rate_hz=400"]) == 0
    assert main(["simulate", "-q", "-o", str(second), "--config", str(first / "simulation.yaml")]) == 0
    for f in ("mav0/imu0/data.csv", "mav0/scan0/data.csv", "truth.tum"):
        assert (first / f).read_text() == (second / f).read_text()
    assert len((second / "mav0/imu0/data.csv").read_text().splitlines()) == 1 + 401


def test_bad_settings_file_names_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("imu: {rate_hz: -1}\n")
    assert main(["simulate", "-o", str(tmp_path / "x"), "--config", str(bad)]) == 2
    assert f"{bad}: simulate: imu.rate_hz: input should be greater than 0" in capsys.readouterr().err


def test_recording_calibration_matches_what_the_euroc_reader_reads(tmp_path: Path) -> None:
    from fusionkit.plugins.euroc.config import EurocConfig
    from fusionkit.plugins.euroc.reader import EurocReader
    from fusionkit.sim import write_euroc

    rec = simulate("room", "static", 0.5, 0, **{"camera.width": 188, "camera.height": 120})
    cal = rec.calibration()
    read = EurocReader(str(write_euroc(rec, tmp_path / "r")), EurocConfig()).calibration()
    assert read.imus["imu0"].gyro_noise_density == cal.imus["imu0"].gyro_noise_density
    assert read.imus["imu0"].accel_random_walk == cal.imus["imu0"].accel_random_walk
    assert read.cameras["cam0"].fx == cal.cameras["cam0"].fx
