"""Calibration files: EuRoC sensor.yaml, Kalibr camchain / imu YAML, URDF fixed joints."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.frames import inv_se3
from fusionkit.errors import InputError
from fusionkit.io.calibration import (
    CameraModel,
    read_calibration,
    read_euroc_sensor_yaml,
    read_kalibr_camchain,
    read_kalibr_imu,
    read_urdf_fixed_joints,
)

# EuRoC cam0 T_BS as printed in the dataset's sensor.yaml (and its SOURCE.md figures)
T_BS_CAM0 = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0]])


def test_euroc_camera_and_imu_sensor_yaml(shared_data) -> None:  # type: ignore[no-untyped-def]
    mav0 = shared_data("euroc_v101_micro") / "mav0"
    cal = read_euroc_sensor_yaml(mav0 / "cam0" / "sensor.yaml")
    cam = cal.cameras["cam0"]
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (458.654, 457.296, 367.215, 248.375)
    assert cam.distortion_model == "radtan"
    assert cam.distortion == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert (cam.width, cam.height, cam.rate_hz) == (752, 480, 20.0)
    np.testing.assert_array_equal(cal.extrinsics[0][2], T_BS_CAM0)
    assert cal.extrinsics[0][:2] == ("base_link", "cam0")
    imu = read_calibration(mav0 / "imu0" / "sensor.yaml").imus["imu0"]
    assert (imu.gyro_noise_density, imu.gyro_random_walk) == (1.6968e-04, 1.9393e-05)
    assert (imu.accel_noise_density, imu.accel_random_walk, imu.rate_hz) == (2.0e-3, 3.0e-3, 200.0)
    np.testing.assert_array_equal(imu.T_body_imu, np.eye(4))


def _kalibr_imucam(tmp_path: Path, model: str = "radtan",
                   coeffs: str = "[-0.2834, 0.0739, 0.0002, 1.8e-05]") -> Path:
    T_cam_imu = inv_se3(T_BS_CAM0)
    rows = "\n".join(f"  - [{', '.join(repr(float(v)) for v in r)}]" for r in T_cam_imu)
    T_c1_c0 = np.eye(4)
    T_c1_c0[0, 3] = -0.11
    rows2 = "\n".join(f"  - [{', '.join(repr(float(v)) for v in r)}]" for r in T_c1_c0)
    text = (f"cam0:\n  T_cam_imu:\n{rows}\n  camera_model: pinhole\n  distortion_coeffs: {coeffs}\n"
            f"  distortion_model: {model}\n  intrinsics: [458.654, 457.296, 367.215, 248.375]\n"
            f"  resolution: [752, 480]\n  rostopic: /cam0/image_raw\n"
            f"cam1:\n  T_cn_cnm1:\n{rows2}\n  camera_model: pinhole\n  distortion_coeffs: {coeffs}\n"
            f"  distortion_model: {model}\n  intrinsics: [457.587, 456.134, 379.999, 255.238]\n"
            f"  resolution: [752, 480]\n  rostopic: /cam1/image_raw\n")
    p = tmp_path / "camchain-imucam.yaml"
    p.write_text(text)
    return p


def test_kalibr_camchain_imucam(tmp_path: Path) -> None:
    cal = read_kalibr_camchain(_kalibr_imucam(tmp_path))
    assert set(cal.cameras) == {"cam0", "cam1"}
    (p0, c0, T0), (p1, c1, T1) = cal.extrinsics
    assert (p0, c0) == ("imu0", "cam0")
    np.testing.assert_allclose(T0, T_BS_CAM0, atol=1e-12)  # inverse of T_cam_imu
    assert (p1, c1) == ("cam0", "cam1")
    assert T1[0, 3] == pytest.approx(0.11)  # cam1 sits 11 cm along cam0's +x
    assert cal.topics == {"cam0": "/cam0/image_raw", "cam1": "/cam1/image_raw"}
    assert read_calibration(tmp_path / "camchain-imucam.yaml").cameras["cam1"].fx == 457.587


def test_kalibr_imu_flat_and_blocks(tmp_path: Path) -> None:
    flat = tmp_path / "imu.yaml"
    flat.write_text("accelerometer_noise_density: 0.01\naccelerometer_random_walk: 0.0002\n"
                    "gyroscope_noise_density: 0.005\ngyroscope_random_walk: 4.0e-06\n"
                    "rostopic: /imu0\nupdate_rate: 200.0\n")
    imu = read_kalibr_imu(flat).imus["imu0"]
    assert (imu.accel_noise_density, imu.gyro_random_walk, imu.rate_hz) == (0.01, 4.0e-06, 200.0)
    blocks = tmp_path / "imu2.yaml"
    blocks.write_text(textwrap.dedent("""\
        imu0:
          T_i_b: [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
          accelerometer_noise_density: 0.02
          accelerometer_random_walk: 0.0003
          gyroscope_noise_density: 0.006
          gyroscope_random_walk: 5.0e-06
          update_rate: 100.0
        """))
    cal = read_calibration(blocks)
    assert cal.imus["imu0"].gyro_noise_density == 0.006
    assert cal.extrinsics[0][2][0, 3] == pytest.approx(-0.1)  # T_body_imu = inv(T_i_b)
    blocks.write_text("imu0:\n  accelerometer_noise_density: .nan\n  accelerometer_random_walk: 1\n"
                      "  gyroscope_noise_density: 1\n  gyroscope_random_walk: 1\n")
    with pytest.raises(InputError, match=r"imu2\.yaml: imu0\.accelerometer_noise_density: expected a finite"):
        read_kalibr_imu(blocks)


def test_urdf_fixed_joints(tmp_path: Path) -> None:
    urdf = tmp_path / "helmet.urdf"
    urdf.write_text(textwrap.dedent("""\
        <robot name="helmet">
          <link name="base_link"/><link name="imu_link"/><link name="cam0"/><link name="visor"/>
          <joint name="imu_joint" type="fixed">
            <parent link="base_link"/><child link="imu_link"/>
            <origin xyz="0 -0.3 0.52" rpy="1.5707963267948966 0 -1.5707963267948966"/>
          </joint>
          <joint name="cam_joint" type="fixed">
            <parent link="imu_link"/><child link="cam0"/>
          </joint>
          <joint name="visor_joint" type="revolute">
            <parent link="base_link"/><child link="visor"/><origin xyz="0 0 0.1"/>
          </joint>
        </robot>
        """))
    cal = read_urdf_fixed_joints(urdf)
    assert [(p, c) for p, c, _ in cal.extrinsics] == [("base_link", "imu_link"), ("imu_link", "cam0")]
    T = cal.extrinsics[0][2]
    # URDF: R = Rz(yaw) @ Ry(pitch) @ Rx(roll), written out by hand
    c, s = 0.0, 1.0
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    Rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # yaw = -pi/2
    np.testing.assert_allclose(T[:3, :3], Rz @ Rx, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0, -0.3, 0.52])
    np.testing.assert_array_equal(cal.extrinsics[1][2], np.eye(4))
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><joint name='j' type='fixed'><parent link='a'/></joint></robot>")
    with pytest.raises(InputError, match=r"bad\.urdf: joint 'j': expected <parent"):
        read_calibration(bad)


@pytest.mark.parametrize("model,coeffs", [("radtan", (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)),
                                          ("equidistant", (-0.0107, 0.0293, -0.0322, 0.0114)),
                                          ("none", ())])
def test_camera_model_projects_and_undistorts_consistently(model: str, coeffs: tuple[float, ...]) -> None:
    cam = CameraModel("cam0", 752, 480, 458.654, 457.296, 367.215, 248.375, model, coeffs)  # type: ignore[arg-type]
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-0.5, 0.5, 40), rng.uniform(-0.35, 0.35, 40), np.ones(40)])
    uv = cam.project(p * rng.uniform(1, 5, (40, 1)))
    if model == "none":
        np.testing.assert_allclose(uv, p[:, :2] * [cam.fx, cam.fy] + [cam.cx, cam.cy], atol=1e-9)
    else:  # distortion moves the corners
        assert np.abs(uv - (p[:, :2] * [cam.fx, cam.fy] + [cam.cx, cam.cy])).max() > 1.0
    np.testing.assert_allclose(cam.undistort_points(uv), p[:, :2], atol=1e-6)


def test_bad_calibration_messages(tmp_path: Path) -> None:
    f = _kalibr_imucam(tmp_path, coeffs="[0.1, 0.2]")
    with pytest.raises(InputError, match=r"cam0\.distortion_coeffs: expected 4 or 5 or 8 finite numbers"):
        read_kalibr_camchain(f)
    f = _kalibr_imucam(tmp_path, model="division")
    with pytest.raises(InputError, match=r"cam0\.distortion_model: unknown 'division'"):
        read_kalibr_camchain(f)
    g = tmp_path / "sensor.yaml"
    g.write_text("%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1, 0, 0]\n")
    with pytest.raises(InputError, match=r"sensor\.yaml: T_BS: expected a 4x4 matrix"):
        read_calibration(g)
    h = tmp_path / "x.yaml"
    h.write_text("foo: [1\n")
    with pytest.raises(InputError, match=r"x\.yaml:\d+: not valid YAML"):
        read_calibration(h)
