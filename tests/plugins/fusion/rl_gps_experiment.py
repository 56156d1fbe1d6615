"""The Husky bag (robot_localization's test1.bag): a fused track against the bag's own GPS fixes.

    .venv/bin/python tests/plugins/fusion/rl_gps_experiment.py ../shared/data/robot_localization_bags/test1.bag [CONFIG]

CONFIG defaults to configs/imu_odometry_gps.yaml.  The fixes are turned into ENU metres around the first
fix (as fusion_ekf's gps model does), the track is interpolated at the fix times, and the horizontal
RMSE is reported as it is (the GPS pipeline's map frame is that ENU frame) and after the best 2D rigid
alignment (yaw + translation; for a track in another world frame, e.g. imu_odometry_husky.yaml's).
The fixes are no truth: SBAS, about 1-2 m horizontal noise, and jumps.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.types import GpsFix
from fusionkit.plugins.fusion.geodesy import EnuOrigin
from fusionkit.plugins.rosbag.config import RosbagConfig
from fusionkit.plugins.rosbag.reader import RosbagReader
from fusionkit.runner import run_pipeline

F = NDArray[np.float64]
CONFIGS = Path(__file__).resolve().parents[3] / "configs"


@dataclass
class GpsComparison:
    n_fixes: int  #: fixes inside the track's time span
    rmse_raw_m: float  #: horizontal RMSE, no alignment
    rmse_aligned_m: float  #: horizontal RMSE after the best yaw + translation
    yaw_deg: float  #: that alignment's rotation
    end_to_last_fix_m: float  #: horizontal distance of the track's end to the last fix
    start_delay_s: float  #: first pose after the first fix
    counters: dict[str, int]


def gps_fixes_enu(bag: Path) -> tuple[F, F]:
    """Times (s) and ENU positions (m, around the first fix) of the bag's /fix messages."""
    reader = RosbagReader(str(bag), RosbagConfig(topics={"gps": "/fix"}))
    fixes = [r for r in reader.iter_stream("gps") if isinstance(r, GpsFix)]
    o = EnuOrigin(fixes[0].latitude_deg, fixes[0].longitude_deg, fixes[0].altitude_m)
    t = np.array([f.t_ns for f in fixes]) * 1e-9
    return t, np.array([o.enu(f.latitude_deg, f.longitude_deg, f.altitude_m) for f in fixes])


def align_2d(a: F, b: F) -> tuple[F, F]:
    """``R, t`` (2D rotation, translation) minimising ``|a - (R b + t)|`` (closed form)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    yaw = np.arctan2(np.sum(b0[:, 0] * a0[:, 1] - b0[:, 1] * a0[:, 0]), np.sum(b0 * a0))
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return R, ca - R @ cb


def compare(bag: Path, config: Path) -> GpsComparison:
    res = run_pipeline(config, str(bag), None, keep_poses=True)
    t_est = np.array([p.t_ns for p in res.poses]) * 1e-9
    p_est = np.array([p.p_m for p in res.poses])[:, :2]
    t_fix, p_fix = gps_fixes_enu(bag)
    inside = (t_fix >= t_est[0]) & (t_fix <= t_est[-1])
    g = p_fix[inside, :2]
    e = np.c_[np.interp(t_fix[inside], t_est, p_est[:, 0]), np.interp(t_fix[inside], t_est, p_est[:, 1])]
    R, t = align_2d(g, e)
    aligned = e @ R.T + t
    return GpsComparison(
        n_fixes=int(inside.sum()),
        rmse_raw_m=float(np.sqrt(np.mean(np.sum((e - g) ** 2, axis=1)))),
        rmse_aligned_m=float(np.sqrt(np.mean(np.sum((aligned - g) ** 2, axis=1)))),
        yaw_deg=float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))),
        end_to_last_fix_m=float(np.linalg.norm(p_est[-1] - p_fix[-1, :2])),
        start_delay_s=float(t_est[0] - t_fix[0]),
        counters=dict(res.summary["nodes"]["fusion"]["counters"]),
    )


def main(argv: list[str]) -> None:
    bag = Path(argv[0])
    config = Path(argv[1]) if len(argv) > 1 else CONFIGS / "imu_odometry_gps.yaml"
    r = compare(bag, config)
    print(f"{config.name}: {r.n_fixes} fixes; horizontal RMSE against the fixes {r.rmse_raw_m:.3f} m as it is, "
          f"{r.rmse_aligned_m:.3f} m after a 2D alignment (yaw {r.yaw_deg:.1f} deg); end {r.end_to_last_fix_m:.3f} m "
          f"from the last fix; first pose {r.start_delay_s:.2f} s after the first fix")
    print({k: v for k, v in r.counters.items() if k.startswith(("gps", "twist", "imu", "updates"))})


if __name__ == "__main__":
    main(sys.argv[1:])
