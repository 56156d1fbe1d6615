"""Monocular initialization: homography and essential-matrix hypotheses scored, the better one kept.

Following ORB-SLAM's recipe: both models are fitted by RANSAC (cv2) on the matches between a reference
frame and the current one and scored by symmetric transfer errors under chi-square gates (homography
5.991, epipolar 3.841 px^2).  ``R_H = S_H / (S_H + S_F)`` above 0.45 selects the homography (planar or
low-parallax scenes).  The chosen motion triangulates the matches; a point is kept only when it lies in
front of both cameras, reprojects within the gate and sees enough parallax.  Too few points or too
little parallax is reported as a reason and the caller tries again on the next frame.

Parallax pre-check (before any model is fitted): while the wearer stands still every match stays in
place, and fitting, decomposing and triangulating two models on every frame of a still start is most
of the initializer's cost.  The median angle between the two views' rays of the matches (undistorted
bearings, no rotation compensated) is compared with ``precheck_fraction * min_parallax_deg``; below it
the frame is reported as "not enough parallax" at once.  The angle is not compensated for rotation on
purpose: a rotation-compensated residual is a lower bound of the parallax that can fall to a tenth of it
(a plane seen across a sideways step: the best rotation absorbs most of the flow, and the homography
still recovers the motion), whereas the raw angle stayed above a quarter of the median parallax even for
a pan chosen to cancel a sideways step, in a simulation of random scenes and motions with a median
parallax of 1-3 deg (raw / parallax: minimum 0.25, 1st percentile 0.63).  The default fraction, 0.2,
is below that, so a frame that could pass the parallax test is not held back.

Matching the two frames in their 100 px windows costs more than the models on a still frame, so the
pre-check first looks for keypoints that have not moved (:func:`count_in_place`): a current keypoint
with a reference keypoint of a neighbouring octave and a close descriptor within ``f * angle`` pixels
(then their rays are less than ``angle`` apart, the pixel-to-angle rate being at most ``1 / f``).
When more than half of the keypoints of the smaller frame are in place, the median ray angle of any
one-to-one match set is very likely below the threshold, and the frame is refused without matching;
otherwise the frames are matched and the angle is checked on the matches, and the result is exactly
that of a reconstruction without the pre-check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.features import Features, hamming
from fusionkit.plugins.orb_tracker.matching import match_pairs
from fusionkit.plugins.orb_tracker.optimize import triangulate

__all__ = ["InitResult", "count_in_place", "match_for_init", "median_ray_angle_deg", "reconstruct", "score_models"]

Arr = NDArray[Any]
CHI2_1DOF = 3.841
CHI2_2DOF = 5.991


@dataclass
class InitResult:
    """A successful two-view reconstruction: ``T_cur_ref`` and points (reference camera frame)."""

    T_cur_ref: Arr
    idx_ref: NDArray[np.intp]
    idx_cur: NDArray[np.intp]
    points_ref: Arr
    model: str
    parallax_deg: float


def match_for_init(ref: Features, cur: Features, window_px: float = 100.0) -> tuple[NDArray[np.intp],
                                                                                     NDArray[np.intp]]:
    """Matches between two frames: same octave +-1, within ``window_px`` of the same place, ratio 0.9."""
    if len(ref) < 8 or len(cur) < 8:
        z = np.zeros(0, dtype=np.intp)
        return z, z
    # candidate pairs within the window (k-d trees, not the dense N x N distances)
    pairs = cKDTree(ref.un).sparse_distance_matrix(cKDTree(cur.un), window_px, output_type="ndarray")
    qi, ti = pairs["i"].astype(np.intp), pairs["j"].astype(np.intp)
    keep = (pairs["v"] < window_px) & (np.abs(ref.octave[qi] - cur.octave[ti]) <= 1)
    return match_pairs(ref.desc, cur.desc, qi[keep], ti[keep], ratio=0.9, max_dist=50)


def median_ray_angle_deg(xn1: Arr, xn2: Arr) -> float:
    """Median angle, degrees, between the rays ``(x, y, 1)`` of matched normalized points in two views.

    The rotation between the views is not compensated: the angle is zero only when the camera neither
    turned nor moved (up to the keypoints' noise), and it is the parallax's pre-check (module docstring).
    """
    if len(xn1) == 0:
        return 0.0
    b1 = np.column_stack([xn1, np.ones(len(xn1))])
    b2 = np.column_stack([xn2, np.ones(len(xn2))])
    # atan2(|b1 x b2|, b1 . b2): accurate for the small angles of a still camera, unlike arccos
    ang = np.arctan2(np.linalg.norm(np.cross(b1, b2), axis=1), (b1 * b2).sum(1))
    return float(np.degrees(np.median(ang)))


def count_in_place(ref: Features, cur: Features, radius_px: float, max_dist: int = 50) -> int:
    """Keypoints of ``cur`` whose nearest ``ref`` keypoint (undistorted pixels) is within ``radius_px``, of
    the same octave +-1 and within ``max_dist`` bits of its descriptor: matches that have not moved."""
    if len(ref) == 0 or len(cur) == 0:
        return 0
    d, j = cKDTree(ref.un).query(cur.un, k=1, distance_upper_bound=radius_px)
    near = np.flatnonzero(np.isfinite(d))
    j = j[near]
    ok = (np.abs(ref.octave[j] - cur.octave[near]) <= 1) & (hamming(ref.desc[j], cur.desc[near]) <= max_dist)
    return int(ok.sum())


def _homography_errors(H: Arr, x1: Arr, x2: Arr) -> tuple[Arr, Arr]:
    """Squared transfer errors x1 -> x2 and x2 -> x1 (pixels^2)."""
    def transfer(M: Arr, a: Arr) -> Arr:
        ah = np.hstack([a, np.ones((len(a), 1))]) @ M.T
        return ah[:, :2] / np.where(np.abs(ah[:, 2:]) > 1e-12, ah[:, 2:], 1e-12)

    Hinv = np.linalg.inv(H)
    return ((transfer(H, x1) - x2) ** 2).sum(1), ((transfer(Hinv, x2) - x1) ** 2).sum(1)


def _epipolar_errors(F: Arr, x1: Arr, x2: Arr) -> tuple[Arr, Arr]:
    """Squared distances of x2 to the epipolar line F x1, and of x1 to F^T x2 (pixels^2)."""
    h1 = np.hstack([x1, np.ones((len(x1), 1))])
    h2 = np.hstack([x2, np.ones((len(x2), 1))])
    l2 = h1 @ F.T
    l1 = h2 @ F
    num = (h2 * l2).sum(1) ** 2
    return num / np.maximum((l2[:, :2] ** 2).sum(1), 1e-12), num / np.maximum((l1[:, :2] ** 2).sum(1), 1e-12)


def score_models(H: Arr, F: Arr, x1: Arr, x2: Arr, sigma2: Arr) -> tuple[float, float]:
    """ORB-SLAM's scores: sum over gated correspondences of (gate - error / sigma^2), both directions."""
    e12, e21 = _homography_errors(H, x1, x2)
    sh = (np.where(e12 / sigma2 < CHI2_2DOF, CHI2_2DOF - e12 / sigma2, 0.0)
          + np.where(e21 / sigma2 < CHI2_2DOF, CHI2_2DOF - e21 / sigma2, 0.0)).sum()
    f12, f21 = _epipolar_errors(F, x1, x2)
    # epipolar gate is 1-dof but scored against the 2-dof threshold so both scores compare
    sf = (np.where(f12 / sigma2 < CHI2_1DOF, CHI2_2DOF - f12 / sigma2, 0.0)
          + np.where(f21 / sigma2 < CHI2_1DOF, CHI2_2DOF - f21 / sigma2, 0.0)).sum()
    return float(sh), float(sf)


def _check_motion(R: Arr, t: Arr, xn1: Arr, xn2: Arr, K: Arr, sigma2: Arr,
                  min_parallax_cos: float) -> tuple[NDArray[np.bool_], Arr, float]:
    """Triangulate under ``T_2_1 = [R | t]``; keep points in front, within the gate, with parallax."""
    T1 = np.eye(4)
    T2 = np.eye(4)
    T2[:3, :3], T2[:3, 3] = R, t.ravel()
    X = triangulate(T1, T2, xn1, xn2)
    X2 = X @ R.T + t.ravel()
    finite = np.all(np.isfinite(X), axis=1)
    c2 = -R.T @ t.ravel()  # second camera centre in frame 1
    n1 = X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)
    v2 = X - c2
    n2 = v2 / np.maximum(np.linalg.norm(v2, axis=1, keepdims=True), 1e-12)
    cos_par = (n1 * n2).sum(1)
    f = np.array([K[0, 0], K[1, 1]])
    z1 = np.where(np.abs(X[:, 2]) > 1e-9, X[:, 2], 1e-9)
    z2 = np.where(np.abs(X2[:, 2]) > 1e-9, X2[:, 2], 1e-9)
    e1 = (((X[:, :2] / z1[:, None] - xn1) * f) ** 2).sum(1)
    e2 = (((X2[:, :2] / z2[:, None] - xn2) * f) ** 2).sum(1)
    good = finite & (X[:, 2] > 0) & (X2[:, 2] > 0) & (e1 < 4 * sigma2) & (e2 < 4 * sigma2)
    good &= cos_par < min_parallax_cos
    par = np.degrees(np.arccos(np.clip(np.median(cos_par[good]), -1, 1))) if good.any() else 0.0
    return good, X, float(par)


