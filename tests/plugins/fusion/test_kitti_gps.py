"""Real KITTI IMU + GPS (see kitti_experiment.py): fused ATE against the raw fixes' ATE."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

_spec = importlib.util.spec_from_file_location("kitti_experiment", Path(__file__).with_name("kitti_experiment.py"))
assert _spec is not None and _spec.loader is not None
experiment = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("kitti_experiment", experiment)
_spec.loader.exec_module(experiment)


def test_fused_beats_noisy_gps_fixes(shared_data: Callable[[str], Path]) -> None:
    """GPS degraded with 2 m noise (the file's fixes are RTK grade): IMU fusion must lower the ATE."""
    r = experiment.run(shared_data("kitti_imu_gps_gtsam"), shared_data("evo_test_data"), seconds=200.0,
                       gps_noise_m=2.0)
    assert abs(r.time_shift_s + 0.6) < 1e-6  # SOURCE.md's fitted shift, found again here
    assert r.n_fused > 9 * r.n_gps
    assert r.ate_fused_m < r.ate_gps_m, (r.ate_fused_m, r.ate_gps_m)
    assert r.counters.get("pose_gps_rejected", 0) < 0.05 * r.counters["pose_gps_accepted"]
