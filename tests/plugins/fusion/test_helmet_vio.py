"""configs/helmet_vio.yaml end to end on a short simulated walk: the real ORB tracker (frames ray cast on
the fly) and the IMU through fusion_ekf, with the tracker-prior feedback wired.  The metric scale must
come from the IMU: the ATE is taken with an SE(3) alignment only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fusionkit.eval.align import umeyama
from fusionkit.runner import run_pipeline

REPO = Path(__file__).resolve().parents[3]
# 3 s standing, then 4.5 s of the square walk through its first corner (5.8-6.3 s)
INPUT = "synthetic:room?pattern=square_cw&seconds=7.5&lidar.enabled=false"


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4]


def test_short_square_walk_metric_without_a_scale_fit(tmp_path: Path) -> None:
    out = tmp_path / "run"
    run_pipeline(REPO / "configs" / "helmet_vio.yaml", INPUT, out, progress=False)
    t_est, p_est = _tum(out / "trajectory.tum")
    t_ref, p_ref = _tum(out / "truth.tum")
    i = np.clip(np.searchsorted(t_ref, t_est), 0, len(t_ref) - 1)
    e = np.linalg.norm(umeyama(p_est, p_ref[i], with_scale=False).apply(p_est) - p_ref[i], axis=1)
    ate = float(np.sqrt(np.mean(e**2)))
    scale = umeyama(p_est, p_ref[i], with_scale=True).s
    gaps = np.diff(np.concatenate([[t_ref[0]], t_est, [t_ref[-1]]])) * 1e-9
    counters = json.loads((out / "run.json").read_text())
    fusion = next(v for k, v in counters.get("nodes", counters).items() if k == "fusion")["counters"]
    # measured (see the issue-8 vio note): 43 poses fused, ATE 0.023 m, Sim(3) scale 1.5 % off, gap 0.095 s
    assert fusion.get("pose_orb_accepted", 0) > 30, fusion  # the tracker's poses are fused, not gated out
    assert ate < 0.045, ate
    assert abs(scale - 1.0) < 0.03, scale
    assert gaps.max() <= 0.1, gaps.max()  # output from the first 0.05 s on, through every tracker state
