"""The ``kitti`` reader on KITTI odometry 06, frames 0-50."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionkit.core.types import CameraFrame, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.plugins.kitti.config import KittiConfig
from fusionkit.plugins.kitti.reader import KittiReader

TIMES = "kitti06_full_groundtruth/times.txt"


def test_images_times_poses_and_calibration(shared_data) -> None:  # type: ignore[no-untyped-def]
    root = shared_data("kitti06_mono_51frames")
    assert KittiReader.probe(str(root))
    r = KittiReader(str(root), KittiConfig(times_file=TIMES))
    st = r.streams()
    assert {k: (v.type_name, v.count, v.is_truth) for k, v in st.items()} == {
        "cam0": ("camera", 51, False), "truth": ("pose", 51, True)}
    frames = list(r.iter_stream("cam0"))
    assert len(frames) == 51 and isinstance(frames[0], CameraFrame)
    times = [float(v) for v in (root / TIMES).read_text().split()][:51]
    np.testing.assert_allclose([f.t_ns / 1e9 for f in frames], times, atol=1e-9)
    assert np.array_equal(frames[12].image, cv2.imread(str(root / "image_l" / "000012.png"), cv2.IMREAD_GRAYSCALE))
    assert frames[0].image.shape == (370, 1226)
    truth = list(r.iter_stream("truth"))
    rows = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    assert len(truth) == len(rows) == 51
    last = truth[-1]
    assert isinstance(last, PoseEstimate)
    np.testing.assert_allclose(last.matrix()[:3, :], rows[-1], atol=1e-6)
    assert np.linalg.norm(last.p_m - truth[0].p_m) == pytest.approx(np.linalg.norm(rows[-1][:, 3]), abs=1e-9)
    cal = r.calibration()
    cam = cal.cameras["cam0"]
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (707.0912, 707.0912, 601.8873, 183.1104,
                                                                       1226, 370)
    (parent, child, T), = r.frames()
    assert (parent, child) == ("cam0", "cam1")
    assert T[0, 3] == pytest.approx(379.8145 / 707.0912)  # SOURCE.md: baseline 0.537 m


def test_without_times_frames_are_spaced_by_rate(shared_data) -> None:  # type: ignore[no-untyped-def]
    r = KittiReader(str(shared_data("kitti06_mono_51frames")), KittiConfig(rate_hz=10.0))
    ts = [p.t_ns for p in r.iter_stream("truth")]
    assert ts[:3] == [0, 100_000_000, 200_000_000]


@pytest.fixture
def small_seq(shared_data, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    src = shared_data("kitti06_mono_51frames")
    dst = tmp_path / "seq"
    (dst / "image_0").mkdir(parents=True)
    for k in range(4):
        shutil.copy(src / "image_l" / f"{k:06d}.png", dst / "image_0" / f"{k:06d}.png")
    shutil.copy(src / "calib.txt", dst / "calib.txt")
    (dst / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    return dst


def test_missing_frame_is_skipped_or_an_error(small_seq: Path) -> None:
    (small_seq / "image_0" / "000002.png").unlink()
    r = KittiReader(str(small_seq), KittiConfig())
    assert [f.t_ns for f in r.iter_stream("cam0")] == [0, 100_000_000, 300_000_000]
    assert r.skipped == {"cam0": {"missing_image": 1}}
    with pytest.raises(InputError, match=r"image_0/000002\.png: frame image is missing"):
        list(KittiReader(str(small_seq), KittiConfig(on_bad_record="error")).iter_stream("cam0"))


def test_bad_calib_and_short_times(small_seq: Path) -> None:
    (small_seq / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(InputError, match=r"times\.txt: 2 times for 4 frames"):
        KittiReader(str(small_seq), KittiConfig())
    (small_seq / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    (small_seq / "calib.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(InputError, match=r"calib\.txt:1: P0: expected 12 numbers \(3x4\), got 3"):
        KittiReader(str(small_seq), KittiConfig())
