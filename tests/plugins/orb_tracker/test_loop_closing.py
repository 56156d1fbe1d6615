"""Loop closing on a short synthetic loop: a map built as a drifting monocular SLAM would build it.

Landmarks on the wall and floor of a round room each carry an ORB-like descriptor (seen again with a few bits
flipped).  Keyframes walk 1.15 laps of a circle, looking out.  Their estimated poses drift in yaw,
position and scale with time; a point is created by the first keyframe that sees it, in that
keyframe's drifted frame, so the second lap re-creates duplicates of the first lap's points instead of
finding them (what an uncorrected tracker does).  The loop closer must recognise the place, verify a
Sim3, fuse the duplicates and pull the keyframe trajectory back onto the truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.core.frames import Sim3, exp_so3, inv_se3
from fusionkit.eval.align import umeyama
from fusionkit.plugins.orb_tracker.culling import cull_keyframes
from fusionkit.plugins.orb_tracker.features import Features
from fusionkit.plugins.orb_tracker.loop_closing import LoopCloser
from fusionkit.plugins.orb_tracker.posegraph import se3_from_sim3, sim3_from_se3
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap
from fusionkit.plugins.orb_tracker.vocabulary import KeyframeDatabase, default_vocabulary

K = np.array([[450.0, 0, 376], [0, 450.0, 240], [0, 0, 1]])
W, H = 752, 480


class FakeCamera:
    """The little of CameraModel the loop closer uses."""

    def __init__(self) -> None:
        self.K = K


def _look_out(theta: float, radius: float) -> np.ndarray:
    """T_w_c of a camera on a circle at angle theta, optical axis pointing away from the centre."""
    c = np.array([radius * np.cos(theta), radius * np.sin(theta), 1.6])
    z = np.array([np.cos(theta), np.sin(theta), -0.35])  # looking out and a little down
    z /= np.linalg.norm(z)
    down = np.array([0.0, 0.0, -1.0])
    y = down - (down @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = c
    return T


def synthetic_loop(n_kf: int = 70, laps: float = 1.15, drift: bool = True,
                   seed: int = 0) -> tuple[SlamMap, list[np.ndarray], np.ndarray]:
    """A drifted map; returns (map, true T_w_c of each keyframe, true landmark positions)."""
    rng = np.random.default_rng(seed)
    n_lm = 5000
    ang = rng.uniform(0, 2 * np.pi, n_lm)
    lm = np.stack([4.0 * np.cos(ang), 4.0 * np.sin(ang), rng.uniform(0.2, 3.0, n_lm)], axis=1)
    floor = rng.random(n_lm) < 0.4  # the floor of the round room
    r = 4.0 * np.sqrt(rng.uniform(0.05, 1.0, n_lm))
    lm[floor] = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(n_lm)], axis=1)[floor]
    lm_desc = rng.integers(0, 256, (n_lm, 32), dtype=np.uint8)
    smap = SlamMap()
    truth: list[np.ndarray] = []
    point_of: dict[int, int] = {}  # landmark -> current map point (recreated after a lap)
    born: dict[int, int] = {}  # landmark -> keyframe index that created its current point
    for k in range(n_kf):
        theta = 2 * np.pi * laps * k / (n_kf - 1)
        T_w_c = _look_out(theta, 1.5)
        truth.append(T_w_c)
        # drift: S_est_true grows with the keyframe index (yaw, position and scale)
        f = k / (n_kf - 1) if drift else 0.0
        D = Sim3(1.0 + 0.15 * f, exp_so3([0, 0, 0.12 * f]), np.array([0.3 * f, -0.2 * f, 0.05 * f]))
        T_c_w_est = se3_from_sim3(sim3_from_se3(inv_se3(T_w_c)) @ D.inverse())
        X_c = lm @ inv_se3(T_w_c)[:3, :3].T + inv_se3(T_w_c)[:3, 3]
        z = X_c[:, 2]
        uv = X_c[:, :2] / np.maximum(z, 1e-9)[:, None] * 450.0 + np.array([376.0, 240.0])
        seen = np.flatnonzero((z > 0.3) & (uv[:, 0] > 5) & (uv[:, 0] < W - 5) & (uv[:, 1] > 5) & (uv[:, 1] < H - 5))
        seen = seen[rng.permutation(len(seen))[:600]]
        un = uv[seen] + rng.normal(0, 0.5, (len(seen), 2))
        desc = lm_desc[seen].copy()
        flip = rng.integers(0, 32, (len(seen), 3))
        for j in range(3):
            desc[np.arange(len(seen)), flip[:, j]] ^= np.uint8(1 << int(rng.integers(8)))
        # the pyramid level an ORB detector finds a corner at: coarser when the surface is nearer
        octave = np.clip(np.round(np.log(6.0 / z[seen]) / np.log(1.2)), 0, 7).astype(np.int32)
        feats = Features(un.copy(), un, octave, np.ones(len(seen), np.float32), desc, np.zeros(len(seen), np.float32))
        kf = Keyframe(smap.new_keyframe_id(), int(k * 0.5e9), T_c_w_est, feats, -np.ones(len(seen), dtype=np.int64))
        smap.add_keyframe(kf)
        new_idx = []
        for i, l in enumerate(seen.tolist()):
            p = point_of.get(l)
            if p is not None and k - born[l] < 25:  # recently made: tracked and matched
                kf.point_ids[i] = p
            else:
                new_idx.append(i)
        if new_idx:
            ni = np.asarray(new_idx)
            X_est = D.apply(lm[seen[ni]])
            ids = np.arange(smap.n, smap.n + len(ni))
            smap._grow(smap.n + len(ni))
            smap.pos[ids] = X_est
            smap.desc[ids] = desc[ni]
            smap.valid[ids] = True
            smap.visible[ids] = 1
            smap.found[ids] = 1
            smap.first_kf[ids] = kf.id
            smap.ref_dist[ids] = np.linalg.norm(lm[seen[ni]] - T_w_c[:3, 3], axis=1) * D.s
            smap.ref_octave[ids] = octave[ni]
            smap.obs.extend({} for _ in ids)
            smap.n += len(ni)
            kf.point_ids[ni] = ids
            for l, pid in zip(seen[ni].tolist(), ids.tolist(), strict=True):
                point_of[l] = pid
                born[l] = k
        smap.add_observations(kf)
    for kf in smap.keyframes.values():
        smap.covisible(kf, 1)
    return smap, truth, lm


def _kf_ate(smap: SlamMap, truth: list[np.ndarray]) -> float:
    kfs = sorted(smap.good_keyframes(), key=lambda k: k.id)
    est = np.array([inv_se3(k.T_c_w)[:3, 3] for k in kfs])
    ref = np.array([truth[k.id][:3, 3] for k in kfs])
    S = umeyama(est, ref, with_scale=True)
    return float(np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean()))


@pytest.fixture(scope="module")
def closed() -> tuple[SlamMap, list[np.ndarray], LoopCloser, float]:
    smap, truth, _ = synthetic_loop()
    before = _kf_ate(smap, truth)
    db = KeyframeDatabase(default_vocabulary())
    closer = LoopCloser(smap, FakeCamera(), np.ones(8), db)  # type: ignore[arg-type]
    for kf in sorted(smap.keyframes.values(), key=lambda k: k.id):
        closer.process(kf)
    return smap, truth, closer, before


def test_loop_is_detected_on_the_second_lap(closed: tuple[SlamMap, list[np.ndarray], LoopCloser, float]) -> None:
    smap, _, closer, _ = closed
    assert closer.loops, closer.stats
    cur, loop, _ = closer.loops[0]
    n = len(smap.keyframes)
    assert cur >= int(0.75 * (n - 1))  # a full lap is keyframe 61 of 70; the view overlaps the start earlier
    assert loop <= 0.2 * n  # the place of the first lap's start
    assert closer.stats["loop_fused_points"] > 100


def test_loop_correction_removes_the_drift(closed: tuple[SlamMap, list[np.ndarray], LoopCloser, float]) -> None:
    smap, truth, _, before = closed
    after = _kf_ate(smap, truth)
    assert before > 0.08
    assert after < 0.35 * before, (before, after)


def test_no_loop_without_revisit() -> None:
    smap, _, _ = synthetic_loop(n_kf=40, laps=0.8)
    closer = LoopCloser(smap, FakeCamera(), np.ones(8), KeyframeDatabase(default_vocabulary()))  # type: ignore[arg-type]
    for kf in sorted(smap.keyframes.values(), key=lambda k: k.id):
        closer.process(kf)
    assert closer.loops == []


def test_keyframe_culling_takes_out_redundant_keyframes() -> None:
    smap, _, _ = synthetic_loop(n_kf=60, laps=0.5, drift=False)
    first = min(smap.keyframes)
    # a duplicate of keyframe 10 seeing exactly its points is redundant; keyframe 10 itself is not yet
    n_before = len(smap.good_keyframes())
    total = 0
    for kf in sorted(smap.good_keyframes(), key=lambda k: k.id):
        total += cull_keyframes(smap, kf, 0.9)
    assert smap.keyframes[first].bad is False
    kept = smap.good_keyframes()
    assert 0 < total < n_before
    assert len(kept) == n_before - total
    for kf in smap.keyframes.values():
        if kf.bad:
            assert not np.any(kf.point_ids >= 0)
            assert all(kf.id not in smap.obs[p] for p in range(smap.n) if smap.valid[p])


def test_global_ba_after_the_loop_removes_what_the_pose_graph_leaves() -> None:
    """The pose graph moves keyframes as rigid bodies; a global BA on the fused map (ORB-SLAM runs one
    after each loop) then fits every keyframe and point to the observations (here exact up to 0.5 px)."""
    smap, truth, _ = synthetic_loop()
    before = _kf_ate(smap, truth)
    closer = LoopCloser(smap, FakeCamera(), np.ones(8), KeyframeDatabase(default_vocabulary()),  # type: ignore[arg-type]
                        global_ba_iterations=10)
    for kf in sorted(smap.keyframes.values(), key=lambda k: k.id):
        closer.process(kf)
    after = _kf_ate(smap, truth)
    assert closer.stats.get("global_ba", 0) == len(closer.loops) >= 1
    # the pose graph alone leaves about 0.026 m here (test above: < 0.35 x 0.124 m)
    assert after < 0.05 * before, (before, after)


def test_global_ba_merge_carries_a_keyframe_and_points_made_meanwhile() -> None:
    """Thread mode solves a snapshot while mapping goes on.  A keyframe made after the snapshot follows
    its parent (most covisible) keyframe, and a point it made follows it: both keep where they are
    relative to that keyframe (translation scaled with the map), while the snapshot's keyframes and
    points take the optimised values."""
    from fusionkit.plugins.orb_tracker.global_ba import merge_global_ba, solve_global_ba, take_snapshot

    smap, _, _ = synthetic_loop(n_kf=40, laps=0.6)  # drifted: the global BA moves the newest keyframes
    sig2 = np.ones(8)
    snap = take_snapshot(smap, sig2)
    assert snap is not None and len(snap.kf_ids) == 40
    parent = smap.keyframes[39]
    # made "during" the global BA: a keyframe 5 cm ahead of keyframe 39, and 50 points it triangulated
    T_new = np.eye(4)
    T_new[2, 3] = -0.05
    T_n = T_new @ parent.T_c_w
    feats = parent.feats
    kf = Keyframe(smap.new_keyframe_id(), parent.t_ns + 100_000_000, T_n.copy(), feats,
                  -np.ones(len(feats), dtype=np.int64))
    smap.add_keyframe(kf)
    kf.covis = {39: 200, 38: 120}
    rng = np.random.default_rng(3)
    Xc = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-0.6, 0.6, 50), rng.uniform(2, 4, 50)])
    X_w = (Xc - T_n[:3, 3]) @ T_n[:3, :3]
    n0 = smap.n
    smap._grow(n0 + 50)
    ids = np.arange(n0, n0 + 50)
    smap.pos[ids] = X_w
    smap.valid[ids] = True
    smap.first_kf[ids] = kf.id
    smap.obs.extend({kf.id: i} for i in range(50))
    smap.n += 50
    kf.point_ids[:50] = ids
    T39_before = parent.T_c_w.copy()
    sol = solve_global_ba(snap.prob, K, max_iterations=5)
    st = merge_global_ba(smap, snap, sol)
    assert st.keyframes == 40 and st.new_keyframes == 1 and st.new_points == 50
    # keyframe 39 took its optimised pose and moved: the test is not trivial
    assert np.allclose(parent.T_c_w, sol.poses[39])
    moved = np.linalg.norm(inv_se3(parent.T_c_w)[:3, 3] - inv_se3(T39_before)[:3, 3])
    assert moved > 0.02, moved
    # the new keyframe kept its pose relative to keyframe 39 (rotation exactly, translation scaled)
    rel_before = T_n @ inv_se3(T39_before)
    rel_after = kf.T_c_w @ inv_se3(parent.T_c_w)
    assert np.allclose(rel_after[:3, :3], rel_before[:3, :3], atol=1e-9)
    s = np.linalg.norm(rel_after[:3, 3]) / np.linalg.norm(rel_before[:3, 3])
    assert 0.5 < s < 2.0
    assert np.allclose(rel_after[:3, 3], s * rel_before[:3, 3], atol=1e-9)
    # its points are where they were in its camera frame (scaled the same): the same image positions
    Xc_after = smap.pos[ids] @ kf.T_c_w[:3, :3].T + kf.T_c_w[:3, 3]
    assert np.allclose(Xc_after, s * Xc, atol=1e-9)
    assert np.linalg.norm(smap.pos[ids] - X_w, axis=1).min() > 0.01  # and they moved in the world
    # the snapshot's points took the optimised positions
    alive = smap.valid[snap.pids]
    assert np.allclose(smap.pos[snap.pids[alive]], sol.points[alive])


def _redundant_by_loop(smap: SlamMap, kf: Keyframe, ratio: float, min_observers: int = 3) -> bool:
    """ORB-SLAM's rule written observation by observation (the reference for the vectorised check)."""
    pids = [(i, int(p)) for i, p in enumerate(kf.point_ids) if p >= 0 and smap.valid[p]]
    if not pids:
        return False
    redundant = 0
    for i, pid in pids:
        n = sum(1 for kid, j in smap.obs[pid].items() if kid != kf.id and kid in smap.keyframes
                and not smap.keyframes[kid].bad and smap.keyframes[kid].feats.octave[j] <= kf.feats.octave[i] + 1)
        redundant += n >= min_observers
    return redundant > ratio * len(pids)