def reconstruct(ref: Features, cur: Features, camera: CameraModel, level_sigma2: Arr, *,
                min_points: int = 80, min_parallax_deg: float = 1.0,
                precheck_fraction: float = 0.2) -> tuple[InitResult | None, str, int]:
    """Try to initialize from two frames; returns (result or None, reason, number of matches).

    ``precheck_fraction``: no model is fitted while the matches' median ray angle is below this fraction
    of ``min_parallax_deg``, and the frames are not even matched while most keypoints stay in place (the
    parallax pre-check of the module docstring); 0 turns the pre-check off.  On a frame refused before
    matching, the number returned is the count of keypoints in place.
    """
    threshold_deg = precheck_fraction * min_parallax_deg
    if precheck_fraction > 0:
        radius = min(float(camera.K[0, 0]), float(camera.K[1, 1])) * np.radians(threshold_deg)
        still = count_in_place(ref, cur, radius)
        if still >= max(min_points, 8) and 2 * still > min(len(ref), len(cur)):
            return None, (f"not enough parallax ({still} of {min(len(ref), len(cur))} keypoints within "
                          f"{radius:.2f} px of the reference's, before matching)"), still
    i1, i2 = match_for_init(ref, cur)
    n = len(i1)
    if n < max(min_points, 8):
        return None, f"only {n} matches to the reference frame", n
    p1, p2 = ref.un[i1], cur.un[i2]
    xn1, xn2 = camera.normalized(p1), camera.normalized(p2)
    if precheck_fraction > 0:
        angle = median_ray_angle_deg(xn1, xn2)
        if angle < threshold_deg:
            return None, (f"not enough parallax (median ray angle {angle:.3f} deg < {threshold_deg:.3f} deg, "
                          "before fitting a model)"), n
    K = camera.K
    sigma2 = level_sigma2[np.minimum(ref.octave[i1], len(level_sigma2) - 1)]
    try:
        H, _ = cv2.findHomography(p1, p2, cv2.RANSAC, 2.0 * np.sqrt(CHI2_2DOF), maxIters=400)
        E, _ = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, np.sqrt(CHI2_1DOF))
    except cv2.error:  # degenerate input (e.g. no motion at all: every match in place)
        return None, "degenerate matches (no motion?)", n
    if E is None or H is None:
        return None, "no model fits the matches", n
    E = E[:3]
    Kinv = np.linalg.inv(K)
    F = Kinv.T @ E @ Kinv
    sh, sf = score_models(H, F, p1, p2, sigma2)
    rh = sh / max(sh + sf, 1e-9)
    min_cos = float(np.cos(np.radians(min_parallax_deg * 0.1)))  # per-point gate; the median is checked below
    preferred = "homography" if rh > 0.45 else "essential"
    R1, R2, te = cv2.decomposeEssentialMat(E)
    te = te.ravel()
    hyps: dict[str, list[tuple[Arr, Arr]]] = {"essential": [(R1, te), (R1, -te), (R2, te), (R2, -te)]}
    _, Rs, ts, normals = cv2.decomposeHomographyMat(H, K)
    try:  # keep the solutions whose plane is in front of the camera for the reference points
        keep = cv2.filterHomographyDecompByVisibleRefpoints(Rs, normals, p1.reshape(-1, 1, 2),
                                                            p2.reshape(-1, 1, 2))
        keep_idx = [int(i) for i in np.asarray(keep).ravel()] if keep is not None else list(range(len(Rs)))
    except cv2.error:
        keep_idx = list(range(len(Rs)))
    hyps["homography"] = [(np.asarray(Rs[i]), np.asarray(ts[i]).ravel()) for i in keep_idx]
    reasons = []
    chosen = None
    for model in (preferred, "essential" if preferred == "homography" else "homography"):
        results = []
        for R, t in hyps[model]:
            tn = t / max(float(np.linalg.norm(t)), 1e-12)
            good, X, par = _check_motion(R, tn, xn1, xn2, K, sigma2, min_cos)
            results.append((int(good.sum()), par, R, tn, good, X))
        results.sort(key=lambda r: -r[0])
        if not results or results[0][0] < min_points:
            reasons.append(f"{model}: only {results[0][0] if results else 0} of {n} matches triangulate")
        elif len(results) > 1 and results[1][0] > 0.7 * results[0][0]:
            reasons.append(f"{model}: ambiguous motion ({results[0][0]} vs {results[1][0]} points)")
        elif results[0][1] < min_parallax_deg:  # the other model sees the same points: no more parallax
            return None, f"not enough parallax ({results[0][1]:.2f} deg < {min_parallax_deg} deg)", n
        else:
            chosen = model
            best = results[0]
            break
    if chosen is None:
        return None, "; ".join(reasons), n
    model = chosen
    _, par, R, tn, good, X = best
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tn
    return InitResult(T, i1[good], i2[good], X[good], model, par), "ok", n
