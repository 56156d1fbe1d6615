"""Characterization (Tables 6/7) and gyro saturation on constructed data with known answers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.cli import main
from fusionkit.eval import characterize
from fusionkit.eval.characterize import saturation_lines
from fusionkit.eval.sources import ImuData
from fusionkit.io.trajectory import Trajectory, write_tum
from fusionkit.sim.motion import Motion


def _still_then_circle(rng: np.random.Generator, jitter_m: float = 0.001) -> Trajectory:
    """5 s standing, then 20 s around a 2 m circle at 1 m/s; 100 Hz mocap with ``jitter_m`` noise."""
    t = np.arange(0, 2501) / 100.0
    w = 0.5  # rad/s = 1 m/s / 2 m
    ang = np.where(t < 5.0, 0.0, w * (t - 5.0))
    p = np.stack([2.0 * np.cos(ang), 2.0 * np.sin(ang), np.full_like(t, 1.6)], axis=1)
    yaw = ang + np.pi / 2
    p = p + rng.normal(0, jitter_m, p.shape)
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    return Trajectory(np.round(t * 1e9).astype(np.int64), p, q)


def test_distance_speed_angles_and_static_period_of_a_known_walk() -> None:
    truth = _still_then_circle(np.random.default_rng(0))
    ch = characterize(truth, cutoff_hz=2.0)
    assert ch.duration_s == pytest.approx(25.0)
    assert ch.distance_m == pytest.approx(20.0, rel=0.02)
    assert ch.angular_distance_rad == pytest.approx(10.0, rel=0.03)  # 0.5 rad/s for 20 s
    assert ch.max_speed_m_s == pytest.approx(1.0, rel=0.1)
    assert ch.mean_speed_m_s == pytest.approx(20.0 / 25.0, rel=0.05)
    assert ch.max_rate_rad_s == pytest.approx(0.5, rel=0.15)
    # mocap jitter (1 mm at 100 Hz) inflates the unfiltered maximum; the filter removes it
    assert ch.raw_max_speed_m_s > 1.2
    assert len(ch.static_periods) == 1
    start, length = ch.static_periods[0]
    # the walk starts abruptly; the 2 Hz filter spreads that step over about a quarter second each way
    assert start == pytest.approx(0.0) and length == pytest.approx(5.0, abs=0.4)
    assert ch.saturation is None and "no IMU" in ch.notes[0]


def _fast_head_turns(clip_rad_s: float | None) -> tuple[Trajectory, ImuData]:
    """Head yaw oscillating at 1.6 Hz with 1.2 rad amplitude: rate peaks at 12.06 rad/s."""
    tk = np.arange(0.0, 10.0 + 1e-9, 0.01)
    yaw = 1.2 * np.sin(2 * np.pi * 1.6 * tk) * np.clip(tk - 2.0, 0.0, 1.0)
    m = Motion.from_knots(tk, np.zeros((len(tk), 3)), Rotation.from_euler("z", yaw[:, None]))
    t_truth = np.arange(0, 1001) / 100.0
    truth = Trajectory(np.round(t_truth * 1e9).astype(np.int64), m.position(t_truth), m.rotation(t_truth).as_quat())
    t_imu = np.arange(0, 4001) / 400.0
    gyro = m.gyro(t_imu) + np.random.default_rng(1).normal(0, 0.002, (len(t_imu), 3))
    if clip_rad_s is not None:
        gyro = np.clip(gyro, -clip_rad_s, clip_rad_s)
    imu = ImuData(np.round(t_imu * 1e9).astype(np.int64), gyro, np.tile([0.0, 0.0, 9.81], (len(t_imu), 1)))
    return truth, imu


def test_gyro_saturation_found_at_the_clip_level() -> None:
    truth, imu = _fast_head_turns(8.5)
    ch = characterize(truth, imu, cutoff_hz=10.0)
    assert ch.saturation is not None
    z = ch.saturation[2]
    assert z.saturated
    assert z.max_measured_rad_s == pytest.approx(8.5)
    assert z.truth_at_pinned_rad_s > 11.0  # the truth turned at up to 12 rad/s meanwhile
    assert z.pinned_samples > 50 and len(z.episodes) >= 20  # two per oscillation, ~8 s of turning
    assert not ch.saturation[0].saturated and not ch.saturation[1].saturated
    line = saturation_lines(ch, rating_rad_s=5.2)[0]
    assert "gyro z saturates at 8.500 rad/s" in line and "above the rating" in line


def test_no_saturation_when_the_gyro_is_not_clipped() -> None:
    truth, imu = _fast_head_turns(None)
    ch = characterize(truth, imu, cutoff_hz=10.0)
    assert ch.saturation is not None
    assert not any(s.saturated for s in ch.saturation)
    assert ch.saturation[2].max_measured_rad_s == pytest.approx(12.06, abs=0.1)
    assert saturation_lines(ch)[0].startswith("gyro: no saturation found")


def test_cli_characterize_on_a_recording_and_a_trajectory_file(tmp_path: Any, capsys: Any) -> None:
    assert main(["characterize", "synthetic:walk?seconds=8", "-o", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "distance travelled" in out and "gyro: no saturation found" in out

    data = json.loads((tmp_path / "c" / "characterize.json").read_text())
    assert data["static_periods"][0][0] == 0.0 and data["static_periods"][0][1] > 2.5  # 3 s standing
    assert (tmp_path / "c" / "characterize_gyro.png").stat().st_size > 1000
    truth = _still_then_circle(np.random.default_rng(2))
    write_tum(tmp_path / "walk.tum", truth)
    assert main(["characterize", str(tmp_path / "walk.tum"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["distance_m"] == pytest.approx(20.0, rel=0.02)


def test_characterize_a_real_euroc_flight(shared_data: Any, capsys: Any) -> None:
    """EuRoC V1_01 (Vicon truth, ADIS16448 IMU): SOURCE.md says about 58 m in 145 s of flight."""
    d = shared_data("euroc_v101_micro")
    assert main(["characterize", str(d), "--param", "truth_file=groundtruth_openvins/V1_01_easy_original.txt",
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["distance_m"] == pytest.approx(58.0, rel=0.03)
    assert data["duration_s"] == pytest.approx(1403715417.857 - 1403715274.302, abs=0.05)
    assert data["static_periods"][0][0] == 0.0  # the MAV sits still before take-off
    assert not any(axis["saturated"] for axis in data["gyro"])  # the ADIS16448 reads to 17 rad/s
    assert data["max_rate_rad_s"] < data["raw_max_rate_rad_s"] < 2.0


def test_characterize_a_euroc_csv_truth_file(shared_data: Any, capsys: Any) -> None:
    """A text trajectory file is read as truth even where a recording reader would also probe it."""
    from fusionkit.io.trajectory import read_trajectory

    f = shared_data("evo_test_data") / "V102_groundtruth.csv"
    assert main(["characterize", str(f), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    t = read_trajectory(f)
    assert data["duration_s"] == pytest.approx((t.t_ns[-1] - t.t_ns[0]) / 1e9, abs=0.01)
    steps = np.linalg.norm(np.diff(t.p_m, axis=0), axis=1).sum()
    assert 0.97 * steps < data["distance_m"] <= steps  # low-passed path: a little shorter than the raw one


IMU_YAML = """sensor_type: imu
comment: constructed for a test, IMU mounted with its y axis along the body z axis
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0,
         0.0, 0.0, -1.0, 0.0,
         0.0, 1.0, 0.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 400
