"""The tracker's map scale through one fast corner (about 3.4 rad/s) of a short helmet walk, in the
helmet_vio pipeline: with the fusion's inertial prior as weighted terms of the tracker's pose optimization
and local BA (``prior_rotation_std_rad`` / ``prior_translation_std_frac``) the corner's frame-to-frame
steps keep the map's scale; with the prior only seeding the motion model they shrink (measured in
tests/plugins/fusion/helmet_loop_experiment.py's runs and the issue-8 vi-turns note)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.runner import run_pipeline

REPO = Path(__file__).resolve().parents[3]
# 1.5 s standing, then the square walk through its first corner (4.3-4.8 s)
INPUT = "synthetic:room?pattern=square_cw&seconds=5.3&still_s=1.5&lidar.enabled=false"


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4], Rotation.from_quat(a[:, 4:8]).as_matrix()


def turn_step_scale(out: Path, tracker_params: dict[str, object]) -> tuple[float, float]:
    """Run the pipeline with the tracker's poses as the trajectory; return the median step-length ratio
    (tracker / true camera, map units per metre) of the frames turning faster than 2 rad/s, over the same
    before the corner, and the same ratio for the 0.4 s after it."""
    doc = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())
    doc["nodes"]["tracker"]["params"].update(tracker_params)
    doc["output"]["trajectory"] = "orb_pose"
    cfg = out / "config.yaml"
    out.mkdir(parents=True, exist_ok=True)
    cfg.write_text(yaml.safe_dump(doc))
    res = run_pipeline(cfg, INPUT, out / "run", progress=False)
    assert res.router is not None
    lever = np.asarray(res.router.tree.lookup("base_link", "cam0"))
    t_e, p_e, _ = _tum(out / "run" / "trajectory.tum")
    t_r, p_r, R_r = _tum(out / "run" / "truth.tum")
    i = np.searchsorted(t_r, t_e)
    assert np.array_equal(t_r[i], t_e)  # frames at truth samples (20 Hz frames, 100 Hz truth)
    c_r = p_r[i] + R_r[i] @ lever[:3, 3]
    C_r = R_r[i] @ lever[:3, :3]
    ok = np.linalg.norm(np.diff(p_e, axis=0), axis=1) > 0  # a lost frame repeats the last pose
    step_e = np.linalg.norm(np.diff(p_e, axis=0), axis=1)
    step_r = np.linalg.norm(np.diff(c_r, axis=0), axis=1)
    rate = np.linalg.norm(Rotation.from_matrix(np.einsum("nji,njk->nik", C_r[:-1], C_r[1:])).as_rotvec(),
                          axis=1) / np.diff(t_e * 1e-9)
    ratio = step_e / np.maximum(step_r, 1e-9)
    turn = np.flatnonzero((rate > 2.0) & ok)
    assert len(turn) >= 6, len(turn)
    before = np.flatnonzero((np.arange(len(rate)) < turn[0]) & (np.arange(len(rate)) >= turn[0] - 15) & ok)
    after = np.flatnonzero((np.arange(len(rate)) > turn[-1] + 1) & (np.arange(len(rate)) <= turn[-1] + 9) & ok)
    s0 = float(np.median(ratio[before]))
    return float(np.median(ratio[turn])) / s0, float(np.median(ratio[after])) / s0


def test_inertial_prior_keeps_the_map_scale_through_a_fast_corner(tmp_path: Path) -> None:
    in_turn, after = turn_step_scale(tmp_path, {"prior_rotation_std_rad": 1e-3, "prior_translation_std_frac": 0.05,
                                                "prior_min_turn_rad_s": 1.0})
    # measured (the step scale in the turn and after it, over the one before it): 0.975 and 0.983 with the
    # prior weighted as here; 0.838 and 1.026 with the prior as the motion model's seed only (no weighted terms,
    # the seed extrapolated to the frame time); 1.010 and 1.070 with the rotation term only
    assert abs(in_turn - 1.0) < 0.08, in_turn
    assert abs(after - 1.0) < 0.05, after
