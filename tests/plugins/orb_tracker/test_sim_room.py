"""A simulated room walk (fusionkit.sim: textured 8 x 8 m room, 752 x 480 EuRoC-like camera with
radial-tangential distortion, 20 Hz): a stretch of the 'square_cw' walk
through its first corner (a 90 degree turn at about 200 deg/s), Sim3-aligned ATE against the
simulator's exact camera poses."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fusionkit.core.types import CameraFrame, PoseEstimate
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.sim import simulate


@pytest.mark.parametrize("pattern,n", [("square_cw", 90)])  # circle_in: see benchmarks/bench_orb.py --accuracy
def test_room_walk(pattern: str, n: int, run_orb: Any, ate: Any) -> None:
    rec = simulate("room", pattern, seconds=3.0 + n / 20.0 + 1.0, seed=0, still_s=3.0,
                   **{"lidar.enabled": False})
    idx = range(60, 60 + n)  # 3 s in: walking at full speed
    frames = [CameraFrame(int(rec.camera_t_ns[i]), "cam0", rec.image(i)) for i in idx]
    truth = []
    for f in frames:
        T = rec.T_world_cam(f.t_ns)
        truth.append(PoseEstimate(f.t_ns, T[:3, 3].copy(), np.array([0.0, 0.0, 0.0, 1.0])))
    cam = CameraModel.from_calibration(rec.calibration().cameras["cam0"])
    assert cam.has_distortion
    poses, _ = run_orb(frames, camera=cam.config(), mapping="inline", n_features=1000)
    states = [p.status for p in poses]
    first_ok = states.index("ok")
    assert first_ok < 30, states
    assert all(s == "ok" for s in states[first_ok:]), states
    rmse, _ = ate(poses, truth)
    path = float(np.linalg.norm(np.diff([t.p_m for t in truth[first_ok:]], axis=0), axis=1).sum())
    assert path > 2.0
    assert rmse <= 0.05, f"Sim3 ATE {rmse:.3f} m over {path:.1f} m"
