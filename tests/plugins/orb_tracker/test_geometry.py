"""Model pieces on synthetic data with known answers: camera models, bucketing, descriptors, pose
optimization, bundle adjustment (ours against scipy's least_squares), two-view initialization."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fusionkit.core.frames import exp_so3
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import CameraConfig, OrbTrackerConfig
from fusionkit.plugins.orb_tracker.features import Features, bucket_keypoints, hamming
from fusionkit.plugins.orb_tracker.initializer import reconstruct
from fusionkit.plugins.orb_tracker.matching import match_pairs, orientation_consistent
from fusionkit.plugins.orb_tracker.node import OrbTracker
from fusionkit.plugins.orb_tracker.optimize import (
    BAProblem,
    optimize_pose,
    orthonormalize,
    project_points,
    solve_local_ba,
    solve_local_ba_scipy,
)
from fusionkit.testing import check_node_contract

K = np.array([[460.0, 0.0, 376.0], [0.0, 458.0, 240.0], [0.0, 0.0, 1.0]])


def test_contract() -> None:
    check_node_contract(OrbTracker)


@pytest.mark.parametrize("model,dist", [("pinhole", [-0.28, 0.07, 2e-4, 2e-5]),
                                        ("fisheye", [0.1, -0.02, 0.01, -0.003])])
def test_undistort_inverts_distort(model: str, dist: list[float]) -> None:
    cam = CameraModel(K, model, np.array(dist))
    rng = np.random.default_rng(0)
    ideal = rng.uniform([100, 80], [650, 400], (200, 2))
    raw = cam.distort_px(ideal)
    assert np.abs(raw - ideal).max() > 1.0  # the distortion does something
    assert np.allclose(cam.undistort_px(raw), ideal, atol=1e-3)


def test_camera_config_errors() -> None:
    with pytest.raises(ValueError, match="fisheye distortion needs 4"):
        CameraConfig(model="fisheye", intrinsics=[1, 1, 0, 0], distortion=[0.1, 0.2])
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        CameraConfig(intrinsics=[0, 1, 0, 0])
    with pytest.raises(ValueError, match="extra"):
        OrbTrackerConfig.model_validate({"n_feature": 10})


def test_bucketing_spreads_features() -> None:
    rng = np.random.default_rng(1)
    # 2000 strong corners crowd one corner of the image, 500 weak ones are spread everywhere
    crowd = rng.uniform([0, 0], [100, 100], (2000, 2))
    spread = rng.uniform([0, 0], [800, 400], (500, 2))
    xy = np.vstack([crowd, spread])
    resp = np.concatenate([rng.uniform(10, 20, 2000), rng.uniform(0, 1, 500)]).astype(np.float32)
    keep = bucket_keypoints(xy, resp, 600, 800, 400, 8, 4)
    assert len(keep) == 600 == len(np.unique(keep))
    by_strength = np.argsort(-resp)[:600]
    assert (keep >= 2000).sum() > 300  # most of the spread corners survive
    assert (by_strength >= 2000).sum() == 0  # a plain top-N would keep none of them


def test_hamming_matches_cv2() -> None:
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    ref = np.array([cv2.norm(a[i], b[i], cv2.NORM_HAMMING) for i in range(50)])
    assert np.array_equal(hamming(a, b), ref)
    q, t = match_pairs(a, np.vstack([b, a[:5]]), np.repeat(np.arange(5), 55), np.tile(np.arange(55), 5))
    assert list(q) == [0, 1, 2, 3, 4] and list(t) == [50, 51, 52, 53, 54]


def test_orientation_histogram_rejects_outliers() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 360, 100).astype(np.float32)
    b = (a + 10.0 + rng.normal(0, 1, 100)).astype(np.float32)
    b[:10] = rng.uniform(100, 300, 10)
    ok = orientation_consistent(a, b)
    assert ok[10:].mean() > 0.9 and ok[:10].sum() <= 2


def _scene(seed: int = 0, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform([-3, -2, 4], [3, 2, 10], (n, 3))
    poses = []
    for k in range(6):
        T = np.eye(4)
        T[:3, :3] = exp_so3(rng.normal(0, 0.05, 3))
        T[:3, 3] = [-0.3 * k, 0.02 * k, 0.05 * k]
        poses.append(T)
    return X, np.stack(poses)


def test_pose_optimization_with_outliers() -> None:
    X, poses = _scene()
    T_true = poses[3]
    rng = np.random.default_rng(4)
    uv, _ = project_points(T_true, X, K)
    uv += rng.normal(0, 0.5, uv.shape)
    bad = rng.choice(len(X), 60, replace=False)
    uv[bad] += rng.uniform(-80, 80, (60, 2))
    T0 = T_true.copy()
    T0[:3, 3] += [0.1, -0.05, 0.2]
    T0[:3, :3] = exp_so3([0.02, -0.03, 0.01]) @ T0[:3, :3]
    T, inl = optimize_pose(T0, X, uv, np.ones(len(X)), K)
    assert np.abs(T[:3, 3] - T_true[:3, 3]).max() < 0.01
    assert np.abs(T[:3, :3] - T_true[:3, :3]).max() < 1e-3
    assert not inl[bad].any() or inl[bad].sum() <= 3
    assert inl.sum() >= len(X) - 60 - 5


def _ba_problem() -> tuple[BAProblem, np.ndarray, np.ndarray]:
    X, poses = _scene(5, 30)
    rng = np.random.default_rng(6)
    okf, opt, uv = [], [], []
    for k in range(len(poses)):
        u, _ = project_points(poses[k], X, K)
        okf.append(np.full(len(X), k))
        opt.append(np.arange(len(X)))
        uv.append(u + rng.normal(0, 0.5, u.shape))
    p0 = poses.copy()
    for k in range(2, 6):
        p0[k, :3, 3] += rng.normal(0, 0.05, 3)
        p0[k, :3, :3] = exp_so3(rng.normal(0, 0.01, 3)) @ p0[k, :3, :3]
    fixed = np.array([True, True, False, False, False, False])
    prob = BAProblem(p0, fixed, X + rng.normal(0, 0.1, X.shape), np.concatenate(okf), np.concatenate(opt),
                     np.concatenate(uv), np.ones(len(X) * len(poses)))
    return prob, poses, X


def test_local_ba_recovers_and_agrees_with_scipy() -> None:
    prob, poses, _ = _ba_problem()
    ours_p, ours_X, ok = solve_local_ba(prob, K, max_iterations=30)
    ref_p, ref_X, _ = solve_local_ba_scipy(prob, K, max_nfev=60, sparse=False)
    assert ok.mean() > 0.95
    assert np.abs(ours_p[:, :3, 3] - poses[:, :3, 3]).max() < 0.02  # near the truth
    assert np.abs(ours_p[:, :3, 3] - ref_p[:, :3, 3]).max() < 2e-3  # and at the same minimum as scipy
    assert np.median(np.abs(ours_X - ref_X)) < 2e-3
    assert np.allclose(ours_p[:2], prob.poses[:2])  # fixed poses stay
    R = ours_p[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-9)


def test_orthonormalize() -> None:
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.3, -0.2, 0.1]) * 1.01
    R = orthonormalize(T)[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)


def _two_view(X: np.ndarray, T_2_1: np.ndarray, seed: int = 0) -> tuple[Features, Features]:
    rng = np.random.default_rng(seed)
    desc = rng.integers(0, 256, (len(X), 32), dtype=np.uint8)
    feats = []
    for T in (np.eye(4), T_2_1):
        uv, _ = project_points(T, X, K)
        uv = uv + rng.normal(0, 0.3, uv.shape)
        feats.append(Features(uv, uv, np.zeros(len(X), np.int32), np.ones(len(X), np.float32), desc))
    return feats[0], feats[1]


def test_initialization_essential_with_parallax() -> None:
    X, _ = _scene(7, 400)
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.0, 0.03, 0.0])
    T[:3, 3] = [-0.3, 0.0, -0.3]
    a, b = _two_view(X, T)
    sigma2 = 1.2 ** (2.0 * np.arange(8))
    res, reason, _ = reconstruct(a, b, CameraModel(K), sigma2)
    assert res is not None, reason
    assert res.model == "essential"
    t = res.T_cur_ref[:3, 3]
    assert np.dot(t, T[:3, 3] / np.linalg.norm(T[:3, 3])) > 0.99  # direction (unit scale)
    assert np.abs(res.T_cur_ref[:3, :3] - T[:3, :3]).max() < 1e-2  # 0.6 deg, before any refinement
    assert len(res.points_ref) > 300


def test_initialization_homography_on_a_plane() -> None:
    rng = np.random.default_rng(8)
    X = np.column_stack([rng.uniform(-3, 3, 400), rng.uniform(-2, 2, 400), np.full(400, 6.0)])
    T = np.eye(4)
    T[:3, 3] = [-0.6, 0.1, 0.0]
    a, b = _two_view(X, T, 1)
    res, reason, _ = reconstruct(a, b, CameraModel(K), 1.2 ** (2.0 * np.arange(8)))
    assert res is not None, reason
    assert res.model == "homography"
    assert np.dot(res.T_cur_ref[:3, 3], T[:3, 3] / np.linalg.norm(T[:3, 3])) > 0.98


def test_initialization_refuses_without_parallax() -> None:
    X, _ = _scene(9, 400)
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.0, 0.05, 0.0])  # a pure rotation: no parallax at all
    a, b = _two_view(X, T, 2)
    res, reason, _ = reconstruct(a, b, CameraModel(K), 1.2 ** (2.0 * np.arange(8)))
    assert res is None
    assert "parallax" in reason or "triangulate" in reason or "ambiguous" in reason, reason
