"""The ``euroc`` reader on the real EuRoC V1_01 micro folder, and on broken copies of it."""

from __future__ import annotations

import itertools
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionkit.core.types import CameraFrame, ImuSample, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.plugins.euroc.config import EurocConfig
from fusionkit.plugins.euroc.reader import EurocReader

TRUTH = "groundtruth_openvins/V1_01_easy.csv"


def _csv_rows(path: Path) -> list[list[str]]:
    return [ln.split(",") for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]


def test_reads_imu_frames_truth_and_calibration(shared_data) -> None:  # type: ignore[no-untyped-def]
    root = shared_data("euroc_v101_micro")
    assert EurocReader.probe(str(root))
    r = EurocReader(str(root), EurocConfig(truth_file=TRUTH))
    st = r.streams()
    assert {k: (v.type_name, v.is_truth) for k, v in st.items()} == {
        "imu0": ("imu", False), "cam0": ("camera", False), "truth": ("pose", True)}
    rows = _csv_rows(root / "mav0" / "imu0" / "data.csv")
    imu = list(r.iter_stream("imu0"))
    assert len(imu) == len(rows) == 29120  # SOURCE.md: the whole flight at 200 Hz
    assert all(isinstance(s, ImuSample) for s in imu[:5])
    for rec, row in ((imu[0], rows[0]), (imu[-1], rows[-1])):
        assert rec.t_ns == int(row[0])
        np.testing.assert_array_equal(rec.gyro_rad_s, [float(v) for v in row[1:4]])
        np.testing.assert_array_equal(rec.accel_m_s2, [float(v) for v in row[4:7]])
    assert (imu[-1].t_ns - imu[0].t_ns) / 1e9 == pytest.approx(1403715418.857 - 1403715273.262, abs=2e-3)
    frames = list(r.iter_stream("cam0"))
    assert len(frames) == 20
    first = frames[0]
    assert isinstance(first, CameraFrame) and first.t_ns == 1403715273262142976
    direct = cv2.imread(str(root / "mav0/cam0/data/1403715273262142976.png"), cv2.IMREAD_GRAYSCALE)
    assert first.image.shape == (480, 752) and np.array_equal(first.image, direct)
    assert frames[-1].t_ns == 1403715274212143104
    truth = list(r.iter_stream("truth"))
    trows = _csv_rows(root / TRUTH)
    assert len(truth) == len(trows) == 2895
    t0 = truth[0]
    assert isinstance(t0, PoseEstimate) and t0.t_ns == int(trows[0][0])
    q_wxyz = [float(v) for v in trows[0][4:8]]
    np.testing.assert_array_equal(t0.quat_xyzw, [*q_wxyz[1:], q_wxyz[0]])
    tree = {(p, c): T for p, c, T in r.frames()}
    assert tree[("base_link", "cam0")][0, 1] == -0.999880929698
    np.testing.assert_array_equal(tree[("base_link", "imu0")], np.eye(4))
    cam = r.calibration().cameras["cam0"]
    assert (cam.fx, cam.distortion_model, cam.width) == (458.654, "radtan", 752)
    assert r.calibration().cameras["cam1"].T_body_cam is not None  # stereo calibration without images
    assert r.span_ns() == (int(rows[0][0]), int(rows[-1][0]))


def test_without_truth_file_there_is_no_truth(shared_data) -> None:  # type: ignore[no-untyped-def]
    r = EurocReader(str(shared_data("euroc_v101_micro") / "mav0"), EurocConfig())
    assert "truth" not in r.streams()
    with pytest.raises(InputError, match="no stream 'truth'"):
        r.iter_stream("truth")


