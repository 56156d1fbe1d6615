"""Real ROS 1 bags of robot_localization's regression tests (../shared/data/robot_localization_bags):
IMU + wheel odometry through fusion_ekf with the configs in configs/, run by the runner; the end
position must lie within the tolerance of robot_localization's stored end position (SOURCE.md)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fusionkit.runner import run_pipeline

CONFIGS = Path(__file__).resolve().parents[3] / "configs"

# bag, config, robot_localization's stored final (x, y, z) in m and its tolerance in m (SOURCE.md)
CASES = [
    ("test2.bag", "imu_odometry.yaml", (1.0206, 3.4292, 0.7419), 0.1383),
    ("test1.bag", "imu_odometry_husky.yaml", (-40.0454, -76.9988, -2.6974), 1.0452),
]


@pytest.mark.parametrize(("bag", "config", "final_m", "tol_m"), CASES, ids=["jackal_test2", "husky_test1"])
def test_end_position_within_robot_localization_tolerance(shared_data: Callable[[str], Path], bag: str,
                                                          config: str, final_m: tuple[float, float, float],
                                                          tol_m: float) -> None:
    path = shared_data("robot_localization_bags") / bag
    res = run_pipeline(CONFIGS / config, str(path), None, keep_poses=True)
    assert res.poses, "no poses written"
    end = res.poses[-1]
    err = float(np.linalg.norm(np.asarray(end.p_m) - np.asarray(final_m)))
    assert err < tol_m, (bag, np.round(end.p_m, 4), err)
    counters = res.summary["nodes"]["fusion"]["counters"]
    assert counters["twist_wheels_accepted"] == res.summary["streams"]["wheel_twist"]["delivered"]
    assert counters["imu_orientation_accepted"] == res.summary["streams"]["imu"]["delivered"]
    # the output never stops: no gap in the poses longer than two output periods
    t = np.array([p.t_ns for p in res.poses]) * 1e-9
    assert float(np.max(np.diff(t))) < 0.25
