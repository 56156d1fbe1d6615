"""What the simulator gives other code: images ORB likes, determinism, EuRoC files the reader reads back."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionkit.errors import ConfigError, InputError
from fusionkit.io.trajectory import read_tum
from fusionkit.sim import simulate, write_euroc

SMALL = {"camera.width": 188, "camera.height": 120, "lidar.enabled": False}


def test_room_frame_has_500_well_spread_orb_features() -> None:
    rec = simulate("room", "circle_in", seconds=8.0, seed=4, **{"lidar.enabled": False})
    img = rec.image(120)  # 6 s in: walking, with motion blur and noise
    assert img.shape == (480, 752)
    kps = cv2.ORB_create(nfeatures=2000).detect(img, None)
    assert len(kps) >= 500
    xy = np.array([k.pt for k in kps])
    cells, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=(4, 4), range=((0, 752), (0, 480)))
    assert (cells >= 10).sum() >= 13  # spread over the frame, not bunched in one corner


def test_same_seed_same_recording_other_seed_other_recording() -> None:
    a = simulate("room", "erratic", seconds=2.0, seed=5, **SMALL)
    b = simulate("room", "erratic", seconds=2.0, seed=5, **SMALL)
    c = simulate("room", "erratic", seconds=2.0, seed=6, **SMALL)
    assert np.array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)
    assert np.array_equal(a.image(3), b.image(3))
    assert not np.array_equal(a.imu.accel_m_s2, c.imu.accel_m_s2)
    assert not np.array_equal(a.image(3), c.image(3))


def test_euroc_folder_reads_back_through_the_euroc_reader(tmp_path: Path) -> None:
    from fusionkit.plugins.euroc.config import EurocConfig
    from fusionkit.plugins.euroc.reader import EurocReader

    rec = simulate("room", "square_cw", seconds=1.5, seed=2, still_s=0.5, **SMALL)
    out = write_euroc(rec, tmp_path / "rec")
    reader = EurocReader(str(out), EurocConfig())
    streams = reader.streams()
    assert streams["imu0"].count == len(rec.imu.t_ns)
    assert streams["cam0"].count == len(rec.camera_t_ns)
    imu = list(reader.iter_stream("imu0"))
    assert [s.t_ns for s in imu] == rec.imu.t_ns.tolist()
    assert np.array_equal(np.array([s.gyro_rad_s for s in imu]), rec.imu.gyro_rad_s)  # 17 digits: exact
    frames = list(reader.iter_stream("cam0"))
    assert np.array_equal(frames[5].image, rec.image(5))
    truth = list(reader.iter_stream("truth"))
    t_ns, p, q, _ = rec.truth()
    assert np.allclose([x.p_m for x in truth], p, atol=1e-12)
    dots = np.abs(np.sum(np.array([x.quat_xyzw for x in truth]) * q, axis=1))
    assert np.allclose(dots, 1.0, atol=1e-12)
    cam = reader.calibration().cameras["cam0"]
    assert (cam.fx, cam.cy, cam.distortion) == (rec.camera.fx, rec.camera.cy, rec.camera.distortion)
    assert cam.T_body_cam is not None and np.allclose(cam.T_body_cam, rec.extrinsics["cam0"])
    tum = read_tum(out / "truth.tum")
    assert tum.t_ns.tolist() == t_ns.tolist()
    header = (out / "mav0" / "imu0" / "data.csv").read_text().splitlines()[0]
    assert header == ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                      "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")


def test_writer_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    rec = simulate("room", "static", seconds=0.5, seed=0, **{**SMALL, "camera.enabled": False})
    with pytest.raises(InputError, match="not empty"):
        write_euroc(rec, tmp_path / "x")
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"scenario": "moon"}, r"scenario: unknown value 'moon'; expected 'room' or 'trail'"),
    ({"pattern": "cartwheel"}, r"pattern: unknown value 'cartwheel'"),
    ({"imu.rate_hz": -200.0}, r"imu\.rate_hz: input should be greater than 0, got -200"),
    ({"camera.rate_hz": 0.0}, r"camera\.rate_hz: input should be greater than 0"),
    ({"imu.gyro_limit_rad_s": -1.0}, r"imu\.gyro_limit_rad_s: input should be greater than 0"),
    ({"imu.gyro_nosie_density": 1.0}, r"imu\.gyro_nosie_density: unknown setting"),
    ({"pattern": "trail"}, r"pattern 'trail' .* needs scenario 'trail'"),
])
def test_bad_settings_are_one_line_config_errors(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match) as exc:
        simulate(**{"seconds": 1.0, **kwargs})  # type: ignore[arg-type]
    assert "\n" not in str(exc.value)


def test_headers_and_sensor_yaml_keys_are_the_real_euroc_ones(tmp_path: Path,
                                                             shared_data: Callable[[str], Path]) -> None:
    from fusionkit.io.calibration import load_yaml_file

    real = shared_data("euroc_v101_micro") / "mav0"
    rec = simulate("room", "static", seconds=0.5, seed=0, **SMALL)
    ours = write_euroc(rec, tmp_path / "r") / "mav0"
    for f in ("imu0/data.csv", "cam0/data.csv"):
        assert (ours / f).read_text().splitlines()[0] == (real / f).read_text().splitlines()[0]
    gt = shared_data("evo_test_data") / "V102_groundtruth.csv"
    assert ((ours / "state_groundtruth_estimate0/data.csv").read_text().splitlines()[0]
            == gt.read_text().splitlines()[0])
    for sensor in ("cam0", "imu0"):
        mine, theirs = load_yaml_file(ours / sensor / "sensor.yaml"), load_yaml_file(real / sensor / "sensor.yaml")
        assert set(theirs) - {"comment"} <= set(mine)
        assert type(mine["rate_hz"]) is type(theirs["rate_hz"])
        assert (ours / sensor / "sensor.yaml").read_text().startswith("%YAML:1.0\n")