@pytest.fixture
def euroc_copy(shared_data, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    """A small EuRoC folder: the real sensor.yaml files, 200 IMU rows, 3 frames."""
    src = shared_data("euroc_v101_micro") / "mav0"
    dst = tmp_path / "rec" / "mav0"
    for sensor in ("imu0", "cam0", "cam1", "state_groundtruth_estimate0"):
        (dst / sensor).mkdir(parents=True)
        shutil.copy(src / sensor / "sensor.yaml", dst / sensor / "sensor.yaml")
    lines = (src / "imu0" / "data.csv").read_text().splitlines()
    (dst / "imu0" / "data.csv").write_text("\n".join(lines[:201]) + "\n")
    cam_lines = (src / "cam0" / "data.csv").read_text().splitlines()[:4]
    (dst / "cam0" / "data.csv").write_text("\n".join(cam_lines) + "\n")
    (dst / "cam0" / "data").mkdir()
    for ln in cam_lines[1:]:
        name = ln.split(",")[1]
        shutil.copy(src / "cam0" / "data" / name, dst / "cam0" / "data" / name)
    return dst.parent


def _edit_imu(root: Path, lineno: int, fn) -> None:  # type: ignore[no-untyped-def]
    p = root / "mav0" / "imu0" / "data.csv"
    lines = p.read_text().splitlines()
    lines[lineno - 1] = fn(lines[lineno - 1])
    p.write_text("\n".join(lines) + "\n")


def test_nan_row_is_skipped_with_a_warning(euroc_copy: Path, caplog: pytest.LogCaptureFixture) -> None:
    _edit_imu(euroc_copy, 10, lambda s: ",".join([*s.split(",")[:4], "nan", *s.split(",")[5:]]))
    r = EurocReader(str(euroc_copy), EurocConfig())
    with caplog.at_level(logging.WARNING):
        n = sum(1 for _ in r.iter_stream("imu0"))
    assert n == 199
    assert r.skipped == {"imu0": {"nonfinite": 1}}
    assert "imu0/data.csv:10: accel_m_s2 is not finite; record skipped" in caplog.text
    strict = EurocReader(str(euroc_copy), EurocConfig(on_bad_record="error"))
    with pytest.raises(InputError, match=r"imu0/data\.csv:10: accel_m_s2 is not finite"):
        list(strict.iter_stream("imu0"))


def test_time_going_backwards_is_skipped(euroc_copy: Path) -> None:
    p = euroc_copy / "mav0" / "imu0" / "data.csv"
    first_t = int(p.read_text().splitlines()[1].split(",")[0])
    _edit_imu(euroc_copy, 50, lambda s: ",".join([str(first_t), *s.split(",")[1:]]))
    r = EurocReader(str(euroc_copy), EurocConfig())
    ts = [s.t_ns for s in r.iter_stream("imu0")]
    assert len(ts) == 199 and all(b > a for a, b in itertools.pairwise(ts))
    assert r.skipped["imu0"] == {"backwards": 1}
    with pytest.raises(InputError, match=r"data\.csv:50: time goes backwards"):
        list(EurocReader(str(euroc_copy), EurocConfig(on_bad_record="error")).iter_stream("imu0"))


def test_missing_image_is_skipped_or_an_error(euroc_copy: Path) -> None:
    imgs = sorted((euroc_copy / "mav0" / "cam0" / "data").iterdir())
    imgs[1].unlink()
    r = EurocReader(str(euroc_copy), EurocConfig())
    frames = list(r.iter_stream("cam0"))
    assert [f.t_ns for f in frames] == [int(imgs[0].stem), int(imgs[2].stem)]
    assert r.skipped["cam0"] == {"missing_image": 1}
    with pytest.raises(InputError, match=rf"cam0/data\.csv:3: image {imgs[1].name} is missing"):
        list(EurocReader(str(euroc_copy), EurocConfig(on_bad_record="error")).iter_stream("cam0"))


def test_wrong_columns_and_bad_numbers_are_errors(euroc_copy: Path) -> None:
    _edit_imu(euroc_copy, 7, lambda s: ",".join(s.split(",")[:5]))
    with pytest.raises(InputError, match=r"imu0/data\.csv:7: expected 7 columns .* got 5"):
        EurocReader(str(euroc_copy), EurocConfig()).streams()  # the IMU csv is parsed on first use
    _edit_imu(euroc_copy, 7, lambda s: "12x,1,2,3,4,5,6")
    with pytest.raises(InputError, match=r"imu0/data\.csv:7: expected an integer time in ns"):
        list(EurocReader(str(euroc_copy), EurocConfig()).iter_stream("imu0"))


def test_not_an_euroc_folder(tmp_path: Path) -> None:
    assert not EurocReader.probe(str(tmp_path))
    with pytest.raises(InputError, match="not an EuRoC folder"):
        EurocReader(str(tmp_path), EurocConfig())
    with pytest.raises(InputError, match=r"truth_file 'gt\.csv': no such file"):
        (tmp_path / "mav0").mkdir()
        EurocReader(str(tmp_path), EurocConfig(truth_file="gt.csv"))


def test_standard_truth_folder_and_leica(euroc_copy: Path, shared_data) -> None:  # type: ignore[no-untyped-def]
    mav0 = euroc_copy / "mav0"
    gt_rows = (shared_data("euroc_v101_micro") / TRUTH).read_text().splitlines()[:11]
    (mav0 / "state_groundtruth_estimate0" / "data.csv").write_text("\n".join(gt_rows) + "\n")
    (mav0 / "leica0").mkdir()
    (mav0 / "leica0" / "sensor.yaml").write_text("sensor_type: position\nT_BS:\n  cols: 4\n  rows: 4\n"
                                                 "  data: [1, 0, 0, 0.1, 0, 1, 0, 0, 0, 0, 1, -0.05, 0, 0, 0, 1]\n")
    (mav0 / "leica0" / "data.csv").write_text("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]\n"
                                              "1403715273262142976,4.6,-1.7,1.4\n1403715273312142976,4.7,-1.7,1.4\n")
    r = EurocReader(str(euroc_copy), EurocConfig())
    st = r.streams()
    assert st["truth"].is_truth and st["truth"].count == 10
    assert st["leica0"].is_truth and st["leica0"].count == 2
    truth = list(r.iter_stream("truth"))
    assert truth[0].t_ns == int(gt_rows[1].split(",")[0])
    leica = list(r.iter_stream("leica0"))
    assert isinstance(leica[1], PoseEstimate) and leica[1].status == "position_only"
    np.testing.assert_array_equal(leica[1].p_m, [4.7, -1.7, 1.4])
    assert leica[1].covariance is not None and np.isinf(leica[1].covariance[3, 3])
    assert dict(((p, c), T[0, 3]) for p, c, T in r.frames())[("base_link", "leica0")] == 0.1
