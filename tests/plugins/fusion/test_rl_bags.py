"""Real ROS 1 bags of robot_localization's regression tests (../shared/data/robot_localization_bags):
IMU + wheel odometry through fusion_ekf with the configs in configs/, run by the runner; the end
position must lie within the tolerance of robot_localization's stored end position (SOURCE.md); the
Husky bag's GPS fused in as well keeps the track on the fixes (rl_gps_experiment.py)."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusionkit.runner import run_pipeline

CONFIGS = Path(__file__).resolve().parents[3] / "configs"

_spec = importlib.util.spec_from_file_location("rl_gps_experiment", Path(__file__).with_name("rl_gps_experiment.py"))
assert _spec is not None and _spec.loader is not None
experiment = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("rl_gps_experiment", experiment)
_spec.loader.exec_module(experiment)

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


@pytest.mark.parametrize(("config", "rmse_m"), [("imu_odometry_gps.yaml", 2.5), ("gps_imu.yaml", 1.0)])
def test_husky_with_gps_follows_the_fixes(shared_data: Callable[[str], Path], config: str, rmse_m: float) -> None:
    """IMU (tilt) + GPS, with and without the wheels: the track stays on the SBAS fixes (about 1-2 m
    noise) in their own ENU frame, with no alignment; without the GPS the same bag's track is 21 m RMS
    off even after one.  (Without wheels the track follows the fixes more closely: nothing holds it.)"""
    r = experiment.compare(shared_data("robot_localization_bags") / "test1.bag", CONFIGS / config)
    assert r.n_fixes > 970
    assert r.rmse_raw_m < rmse_m, r
    assert abs(r.yaw_deg) < 3.0, r  # the filter's heading agrees with the GPS track's
    assert r.counters.get("gps_fix_rejected", 0) == 0
    # every fix is fused once the track has given the heading (before it, the IMU alone publishes)
    assert r.counters["gps_fix_accepted"] + r.counters["gps_track_fixes"] >= r.n_fixes
    assert r.counters["heading_found"] == 1
    assert r.start_delay_s < 0.5  # output from the IMU from the start (it was 3.35 s: 2 m of GPS track)


def test_husky_gps_odom_output_never_jumps(shared_data: Callable[[str], Path], tmp_path: Path) -> None:
    """Before the GPS heading is known the IMU alone publishes; when the heading comes the map output
    jumps once and the odom output (predictions only) does not."""
    import yaml

    doc = yaml.safe_load((CONFIGS / "gps_imu.yaml").read_text())
    doc["nodes"]["fusion"]["outputs"] = {"map": "fused_map", "odom": "fused_odom"}
    doc["output"]["trajectory"] = "fused_odom"
    cfg = tmp_path / "gps_imu_odom.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    bag = shared_data("robot_localization_bags") / "test1.bag"
    odom = run_pipeline(cfg, str(bag), None, keep_poses=True)
    mapped = run_pipeline(CONFIGS / "gps_imu.yaml", str(bag), None, keep_poses=True)
    assert odom.summary["nodes"]["fusion"]["counters"]["heading_found"] == 1

    def speeds(poses: list[Any]) -> np.ndarray:
        p = np.array([q.p_m for q in poses])
        t = np.array([q.t_ns for q in poses]) * 1e-9
        return np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)

    # the Husky drives at up to 1.9 m/s (measured from the odom output, and the same without before_track):
    # an apparent speed over 2.5 m/s between two poses is a jump
    assert float(speeds(odom.poses).max()) < 2.5, speeds(odom.poses).max()
    assert float(speeds(mapped.poses).max()) > 5.0  # the map output takes the GPS heading and position once
