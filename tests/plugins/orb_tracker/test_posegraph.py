"""Sim3 RANSAC and the Sim3 pose graph (posegraph.py) on exact synthetic geometry."""

from __future__ import annotations

import numpy as np

from fusionkit.core.frames import Sim3, exp_so3
from fusionkit.plugins.orb_tracker.posegraph import (
    PoseGraphEdge,
    optimize_pose_graph,
    ransac_sim3,
    relative,
    sim3_inliers,
)

K = np.array([[450.0, 0, 376], [0, 450.0, 240], [0, 0, 1]])


def _uv(P: np.ndarray) -> np.ndarray:
    return P[:, :2] / P[:, 2:3] * 450.0 + np.array([376.0, 240.0])


def test_ransac_sim3_recovers_the_similarity_among_outliers() -> None:
    rng = np.random.default_rng(3)
    P2 = rng.uniform([-2, -1.5, 2], [2, 1.5, 6], (120, 3))
    S12 = Sim3(1.7, exp_so3([0.05, -0.3, 0.1]), np.array([0.4, -0.1, 0.2]))
    P1 = S12.apply(P2)
    keep = P1[:, 2] > 0.5
    P1, P2 = P1[keep], P2[keep]
    uv1, uv2 = _uv(P1) + rng.normal(0, 0.3, (len(P1), 2)), _uv(P2) + rng.normal(0, 0.3, (len(P2), 2))
    bad = rng.random(len(P1)) < 0.35
    P1[bad] += rng.normal(0, 1.0, (int(bad.sum()), 3))
    one = np.ones(len(P1))
    S, inl = ransac_sim3(P1, P2, uv1, uv2, one, one, K, rng=np.random.default_rng(0))
    assert S is not None
    assert abs(S.s - 1.7) < 0.02
    assert np.allclose(S.R, S12.R, atol=1e-2)
    assert (inl & bad).sum() <= 2 and (inl & ~bad).sum() >= 0.9 * (~bad).sum()


def test_ransac_sim3_refuses_unrelated_points() -> None:
    rng = np.random.default_rng(4)
    P1 = rng.uniform([-2, -1.5, 2], [2, 1.5, 6], (60, 3))
    P2 = rng.uniform([-2, -1.5, 2], [2, 1.5, 6], (60, 3))
    one = np.ones(60)
    S, _ = ransac_sim3(P1, P2, _uv(P1), _uv(P2), one, one, K, min_inliers=20)
    assert S is None


def test_pose_graph_spreads_a_loop_correction_over_a_drifting_chain() -> None:
    # truth: 30 nodes on a circle; odometry edges measured from the truth with a small scale and yaw drift
    n = 30
    truth = []
    for k in range(n):
        a = 2 * np.pi * k / n
        R = exp_so3([0, 0, a])
        truth.append(Sim3(1.0, R.T, -R.T @ np.array([3 * np.cos(a), 3 * np.sin(a), 0.0])))  # S_i_w
    edges = []
    drift = Sim3(1.01, exp_so3([0, 0, 0.01]), np.array([0.02, 0.0, 0.0]))
    for k in range(1, n):
        edges.append(PoseGraphEdge(k - 1, k, drift @ relative(truth[k - 1], truth[k])))
    # the initial guess: the chain composed from the drifting edges (S_k = S_k-1,k^-1 S_k-1)
    init = [truth[0]]
    for k in range(1, n):
        init.append(edges[k - 1].S_ij.inverse() @ init[-1])
    edges.append(PoseGraphEdge(n - 1, 0, relative(truth[n - 1], truth[0])))  # the loop, exact

    def err(poses: list[Sim3]) -> float:
        c = np.array([p.inverse().t for p in poses])
        c0 = np.array([p.inverse().t for p in truth])
        return float(np.sqrt(((c - c0) ** 2).sum(1).mean()))

    out = optimize_pose_graph(init, edges, {0})
    assert err(init) > 0.5
    assert err(out) < 0.25 * err(init)
    assert np.allclose(out[0].R, truth[0].R) and np.allclose(out[0].t, truth[0].t)  # held
    # the loop edge is met much better than before
    loop_before = np.linalg.norm((relative(init[n - 1], init[0]).inverse() @ edges[-1].S_ij).t)
    loop_after = np.linalg.norm((relative(out[n - 1], out[0]).inverse() @ edges[-1].S_ij).t)
    assert loop_after < 0.2 * loop_before


def test_sim3_inliers_see_the_scale_when_the_cameras_stand_at_one_place() -> None:
    """Both keyframes at the same spot (a revisit), turned: every scale reprojects alike, so a sample
    with a wrong scale must be refused by the points' depths, and RANSAC must find the right one."""
    rng = np.random.default_rng(5)
    P2 = rng.uniform([-2, -1.5, 2], [2, 1.5, 6], (150, 3))
    R = exp_so3([0.0, 0.2, 0.0])
    P1 = (P2 @ R.T) * 0.8  # the current map is at 0.8 of the loop's scale
    uv1, uv2 = _uv(P1), _uv(P2)
    P1 = P1 * rng.normal(1.0, 0.05, (len(P1), 1))
    P2 = P2 * rng.normal(1.0, 0.05, (len(P2), 1))
    one = np.ones(len(P1))
    wrong = Sim3(0.8 * 160, R, np.zeros(3))
    right = Sim3(0.8, R, np.zeros(3))
    assert sim3_inliers(wrong, P1, P2, uv1, uv2, one, one, K, max_rel_3d=1e9).mean() > 0.95  # reprojection alone
    assert sim3_inliers(wrong, P1, P2, uv1, uv2, one, one, K).sum() == 0
    assert sim3_inliers(right, P1, P2, uv1, uv2, one, one, K).mean() > 0.9
    S, _ = ransac_sim3(P1, P2, uv1, uv2, one, one, K, rng=np.random.default_rng(1))
    assert S is not None
    assert abs(S.s - 0.8) < 0.1, S.s
