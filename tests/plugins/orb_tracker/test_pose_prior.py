"""The inertial prior as weighted terms: a pose prior in the pose-only optimization and relative-pose
priors between keyframes in the local bundle adjustment (orb_tracker/optimize.py)."""

from __future__ import annotations

import numpy as np

from fusionkit.core.frames import exp_so3
from fusionkit.plugins.orb_tracker.optimize import (
    BAProblem,
    _pose_prior_terms,
    _rel_prior_terms,
    optimize_pose,
    project_points,
    solve_local_ba,
)

K = np.array([[458.0, 0.0, 367.0], [0.0, 457.0, 248.0], [0.0, 0.0, 1.0]])


def _T(phi: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = exp_so3(np.asarray(phi, float))
    T[:3, 3] = t
    return T


def _left(T: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """The optimizers' left update: R <- exp(phi) R, t <- exp(phi) t + rho."""
    dR = exp_so3(dx[3:])
    out = T.copy()
    out[:3, :3] = dR @ T[:3, :3]
    out[:3, 3] = dR @ T[:3, 3] + dx[:3]
    return out


def test_prior_jacobians_match_finite_differences() -> None:
    rng = np.random.default_rng(3)
    T_p = _T(rng.normal(size=3) * 0.3, rng.normal(size=3))
    T = _T(rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2) @ T_p
    info = np.diag(rng.uniform(1.0, 5.0, 6))

    def e_of(A: np.ndarray, B: np.ndarray) -> np.ndarray:  # the residual of A B^-1 against B_prior
        return _rel_prior_terms(np.stack([A, B]), ((0, 1, B_prior, np.eye(6)),))[1][0][5]

    H, g = _pose_prior_terms(T, T_p, info)
    # unary prior: H = J^T W J and g = J^T W e against a numeric J (the analytic one is first order in e)
    B_prior = T_p
    e0 = e_of(T, np.eye(4))
    J = np.stack([(e_of(_left(T, d), np.eye(4)) - e0) / 1e-7 for d in np.eye(6) * 1e-7], axis=1)
    assert np.allclose(H, J.T @ info @ J, atol=1e-2 * np.abs(H).max())
    assert np.allclose(g, J.T @ info @ e0, atol=1e-2 * np.abs(g).max())
    # relative prior: both poses
    Tj = _T(rng.normal(size=3) * 0.3, rng.normal(size=3))
    B_prior = _T(rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-2) @ T @ np.linalg.inv(Tj)
    _, ((_, _, Ji, Jj, _, e1),) = _rel_prior_terms(np.stack([T, Tj]), ((0, 1, B_prior, np.eye(6)),))
    Ni = np.stack([(e_of(_left(T, d), Tj) - e1) / 1e-7 for d in np.eye(6) * 1e-7], axis=1)
    Nj = np.stack([(e_of(T, _left(Tj, d)) - e1) / 1e-7 for d in np.eye(6) * 1e-7], axis=1)
    assert np.abs(Ni - Ji).max() < 5e-3 and np.abs(Nj - Jj).max() < 5e-3


def test_pose_prior_resolves_what_the_points_leave_free() -> None:
    # a narrow, distant patch of points: yaw and lateral translation are nearly confounded
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.3, 0.3, 40), rng.uniform(-0.3, 0.3, 40), rng.uniform(9.5, 10.5, 40)])
    T_true = _T(np.array([0.0, 0.05, 0.0]), np.array([0.1, 0.0, 0.0]))
    uv = project_points(T_true, X, K)[0] + rng.normal(size=(40, 2)) * 1.0
    T0 = _T(np.array([0.0, 0.06, 0.0]), np.zeros(3))
    T_free, inl = optimize_pose(T0, X, uv, np.ones(40), K)
    assert inl.sum() > 30
    same, _ = optimize_pose(T0, X, uv, np.ones(40), K, prior_T_c_w=None, prior_information=None)
    assert np.array_equal(same, T_free)  # no prior: exactly the optimization without one
    # a rotation prior at the truth (gyro-like sigma): the translation follows from the points
    info = np.diag([0.0, 0.0, 0.0, 1e8, 1e8, 1e8])
    T_pri, _ = optimize_pose(T0, X, uv, np.ones(40), K, prior_T_c_w=T_true, prior_information=info)
    err_free = np.linalg.norm(T_free[:3, 3] - T_true[:3, 3])
    err_pri = np.linalg.norm(T_pri[:3, 3] - T_true[:3, 3])
    assert err_pri < 0.2 * err_free, (err_pri, err_free)


def test_relative_prior_holds_a_keyframe_in_the_local_ba() -> None:
    rng = np.random.default_rng(1)
    X = rng.uniform([-2, -2, 4], [2, 2, 8], size=(80, 3))
    P_true = np.stack([_T(np.zeros(3), np.array([-0.1 * k, 0.0, 0.0])) for k in range(3)])
    okf, opt = np.repeat(np.arange(3), 80), np.tile(np.arange(80), 3)
    uv = np.concatenate([project_points(P_true[k], X, K)[0] for k in range(3)]) + rng.normal(size=(240, 2)) * 0.5
    P0 = P_true.copy()
    P0[2, :3, 3] += [0.02, 0.01, 0.0]
    pts0 = X + rng.normal(size=X.shape) * 0.01
    fixed = np.array([True, True, False])
    errs = []
    for rel in ((), ((2, 1, P_true[2] @ np.linalg.inv(P_true[1]), np.eye(6) * 1e8),)):
        prob = BAProblem(P0, fixed, pts0, okf, opt, uv, np.ones(240), rel)
        poses, _, ok = solve_local_ba(prob, K, max_iterations=20)
        assert ok.mean() > 0.95
        errs.append(float(np.abs(poses[2] - P_true[2]).max()))
    assert errs[1] < 0.05 * errs[0], errs
