"""The initializer's parallax pre-check: still frames are refused before any model is fitted, moving
frames reconstruct exactly as without it, and the raw ray angle bounds the parallax as documented."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.core.frames import exp_so3
from fusionkit.plugins.orb_tracker import initializer
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.features import Features
from fusionkit.plugins.orb_tracker.initializer import count_in_place, median_ray_angle_deg, reconstruct

K = np.array([[458.0, 0.0, 367.0], [0.0, 457.0, 248.0], [0.0, 0.0, 1.0]])
SIGMA2 = 1.2 ** (2.0 * np.arange(8))


def _views(X: np.ndarray, T_2_1: np.ndarray, noise_px: float, seed: int) -> tuple[Features, Features]:
    rng = np.random.default_rng(seed)
    desc = rng.integers(0, 256, (len(X), 32), dtype=np.uint8)
    out = []
    for T in (np.eye(4), T_2_1):
        Xc = X @ T[:3, :3].T + T[:3, 3]
        uv = Xc[:, :2] / Xc[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2] + rng.normal(0, noise_px, (len(X), 2))
        out.append(Features(uv, uv, np.zeros(len(X), np.int32), np.ones(len(X), np.float32), desc))
    return out[0], out[1]


def _scene(seed: int, n: int = 400) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-3, -2, 3], [3, 2, 10], (n, 3))


def test_median_ray_angle_is_the_angle_between_the_rays() -> None:
    xn = np.column_stack([np.linspace(-0.7, 0.7, 51), np.zeros(51)])
    assert median_ray_angle_deg(xn, xn) == 0.0
    R = exp_so3([0.0, np.radians(0.5), 0.0])  # a turn about the camera's y axis: rays in y = 0 turn by 0.5 deg
    b = np.column_stack([xn, np.ones(51)]) @ R.T
    assert median_ray_angle_deg(xn, b[:, :2] / b[:, 2:]) == pytest.approx(0.5, abs=1e-9)
    assert median_ray_angle_deg(np.zeros((0, 2)), np.zeros((0, 2))) == 0.0


def _count_calls(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Counts the initializer's calls of the matcher and of the essential-matrix fit (the real ones run)."""
    calls = {"match": 0, "fit": 0}
    match, fit = initializer.match_for_init, initializer.cv2.findEssentialMat

    def counted_match(*a: object, **k: object) -> object:
        calls["match"] += 1
        return match(*a, **k)  # type: ignore[arg-type]

    def counted_fit(*a: object, **k: object) -> object:
        calls["fit"] += 1
        return fit(*a, **k)

    monkeypatch.setattr(initializer, "match_for_init", counted_match)
    monkeypatch.setattr(initializer.cv2, "findEssentialMat", counted_fit)
    return calls


def _with_clutter(f: Features, n: int, seed: int) -> Features:
    """Frame ``f`` plus ``n`` keypoints seen only in it (random places and descriptors)."""
    rng = np.random.default_rng(seed)
    uv = np.vstack([f.un, rng.uniform([0, 0], [752, 480], (n, 2))])
    desc = np.vstack([f.desc, rng.integers(0, 256, (n, 32), dtype=np.uint8)])
    return Features(uv, uv, np.zeros(len(uv), np.int32), np.ones(len(uv), np.float32), desc)


