"""configs/mono_vo.yaml end to end: the tracker alone on a recording, the camera from its calibration."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.plugins.orb_tracker.node import OrbTracker
from fusionkit.runner import run_pipeline

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "mono_vo.yaml"


def _tum_rows(path: Path) -> np.ndarray:
    return np.loadtxt(path, comments="#", ndmin=2)


def test_mono_vo_on_euroc_takes_the_camera_from_sensor_yaml(shared_data: Callable[[str], Path],
                                                           tmp_path: Path) -> None:
    """The 20 micro frames are of a MAV standing still: one pose per frame, none of them made up."""
    res = run_pipeline(CONFIG, str(shared_data("euroc_v101_micro")), tmp_path, keep_poses=True)
    counters = res.summary["nodes"]["orb"]["counters"]
    assert counters["camera_from_recording"] == 1
    assert "frames_without_calibration" not in counters
    assert res.router is not None
    node = res.router.instances["orb"]
    assert isinstance(node, OrbTracker) and node.camera is not None
    assert np.allclose(node.camera.K, np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]]))
    assert np.allclose(node.camera.distortion, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    rows = _tum_rows(tmp_path / "trajectory.tum")
    assert len(rows) == len(res.poses) == 20
    assert np.all(np.diff(rows[:, 0]) > 0)
    # no parallax: the tracker keeps trying to initialize and reports no motion
    assert {p.status for p in res.poses} == {"initializing"}
    assert np.abs(rows[:, 1:4]).max() == 0.0


def test_mono_vo_on_kitti06(shared_data: Callable[[str], Path], tmp_path: Path, kitti: Any, ate: Any) -> None:
    res = run_pipeline(CONFIG, str(shared_data("kitti06_mono_51frames")), tmp_path, keep_poses=True)
    counters = res.summary["nodes"]["orb"]["counters"]
    assert counters["camera_from_recording"] == 1
    rows = _tum_rows(tmp_path / "trajectory.tum")
    assert len(rows) == len(res.poses) == 51  # a pose for every frame
    states = [p.status for p in res.poses]
    first_ok = states.index("ok")
    assert first_ok <= 3 and all(s == "ok" for s in states[first_ok:]), states
    rmse, n = ate(res.poses, kitti.truth)
    assert n == 51 - first_ok
    assert rmse < 0.15, f"Sim3 ATE {rmse:.3f} m"
    # the written file is the poses as produced (map units: the path is not metric)
    assert np.allclose(rows[:, 1:4], [p.p_m for p in res.poses])