gyroscope_noise_density: 1.0e-4
gyroscope_random_walk: 1.0e-5
accelerometer_noise_density: 2.0e-3
accelerometer_random_walk: 3.0e-3
"""


def test_cli_finds_saturation_in_a_euroc_folder_with_a_rotated_imu(tmp_path: Path, capsys: Any) -> None:
    """A EuRoC-format recording (read by the euroc reader) whose gyro clips at 8.5 rad/s; the IMU is
    mounted rotated (T_BS), so the body's yaw rate shows on the IMU's y axis."""
    from fusionkit.io.trajectory import write_euroc_csv

    truth, imu = _fast_head_turns(None)
    R_body_imu = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    gyro_imu = np.clip(imu.gyro_rad_s @ R_body_imu, -8.5, 8.5)  # R_imu_body w_body, row-wise
    mav0 = tmp_path / "rec" / "mav0"
    (mav0 / "imu0").mkdir(parents=True)
    (mav0 / "imu0" / "sensor.yaml").write_text(IMU_YAML)
    rows = [f"{int(t)},{float(g[0])!r},{float(g[1])!r},{float(g[2])!r},0.0,0.0,9.81"
            for t, g in zip(imu.t_ns, gyro_imu, strict=True)]
    (mav0 / "imu0" / "data.csv").write_text("#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n" + "\n".join(rows) + "\n")
    (mav0 / "state_groundtruth_estimate0").mkdir()
    write_euroc_csv(mav0 / "state_groundtruth_estimate0" / "data.csv", truth)
    assert main(["characterize", str(tmp_path / "rec"), "--cutoff", "10", "--gyro-rating", "5.2",
                 "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "gyro y saturates at 8.500 rad/s (rated 5.2 rad/s: above the rating)" in out
    assert "gyro x saturates" not in out and "gyro z saturates" not in out
    data = json.loads((tmp_path / "out" / "characterize.json").read_text())
    y = data["gyro"][1]
    assert y["saturated"] and y["truth_at_pinned_rad_s"] > 11.0
    assert (tmp_path / "out" / "characterize_gyro.png").is_file()