def test_still_frames_are_refused_before_matching(monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = _views(_scene(1), np.eye(4), 0.3, 1)  # standing still: keypoint noise only
    calls = _count_calls(monkeypatch)
    res, reason, n = reconstruct(a, b, CameraModel(K), SIGMA2)
    assert res is None and 300 < n <= 400  # the keypoints in place
    assert reason.startswith("not enough parallax") and "before matching" in reason, reason
    assert calls == {"match": 0, "fit": 0}
    # with the pre-check off the same frames are matched and go through the models (and still fail)
    res, reason, n = reconstruct(a, b, CameraModel(K), SIGMA2, precheck_fraction=0.0)
    assert res is None and n == 400 and "before" not in reason
    assert calls == {"match": 1, "fit": 1}


def test_still_frames_with_clutter_are_matched_and_refused_before_fitting(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fewer than half the keypoints in place (each frame has 500 of its own): matched, then the median
    ray angle of the 400 matches refuses the frame before a model is fitted."""
    a, b = _views(_scene(1), np.eye(4), 0.3, 1)
    a, b = _with_clutter(a, 500, 11), _with_clutter(b, 500, 12)
    calls = _count_calls(monkeypatch)
    res, reason, n = reconstruct(a, b, CameraModel(K), SIGMA2)
    assert res is None and 380 <= n <= 420
    assert reason.startswith("not enough parallax") and "before fitting a model" in reason, reason
    assert calls == {"match": 1, "fit": 0}


def test_the_threshold_scales_with_min_parallax() -> None:
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.0, np.radians(0.3), 0.0])  # a 0.3 deg head turn while standing
    a, b = _views(_scene(2), T, 0.1, 2)
    _, reason, _ = reconstruct(a, b, CameraModel(K), SIGMA2)  # 0.3 deg > 0.2 x 1 deg: the models are fitted
    assert "before" not in reason
    _, reason, _ = reconstruct(a, b, CameraModel(K), SIGMA2, min_parallax_deg=2.0)  # 0.3 < 0.4 deg
    assert reason.startswith("not enough parallax") and "before" in reason, reason


def test_count_in_place() -> None:
    a, b = _views(_scene(6), np.eye(4), 0.0, 6)
    assert count_in_place(a, b, 0.5) == 400
    moved = b.un + np.array([2.0, 0.0])
    shifted = Features(moved, moved, b.octave, b.response, b.desc)
    assert count_in_place(a, shifted, 1.5) == 0  # moved farther than the radius
    assert count_in_place(a, shifted, 2.5) >= 390  # (the nearest keypoint is now and then another one)
    flipped = Features(b.un, b.un, b.octave, b.response, 255 - b.desc)
    assert count_in_place(a, flipped, 0.5) == 0  # another descriptor in the same place
    far = Features(b.un, b.un, b.octave + 2, b.response, b.desc)
    assert count_in_place(a, far, 0.5) == 0  # two octaves apart
    assert count_in_place(Features.empty(), b, 1.0) == 0


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_moving_frames_reconstruct_as_without_the_precheck(seed: int) -> None:
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.0, 0.03, 0.01])
    T[:3, 3] = [-0.3, 0.02, -0.25]
    a, b = _views(_scene(seed), T, 0.3, seed)
    on = reconstruct(a, b, CameraModel(K), SIGMA2)
    off = reconstruct(a, b, CameraModel(K), SIGMA2, precheck_fraction=0.0)
    assert on[0] is not None, on[1]
    assert off[0] is not None
    assert on[1:] == off[1:]
    np.testing.assert_array_equal(on[0].T_cur_ref, off[0].T_cur_ref)
    np.testing.assert_array_equal(on[0].idx_cur, off[0].idx_cur)


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(b.T @ a)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def test_raw_ray_angle_stays_above_the_precheck_for_enough_parallax() -> None:
    """The module docstring's claim, on seeded random scenes and motions with a median parallax of 1-3 deg
    (half of them a pan chosen to cancel a sideways step at the median depth): the raw median ray angle
    stays above 0.2 x the parallax; a rotation-compensated residual does not (it falls below 0.2 on planes)."""
    rng = np.random.default_rng(0)
    cam = CameraModel(K)
    raw_ratio, comp_ratio = [], []
    while len(raw_ratio) < 400:
        u, v = rng.uniform(0, 752, 300), rng.uniform(0, 480, 300)
        Z = np.full(300, rng.uniform(1, 10)) if rng.random() < 0.4 else rng.uniform(1, 10, 300)
        X = np.column_stack([cam.normalized(np.column_stack([u, v])) * Z[:, None], Z])
        sideways = rng.random() < 0.5
        tdir = np.array([1.0, *rng.normal(0, 0.2, 2)]) if sideways else rng.normal(size=3)
        c2 = tdir / np.linalg.norm(tdir) * rng.uniform(0.005, 0.5)
        zm = float(np.median(Z))
        rv = (np.array([0.0, -np.arctan2(c2[0], zm), np.arctan2(c2[1], zm)]) * rng.uniform(0.5, 1.2) if sideways
              else rng.normal(size=3) * rng.uniform(0, 0.1))
        X2 = (X - c2) @ exp_so3(rv).T
        ok = X2[:, 2] > 0.1
        a, b = X[ok], X[ok] - c2
        par = np.degrees(np.arccos(np.clip((a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1),
                                           -1, 1)))
        if not 1.0 <= np.median(par) <= 3.0:
            continue
        xn1, xn2 = X[ok, :2] / X[ok, 2:], X2[ok, :2] / X2[ok, 2:]
        raw_ratio.append(median_ray_angle_deg(xn1, xn2) / np.median(par))
        n1 = a / np.linalg.norm(a, axis=1, keepdims=True)
        n2 = X2[ok] / np.linalg.norm(X2[ok], axis=1, keepdims=True)
        r = np.degrees(np.arccos(np.clip((n1 @ _kabsch(n1, n2).T * n2).sum(1), -1, 1)))
        comp_ratio.append(np.median(r) / np.median(par))
    assert min(raw_ratio) > 0.2
    assert min(comp_ratio) < 0.2
