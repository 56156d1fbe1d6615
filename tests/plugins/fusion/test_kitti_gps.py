"""Real KITTI IMU + GPS (see kitti_experiment.py): fused ATE against the raw fixes' ATE.

The truth holds camera-0 poses and the fixes are the IMU's, 1.1 m behind it: the fused pose is carried to
camera 0 with KITTI's calibration (the fixes cannot be, they have no attitude), and each track gets its own
clock offset to the truth.  Measured over 200 s: fused 0.415 m against the raw fixes' 0.651 m; with 2 m of
noise added to the fixes, 2.231 m against 3.506 m.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("kitti_experiment", Path(__file__).with_name("kitti_experiment.py"))
assert _spec is not None and _spec.loader is not None
experiment = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("kitti_experiment", experiment)
_spec.loader.exec_module(experiment)


@pytest.mark.parametrize(("gps_noise_m", "ratio"), [(0.0, 0.8), (2.0, 0.8)])
def test_fused_beats_the_gps_fixes(shared_data: Callable[[str], Path], gps_noise_m: float, ratio: float) -> None:
    """The file's RTK-grade fixes, and the fixes with 2 m of noise: IMU fusion must lower the ATE."""
    r = experiment.run(shared_data("kitti_imu_gps_gtsam"), shared_data("evo_test_data"), seconds=200.0,
                       gps_noise_m=gps_noise_m)
    assert abs(r.time_shift_s + 0.6) < 1e-6  # SOURCE.md's fitted shift, found again here
    assert r.n_fused > 9 * r.n_gps
    assert r.ate_fused_m < ratio * r.ate_gps_m, (r.ate_fused_m, r.ate_gps_m)
    assert r.counters.get("pose_gps_rejected", 0) < 0.05 * r.counters["pose_gps_accepted"]


def test_30_s_gps_outage_with_the_non_holonomic_fallback(shared_data: Callable[[str], Path]) -> None:
    """Fixes withheld for 30 s from 100 s: with the direction of travel learnt while GPS was there and the
    non-holonomic constraint fused once fixes stop, the error stays small (measured 1.42 m over this 200 s
    run; 3.23 m without the constraint)."""
    r = experiment.run(shared_data("kitti_imu_gps_gtsam"), shared_data("evo_test_data"), seconds=200.0,
                       outage_start_s=100.0)
    assert r.outage_max_err_m is not None and r.outage_max_err_m < 2.5, r.outage_max_err_m
    assert r.counters.get("twist_nhc_accepted", 0) > 200  # 10 Hz through the outage
