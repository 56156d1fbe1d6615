"""Alignment and metrics on constructed trajectories with known answers."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.errors import InputError
from fusionkit.eval import DeltaSpec, EvalOptions, Poses, associate, evaluate, parse_delta, rpe_pairs, umeyama
from fusionkit.eval.align import align_posyaw
from fusionkit.io.trajectory import Trajectory


def _random_sim3(rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    return float(rng.uniform(0.3, 3.0)), Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 5, 3)


def test_umeyama_recovers_a_known_similarity() -> None:
    rng = np.random.default_rng(1)
    for _ in range(5):
        s, R, t = _random_sim3(rng)
        x = rng.normal(0, 2, (50, 3))
        y = s * x @ R.T + t
        S = umeyama(x, y, with_scale=True)
        assert S.s == pytest.approx(s, rel=1e-12)
        np.testing.assert_allclose(S.R, R, atol=1e-12)
        np.testing.assert_allclose(S.t, t, atol=1e-10)
        S1 = umeyama(x, s * x @ R.T + t, with_scale=False)
        assert S1.s == 1.0
        np.testing.assert_allclose(S1.R.T @ S1.R, np.eye(3), atol=1e-12)
        assert np.linalg.det(S1.R) == pytest.approx(1.0)


def test_umeyama_equals_evo_geometry() -> None:
    geometry = pytest.importorskip("evo.core.geometry")
    rng = np.random.default_rng(2)
    x = rng.normal(0, 1, (40, 3))
    y = 1.7 * x @ Rotation.random(random_state=rng).as_matrix().T + 0.3 + rng.normal(0, 0.05, (40, 3))
    r, t, c = geometry.umeyama_alignment(x.T, y.T, True)
    S = umeyama(x, y, with_scale=True)
    np.testing.assert_allclose(S.R, r, atol=1e-12)
    np.testing.assert_allclose(S.t, t, atol=1e-12)
    assert S.s == pytest.approx(c, abs=1e-12)


def test_umeyama_refuses_collinear_points() -> None:
    x = np.outer(np.arange(10.0), [1.0, 0.0, 0.0])
    with pytest.raises(InputError, match="degenerate"):
        umeyama(x, x + 1.0, with_scale=False)


def test_posyaw_recovers_yaw_and_translation_only() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(0, 2, (30, 3))
    yaw = 0.7
    Rz = Rotation.from_euler("z", yaw).as_matrix()
    y = x @ Rz.T + np.array([1.0, -2.0, 0.5])
    S = align_posyaw(x, y)
    np.testing.assert_allclose(S.R, Rz, atol=1e-12)
    np.testing.assert_allclose(S.apply(x), y, atol=1e-12)
    # a roll in the data is not absorbed: the vertical axis stays fixed
    R_roll = Rotation.from_euler("x", 0.3).as_matrix()
    S2 = align_posyaw(x, x @ R_roll.T)
    assert S2.R[2, 2] == 1.0


@pytest.mark.parametrize("mode", ["se3", "sim3", "posyaw", "first"])
def test_alignment_modes_remove_the_transforms_they_model(mode: str, circle: Any, transformed: Any) -> None:
    ref = circle(10.0, 50.0)
    yaw = Rotation.from_euler("z", 1.1).as_matrix()
    R = yaw if mode in ("posyaw", "first") else Rotation.from_euler("xyz", [0.2, -0.3, 1.1]).as_matrix()
    s = 0.5 if mode == "sim3" else 1.0
    # the estimate lives in another world: est = S^-1 ref
    Rinv, t = R.T, np.array([3.0, -1.0, 0.4])
    est = transformed(ref, 1.0 / s, Rinv, -(1.0 / s) * Rinv @ t)
    res = evaluate(est, ref, EvalOptions(align=mode, deltas=(DeltaSpec(1, "s"),)))
    assert res.ate.max < 1e-9
    assert res.ate_rot_deg.max < 1e-6
    assert res.rpes[0].trans.max < 1e-9
    if mode == "sim3":
        assert res.alignment.s == pytest.approx(s)
    # without alignment the same pair is far apart
    assert evaluate(est, ref, EvalOptions(align="none", deltas=())).ate.rmse > 1.0


def test_scale_error_drift_and_rpe_percent_on_a_known_scale(circle: Any, transformed: Any) -> None:
    ref = circle(20.0, 50.0)
    est = transformed(ref, 1.1, np.eye(3), np.zeros(3))  # estimate 10 % too long
    res = evaluate(est, ref, EvalOptions(align="se3", deltas=(DeltaSpec(2, "m"),)))
    assert res.sim3_scale == pytest.approx(1 / 1.1)
    assert res.scale_error_pct == pytest.approx(10.0)
    assert res.drift.path_length_m == pytest.approx(20.0, rel=1e-3)  # 20 s at 1 m/s
    # RPE of 2 m chords on the 10 % larger circle: the error is 10 % of each chord
    r = res.rpes[0]
    assert r.trans_pct_of_length == pytest.approx(10.0 * np.sum(
        np.linalg.norm(ref.p_m[r.pairs[:, 1]] - ref.p_m[r.pairs[:, 0]], axis=1)) / np.sum(r.ref_length_m), rel=1e-6)


def test_rpe_percent_is_not_blown_up_by_a_standing_start(circle: Any) -> None:
    ref = circle(10.0, 50.0)
    t = (ref.t_ns - ref.t_ns[0]) / 1e9
    still = t < 3.0  # the wearer stands for 3 s: the truth moves by micrometres (mocap noise)
    p_ref = ref.p_m.copy()
    p_ref[still] = p_ref[int(np.argmax(~still))] + 1e-9 * np.arange(int(still.sum()))[:, None]
    ref = Trajectory(ref.t_ns, p_ref, ref.quat_xyzw)
    est = Trajectory(ref.t_ns, p_ref + 0.001 * np.sin(np.arange(len(t)))[:, None], ref.quat_xyzw)  # 1 mm jitter
    r = evaluate(est, ref, EvalOptions(align="se3", deltas=(DeltaSpec(1, "s"),))).rpes[0]
    # about 1 mm of error per 1 m of path on the moving part; a mean of ratios would give ~1e8 %
    assert 0.01 < r.trans_pct_of_length < 1.0


def test_drift_of_a_constant_velocity_error(circle: Any) -> None:
    ref = circle(10.0, 50.0)
    t = (ref.t_ns - ref.t_ns[0]) / 1e9
    est = Trajectory(ref.t_ns, ref.p_m + np.outer(t, [0.02, 0.0, 0.0]), ref.quat_xyzw)
    res = evaluate(est, ref, EvalOptions(align="none", deltas=(DeltaSpec(1, "s"),)))
    assert res.drift.end_error_m == pytest.approx(0.2)
    assert res.drift.pct_of_distance == pytest.approx(0.2 / res.drift.path_length_m * 100)
    # every 1 s segment is 2 cm off
    np.testing.assert_allclose(res.rpes[0].trans_m, 0.02, atol=1e-9)
    assert len(res.rpes[0].pairs) == 10


def test_association_max_diff_offset_and_ties() -> None:
    a = np.array([0, 100, 200, 300], dtype=np.int64) * 1_000_000  # ms -> ns
    b = np.array([0, 40, 105, 190, 260, 500], dtype=np.int64) * 1_000_000
    ia, ib = associate(a, b, 0.011)
    assert ia.tolist() == [0, 1, 2] and ib.tolist() == [0, 2, 3]
    ia, ib = associate(a, b, 0.05)
    assert ia.tolist() == [0, 1, 2, 3] and ib.tolist() == [0, 2, 3, 4]  # 300 -> 260 (40 ms)
    ia, ib = associate(a, b + 50_000_000, 0.001, offset_b_s=-0.05)
    assert ia.tolist() == [0] and ib.tolist() == [0]
    # an exact tie goes to the earlier pose
    ia, ib = associate(np.array([50_000_000]), np.array([0, 100_000_000]), 0.1)
    assert ib.tolist() == [0]


def test_rpe_pairs_in_frames_seconds_and_metres(circle: Any) -> None:
    P = Poses.from_quat(circle(4.0, 10.0).t_ns, circle(4.0, 10.0).p_m, circle(4.0, 10.0).quat_xyzw)
    assert rpe_pairs(P, DeltaSpec(10, "f")).tolist() == [[0, 10], [10, 20], [20, 30], [30, 40]]
    assert rpe_pairs(P, DeltaSpec(1.0, "s")).tolist() == [[0, 10], [10, 20], [20, 30], [30, 40]]
    assert len(rpe_pairs(P, DeltaSpec(1.0, "s"), all_pairs=True)) == 31
    pairs = rpe_pairs(P, DeltaSpec(0.95, "m"))  # chords of 0.1 m steps: 10 steps make 0.95 m
    assert pairs[:2].tolist() == [[0, 10], [10, 20]]
    # all pairs by path: each pose to the one nearest 1 m further along (steps are ~0.1 m here)
    ap = rpe_pairs(P, DeltaSpec(1.0, "m"), all_pairs=True)
    assert ap[0].tolist() == [0, 10] and len(ap) == 31


@pytest.mark.parametrize("bad", ["10", "m", "-1s", "1.5f", "3 km"])
def test_parse_delta_rejects_bad_steps(bad: str) -> None:
    with pytest.raises(InputError, match="RPE delta"):
        parse_delta(bad)


def test_parse_delta_units() -> None:
    assert parse_delta("10m") == DeltaSpec(10.0, "m")
    assert parse_delta("0.5s") == DeltaSpec(0.5, "s")
    assert parse_delta("5 frames") == DeltaSpec(5.0, "f")


def test_coverage_counts_gaps_and_the_uncovered_start(circle: Any) -> None:
    ref = circle(10.0, 100.0)
    keep = ((ref.t_ns >= 1_000_000_000) & ~((ref.t_ns > 4_000_000_000) & (ref.t_ns < 6_500_000_000)))
    est = Trajectory(ref.t_ns[keep], ref.p_m[keep], ref.quat_xyzw[keep])
    res = evaluate(est, ref, EvalOptions(align="none", deltas=()))
    c = res.coverage
    assert c.span_s == pytest.approx(10.0)
    assert c.largest_gap_s == pytest.approx(2.5, abs=0.011)
    assert c.largest_gap_start_s == pytest.approx(4.0)
    assert c.fraction == pytest.approx((10.0 - 1.0 - 2.5) / 10.0, abs=0.003)
    assert len(c.gaps) == 2


def test_nees_is_three_for_consistent_covariance(circle: Any) -> None:
    rng = np.random.default_rng(5)
    ref = circle(40.0, 50.0)
    n = len(ref)
    sig = np.array([0.02, 0.05, 0.01])
    C = np.zeros((n, 6, 6))
    C[:, :3, :3] = np.diag(sig**2)
    C[:, 3:, 3:] = np.diag([1e-4] * 3)
    dth = rng.normal(0, 1e-2, (n, 3))
    est = Trajectory(ref.t_ns, ref.p_m + rng.normal(0, 1, (n, 3)) * sig,
                     (Rotation.from_quat(ref.quat_xyzw) * Rotation.from_rotvec(dth)).as_quat())
    res = evaluate(est, ref, EvalOptions(align="none", deltas=()), covariance=C)
    assert res.nees_pos is not None and res.nees_rot is not None
    assert np.mean(res.nees_pos) == pytest.approx(3.0, rel=0.05)
    assert np.mean(res.nees_rot) == pytest.approx(3.0, rel=0.05)
    # an overconfident filter (covariance 4x too small) shows NEES about 4x too large
    bad = evaluate(est, ref, EvalOptions(align="none", deltas=()), covariance=C / 4)
    assert np.mean(bad.nees_pos) == pytest.approx(12.0, rel=0.05)
    flat = evaluate(est, ref, EvalOptions(align="none", planar=True, deltas=()), covariance=C)
    assert flat.nees_dof == 2 and flat.nees_rot is None
    assert np.mean(flat.nees_pos) == pytest.approx(2.0, rel=0.05)


def test_nees_skipped_with_a_note_without_covariance(circle: Any) -> None:
    ref = circle(5.0, 20.0)
    res = evaluate(ref, ref, EvalOptions(deltas=()))
    assert res.nees_pos is None
    assert any("NEES: skipped" in n for n in res.notes)


def test_planar_mode_ignores_height_and_tilt(circle: Any) -> None:
    ref = circle(10.0, 50.0)
    tilt = Rotation.from_euler("x", 0.2)
    q_tilted = (Rotation.from_quat(ref.quat_xyzw) * tilt).as_quat()
    est = Trajectory(ref.t_ns, ref.p_m + np.array([0.0, 0.0, 3.0]), q_tilted)
    full = evaluate(est, ref, EvalOptions(align="none", deltas=()))
    flat = evaluate(est, ref, EvalOptions(align="none", planar=True, deltas=()))
    assert full.ate.rmse == pytest.approx(3.0)
    assert flat.ate.max < 1e-12 and flat.ate_rot_deg.max < 1e-6


def test_errors_for_no_overlap_and_too_few_poses(circle: Any) -> None:
    ref = circle(5.0, 20.0)
    late = Trajectory(ref.t_ns + 100_000_000_000, ref.p_m, ref.quat_xyzw)
    with pytest.raises(InputError, match="no overlapping time"):
        evaluate(late, ref)
    two = Trajectory(ref.t_ns[:2], ref.p_m[:2], ref.quat_xyzw[:2])
    with pytest.raises(InputError, match="se3 alignment needs at least 3 associated poses, got 2"):
        evaluate(two, ref)
    one = Trajectory(ref.t_ns[:1], ref.p_m[:1], ref.quat_xyzw[:1])
    with pytest.raises(InputError, match="only 1 associated pose"):
        evaluate(one, ref, EvalOptions(align="none"))