def test_vectorised_redundancy_matches_the_observation_loop() -> None:
    from fusionkit.plugins.orb_tracker.culling import is_redundant

    smap, _, _ = synthetic_loop(n_kf=50, laps=0.5, drift=False)
    rng = np.random.default_rng(1)
    for kf in list(smap.keyframes.values())[::7]:  # some keyframes out, as culling leaves a map
        kf.feats.octave[:] = rng.integers(0, 4, len(kf.feats.octave))
    smap.set_bad(smap.keyframes[20])
    answers = []
    for ratio in (0.3, 0.6, 0.9):
        for kf in smap.good_keyframes():
            ref = _redundant_by_loop(smap, kf, ratio)
            assert is_redundant(smap, kf, ratio) == ref, (kf.id, ratio)
            answers.append(ref)
    assert any(answers) and not all(answers)  # both answers occur


def test_global_ba_solver_equals_the_local_ba_solver() -> None:
    """The global BA's leaner layout (weights folded into the Jacobians, CSR blocks refilled in place)
    takes the same Levenberg-Marquardt steps as the local BA's solver."""
    from fusionkit.plugins.orb_tracker.global_ba import solve_global_ba, take_snapshot
    from fusionkit.plugins.orb_tracker.optimize import solve_local_ba

    smap, _, _ = synthetic_loop(n_kf=30, laps=0.5)
    snap = take_snapshot(smap, np.ones(8))
    assert snap is not None
    sol = solve_global_ba(snap.prob, K, max_iterations=4)
    poses, pts, ok = solve_local_ba(snap.prob, K, max_iterations=4)
    assert sol.iterations == 4
    assert np.abs(sol.poses - snap.prob.poses).max() > 1e-3  # it moved
    assert np.allclose(sol.poses, poses, atol=1e-8)
    assert np.allclose(sol.points, pts, atol=1e-8)
    assert np.array_equal(sol.ok, ok)
