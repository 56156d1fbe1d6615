"""Global bundle adjustment: every keyframe and every map point, after a loop closure.

ORB-SLAM runs one after each loop correction.  The Sim3 pose graph moves keyframes as rigid bodies
with a scale each and carries each point with its reference keyframe; it spreads a correction evenly
along the graph, while a monocular map's scale usually breaks at a few places (fast turns).  A full
bundle adjustment on the fused map then puts every segment back at the scale its points and the
loop's shared points ask for.  The first keyframe is held (6 DoF); the scale is left to the data.

Three steps (:class:`GlobalBA`), as in ORB-SLAM's loop closer:

1. **Snapshot** (:func:`take_snapshot`, under the map lock, vectorised: a few tens of milliseconds
   on a 400-keyframe map): every good keyframe's pose, every point it sees, the observations.
2. **Solve** (:func:`solve_global_ba`, no lock held): the local BA's Schur-complement
   Levenberg-Marquardt (:func:`~fusionkit.plugins.orb_tracker.optimize.solve_local_ba`) over all of
   it.  In thread mode this runs in a thread of its own, so neither tracking nor local mapping waits
   for it; its heavy steps (scipy sparse products, numpy's LAPACK) release the GIL.
3. **Merge** (:func:`merge_global_ba`, under the map lock, in the local-mapping thread between two
   keyframes so that no local BA is in flight): snapshot keyframes and points take the optimised
   values; a keyframe made meanwhile follows its most covisible corrected keyframe (its parent, as
   ORB-SLAM propagates through the spanning tree) with that keyframe's pose change and scale; a point
   made meanwhile follows its reference keyframe (the keyframe that created it, else one that sees
   it); keyframes still queued for mapping follow the newest keyframe.  Observations whose chi-square
   exceeds 5.991 after the last iteration are removed.

A new loop while a global BA runs aborts it (its result is dropped; the loop closer starts a new one
after its correction).  Inline mapping solves and merges at once, so runs stay repeatable.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.optimize import (
    CHI2_2DOF,
    BAProblem,
    _huber,
    apply_pose_steps,
    optimize_pose,
    orthonormalize,
)
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["GlobalBA", "Snapshot", "global_bundle_adjust", "merge_global_ba",
           "solve_global_ba", "take_snapshot"]

log = logging.getLogger(__name__)
Arr = NDArray[np.float64]


@dataclass
class Snapshot:
    """The map as the global BA sees it: keyframes by slot, points by index, their observations."""

    kf_ids: NDArray[np.int64]  # (K,) keyframe id of each pose slot (slot 0 = the oldest, held)
    pids: NDArray[np.int64]  # (P,) map point id of each point
    obs_kp: NDArray[np.intp]  # (M,) keypoint index of each observation in its keyframe
    prob: BAProblem
    n_points: int  # the map's point count (ids at or above were made later)


@dataclass
class Solution:
    poses: Arr  # (K, 4, 4) T_c_w
    points: Arr  # (P, 3)
    ok: NDArray[np.bool_]  # (M,) observation chi-square below 5.991 and in front of the camera
    iterations: int


def take_snapshot(smap: SlamMap, level_sigma2: Arr) -> Snapshot | None:
    """Every good keyframe, every valid point they see (from the keyframes' ``point_ids``)."""
    with smap.lock:
        kfs = sorted(smap.good_keyframes(), key=lambda k: k.id)
        if len(kfs) < 3:
            return None
        slots, kps, pids_obs, uvs, octs = [], [], [], [], []
        for s, kf in enumerate(kfs):
            idx = np.flatnonzero(kf.point_ids >= 0)
            p = kf.point_ids[idx]
            keep = smap.valid[p]
            idx, p = idx[keep], p[keep]
            slots.append(np.full(len(idx), s, np.intp))
            kps.append(idx)
            pids_obs.append(p)
            uvs.append(kf.feats.un[idx])
            octs.append(kf.feats.octave[idx])
        pid_obs = np.concatenate(pids_obs)
        if len(pid_obs) == 0:
            return None
        pids, obs_pt = np.unique(pid_obs, return_inverse=True)
        octv = np.concatenate(octs).astype(np.int64)
        fixed = np.zeros(len(kfs), bool)
        fixed[0] = True
        prob = BAProblem(np.stack([kf.T_c_w for kf in kfs]), fixed, smap.pos[pids].copy(),
                         np.concatenate(slots), obs_pt.astype(np.intp), np.concatenate(uvs),
                         1.0 / np.sqrt(level_sigma2[np.minimum(octv, len(level_sigma2) - 1)]))
        return Snapshot(np.array([kf.id for kf in kfs], np.int64), pids, np.concatenate(kps), prob, smap.n)


def _obs_residuals(P: Arr, X: Arr, okf: NDArray[np.intp], opt: NDArray[np.intp], uv: Arr, isg: Arr,
                   K: Arr) -> tuple[Arr, Arr]:
    """Whitened residuals (m, 2) and camera-frame points (m, 3) of the observations."""
    R = P[okf, :3, :3]
    Xc = (R @ X[opt][:, :, None])[:, :, 0] + P[okf, :3, 3]
    z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
    r = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2] - uv[:, 0], K[1, 1] * Xc[:, 1] / z + K[1, 2] - uv[:, 1]], 1)
    return r * isg[:, None], Xc


def _obs_jacobians(P: Arr, Xc: Arr, okf: NDArray[np.intp], isg: Arr, K: Arr) -> tuple[Arr, Arr]:
    """The observations' whitened Jacobians in closed form: pose ``J_c`` (m, 2, 6; left update
    ``[rho | phi]``) and point ``J_p`` (m, 2, 3), at the camera-frame points ``Xc``."""
    R = P[okf, :3, :3]
    x, y = Xc[:, 0], Xc[:, 1]
    z = np.where(np.abs(Xc[:, 2]) > 1e-6, Xc[:, 2], 1e-6)
    iz = 1.0 / z
    # whitened d(pi)/d(Xc) = [[a, 0, c], [0, d, e]]; d(Xc)/d(rho, phi) = [I | -hat(Xc)]
    a = K[0, 0] * iz * isg
    c = -a * x * iz
    d = K[1, 1] * iz * isg
    e = -d * y * iz
    Jc = np.empty((len(okf), 2, 6))
    Jc[:, 0, 0], Jc[:, 0, 1], Jc[:, 0, 2] = a, 0.0, c
    Jc[:, 0, 3], Jc[:, 0, 4], Jc[:, 0, 5] = c * y, a * z - c * x, -a * y
    Jc[:, 1, 0], Jc[:, 1, 1], Jc[:, 1, 2] = 0.0, d, e
    Jc[:, 1, 3], Jc[:, 1, 4], Jc[:, 1, 5] = e * y - d * z, -e * x, d * x
    Jp = np.empty((len(okf), 2, 3))
    Jp[:, 0] = a[:, None] * R[:, 0] + c[:, None] * R[:, 2]
    Jp[:, 1] = d[:, None] * R[:, 1] + e[:, None] * R[:, 2]
    return Jc, Jp


def solve_global_ba(prob: BAProblem, K: Arr, *, max_iterations: int = 10,
                    should_stop: Callable[[], bool] | None = None) -> Solution:
    """Levenberg-Marquardt over the free poses and all points, points eliminated (Schur complement).

    The same residuals, Jacobians, Huber weights (delta = sqrt(5.991)), damping and steps as the local
    BA (:func:`~fusionkit.plugins.orb_tracker.optimize.solve_local_ba`), laid out for a whole map:

    * the weights are folded into the Jacobians as ``sqrt(w)`` (no weighted copies);
    * the pose-point block ``W`` and ``Y = W V^-1`` are CSR matrices whose structure (``int32``
      indices, keyframe by keyframe) is built once; each iteration only refills their values;
    * ``S = U - Y W^T`` (scipy's sparse product, which releases the GIL) is then factored dense by
      numpy's Cholesky (which releases it too), so tracking runs on while this thread solves.

    On the saved 331-keyframe square map (225 000 observations) this holds about half the memory
    of the local BA's layout for the same result.
    """
    poses = prob.poses.copy()
    pts = prob.points.copy()
    n_kf, n_pt = len(poses), len(pts)
    has_obs = np.bincount(prob.obs_kf, minlength=n_kf) > 0  # a keyframe that sees nothing stays put
    free = np.flatnonzero(~prob.fixed & has_obs)
    nf = len(free)
    slot = -np.ones(n_kf, dtype=np.intp)
    slot[free] = np.arange(nf)
    okf, opt, isg = prob.obs_kf, prob.obs_pt, prob.inv_sigma
    m = len(okf)
    delta = float(np.sqrt(CHI2_2DOF))
    s_obs = slot[okf]
    hc = np.flatnonzero(s_obs >= 0)
    hc = hc[np.lexsort((opt[hc], s_obs[hc]))]  # by keyframe slot, then point: CSR row order
    s_hc, p_hc = s_obs[hc], opt[hc]
    mc = len(hc)
    by_point = csr_matrix((np.ones(m), (opt, np.arange(m))), shape=(n_pt, m))
    by_point_c = csr_matrix((np.ones(mc), (p_hc, np.arange(mc))), shape=(n_pt, mc))
    by_kf = csr_matrix((np.ones(mc), (s_hc, np.arange(mc))), shape=(nf, mc))
    bounds = np.searchsorted(s_hc, np.arange(nf + 1))
    # CSR of the (6 nf, 3 n_pt) blocks: row 6 s + i holds, for each observation a of slot s, the
    # three columns 3 p_a + (0, 1, 2); values W[a, i, :]
    n_row = np.diff(bounds) * 3  # entries per row, the same for the six rows of a keyframe
    indptr = np.concatenate([[0], np.cumsum(np.repeat(n_row, 6))]).astype(np.int64)
    cols_kf = (3 * p_hc[:, None] + np.arange(3)[None, :]).astype(np.int32)  # (mc, 3)
    indices = np.concatenate([np.tile(cols_kf[bounds[s]: bounds[s + 1]].ravel(), 6) for s in range(nf)]
                             or [np.zeros(0, np.int32)]).astype(np.int32)
    del cols_kf
    # where each CSR value comes from in the flat (mc, 6, 3) blocks: one gather per matrix
    i6, k3 = np.arange(6)[:, None, None], np.arange(3)[None, None, :]
    take = np.concatenate([(18 * np.arange(bounds[s], bounds[s + 1])[None, :, None] + 3 * i6 + k3).ravel()
                           for s in range(nf)] or [np.zeros(0, np.intp)]).astype(np.int32)

    def as_csr(blocks: Arr) -> csr_matrix:
        """(mc, 6, 3) blocks in the row order above -> the (6 nf, 3 n_pt) CSR matrix."""
        return csr_matrix((blocks.reshape(-1)[take], indices, indptr), shape=(6 * nf, 3 * n_pt))

    eye3, eye6 = np.eye(3), np.eye(6)
    blk = np.arange(nf)

    def total_cost(r: Arr) -> float:
        return float(_huber((r * r).sum(1), delta)[0].sum())

    r, Xc = _obs_residuals(poses, pts, okf, opt, prob.uv, isg, K)
    cost = total_cost(r)
    lam = 1e-3
    it = 0
    while it < max_iterations:
        if should_stop is not None and should_stop():
            break
        it += 1
        Jc, Jp = _obs_jacobians(poses, Xc, okf, isg, K)
        sw = np.sqrt(_huber((r * r).sum(1), delta)[1])
        Jc *= sw[:, None, None]
        Jp *= sw[:, None, None]
        rw = r * sw[:, None]
        JpT = Jp.transpose(0, 2, 1)
        V = np.asarray(by_point @ (JpT @ Jp).reshape(m, 9)).reshape(n_pt, 3, 3)
        gp = np.asarray(by_point @ (JpT @ rw[:, :, None])[:, :, 0])
        Jc_h = Jc[hc]
        U = np.empty((nf, 6, 6))
        gc = np.empty((nf, 6))
        rw_h = rw[hc]
        for s_i in range(nf):  # one BLAS product per keyframe
            A = Jc_h[bounds[s_i]: bounds[s_i + 1]].reshape(-1, 6)
            U[s_i] = A.T @ A
            gc[s_i] = A.T @ rw_h[bounds[s_i]: bounds[s_i + 1]].reshape(-1)
        Wo = Jc_h.transpose(0, 2, 1) @ Jp[hc]  # (mc, 6, 3)
        del Jc, Jp, JpT, Jc_h, rw_h
        Wm = as_csr(Wo)
        WmT = Wm.T.tocsr()
        converged = False
        while True:
            Vd = V + (lam * np.einsum("nii->ni", V) + 1e-9)[:, :, None] * eye3
            Vinv = np.linalg.inv(Vd)
            Yo = Wo @ Vinv[p_hc]
            Ym = as_csr(Yo)
            S = -(Ym @ WmT).toarray()
            S4 = S.reshape(nf, 6, nf, 6)
            S4[blk, :, blk, :] += U + (lam * np.einsum("nii->ni", U) + 1e-9)[:, :, None] * eye6
            b_rhs = -gc.ravel() + np.asarray(by_kf @ (Yo @ gp[p_hc][:, :, None])[:, :, 0]).ravel()
            del Yo, Ym
            del S4
            dc = _cholesky_solve(S, b_rhs).reshape(nf, 6)
            del S
            rhs = -gp - np.asarray(by_point_c @ (Wo.transpose(0, 2, 1) @ dc[s_hc][:, :, None])[:, :, 0])
            dp = np.einsum("nij,nj->ni", Vinv, rhs)
            new_poses = apply_pose_steps(poses, free, dc)
            new_pts = pts + dp
            r_new, Xc_new = _obs_residuals(new_poses, new_pts, okf, opt, prob.uv, isg, K)
            c_new = total_cost(r_new)
            if np.isfinite(c_new) and c_new < cost:
                converged = (cost - c_new) < 1e-6 * cost
                poses, pts, r, Xc, cost = new_poses, new_pts, r_new, Xc_new, c_new
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
            if lam > 1e4:
                converged = True
                break
        del Wo, Wm, WmT
        if converged:
            break
    ok = ((r * r).sum(1) < CHI2_2DOF) & (Xc[:, 2] > 0)
    return Solution(orthonormalize(poses), pts, ok, it)


def _cholesky_solve(S: Arr, b: Arr) -> Arr:
    """``S x = b`` for the symmetric positive definite reduced camera matrix (numpy: no GIL held)."""
    if len(b) == 0:
        return np.zeros(0)
    try:
        L = np.linalg.cholesky(S)
        return np.asarray(np.linalg.solve(L.T, np.linalg.solve(L, b)))
    except np.linalg.LinAlgError:
        try:
            return np.asarray(np.linalg.solve(S, b))
        except np.linalg.LinAlgError:
            return np.zeros(len(b))


@dataclass
class MergeStats:
    keyframes: int = 0  # snapshot keyframes set to their optimised pose
    new_keyframes: int = 0  # keyframes made during the global BA, moved with their parent
    new_points: int = 0  # points made during the global BA, moved with their reference keyframe
    queued: int = 0  # keyframes still queued for mapping, moved with the newest keyframe
    removed_obs: int = 0


def _keyframe_scales(snap: Snapshot, sol: Solution) -> Arr:
    """Each snapshot keyframe's scale change: the median ratio of its points' depths after / before."""
    p = snap.prob
    R0, t0 = p.poses[p.obs_kf, :3, :3], p.poses[p.obs_kf, :3, 3]
    R1, t1 = sol.poses[p.obs_kf, :3, :3], sol.poses[p.obs_kf, :3, 3]
    z0 = np.einsum("mj,mj->m", R0[:, 2], p.points[p.obs_pt]) + t0[:, 2]
    z1 = np.einsum("mj,mj->m", R1[:, 2], sol.points[p.obs_pt]) + t1[:, 2]
    good = sol.ok & (z0 > 1e-9) & (z1 > 1e-9)
    k, ratio = p.obs_kf[good], z1[good] / np.where(good, z0, 1.0)[good]
    out = np.ones(len(p.poses))
    if len(k) == 0:
        return out
    order = np.lexsort((ratio, k))
    k, ratio = k[order], ratio[order]
    counts = np.bincount(k, minlength=len(p.poses))
    starts = np.cumsum(counts) - counts
    has = counts > 0
    out[has] = ratio[starts[has] + counts[has] // 2]
    return out


def _follow(T_child: Arr, T_parent_old: Arr, T_parent_new: Arr, s: float) -> Arr:
    """The child's pose after its parent moved from ``T_parent_old`` to ``T_parent_new`` and the map
    around it scaled by ``s``: the relative pose is kept, its translation scaled."""
    T_cp = T_child @ np.linalg.inv(T_parent_old)
    T_cp[:3, 3] *= s
    return orthonormalize(T_cp @ T_parent_new)


def merge_global_ba(smap: SlamMap, snap: Snapshot, sol: Solution, *, queued: list[Keyframe] | None = None,
                    camera_K: Arr | None = None, level_sigma2: Arr | None = None) -> MergeStats:
    """Write a global BA's result into the map, carrying what was made meanwhile (module docstring)."""
    st = MergeStats()
    scales = _keyframe_scales(snap, sol)
    with smap.lock:
        # per corrected keyframe: (pose when merged, new pose, scale)
        corr: dict[int, tuple[Arr, Arr, float]] = {}
        for s_i, kid in enumerate(snap.kf_ids.tolist()):
            kf = smap.keyframes.get(kid)
            if kf is None or kf.bad:
                continue
            corr[kid] = (kf.T_c_w.copy(), sol.poses[s_i].copy(), float(scales[s_i]))
            kf.T_c_w = sol.poses[s_i].copy()
            st.keyframes += 1
        in_snap = set(corr)
        if not corr:
            return st
        for kf in sorted(smap.keyframes.values(), key=lambda k: k.id):
            if kf.bad or kf.id in in_snap:
                continue
            parent = max((k for k in kf.covis if k in corr), key=lambda k: kf.covis[k], default=None)
            if parent is None:  # nothing shared yet: the newest corrected keyframe before it
                parent = max((k for k in corr if k < kf.id), default=max(corr))
            T_old, T_new, s = corr[parent]
            moved = _follow(kf.T_c_w, T_old, T_new, s)
            corr[kf.id] = (kf.T_c_w.copy(), moved, s)
            kf.T_c_w = moved
            st.new_keyframes += 1
        # snapshot points: the optimised positions
        alive = smap.valid[snap.pids]
        smap.pos[snap.pids[alive]] = sol.points[alive]
        # every point's reference distance follows its reference keyframe's scale
        first = snap.prob.obs_kf.copy()
        ref_slot = np.full(len(snap.pids), len(snap.kf_ids), np.intp)
        np.minimum.at(ref_slot, snap.prob.obs_pt, first)
        ok_ref = ref_slot < len(snap.kf_ids)
        sel = alive & ok_ref
        smap.ref_dist[snap.pids[sel]] *= scales[ref_slot[sel]]
        # points made meanwhile: with their reference keyframe
        known = np.zeros(smap.n, bool)
        known[snap.pids] = True
        new_pids = np.flatnonzero(smap.valid[: smap.n] & ~known)
        by_ref: dict[int, list[int]] = {}
        for pid in new_pids.tolist():
            ref = int(smap.first_kf[pid])
            if ref not in corr:
                ref = next((k for k in smap.obs[pid] if k in corr), -1)
            if ref >= 0:
                by_ref.setdefault(ref, []).append(pid)
        for ref, members in by_ref.items():
            T_old, T_new, s = corr[ref]
            arr = np.asarray(members, dtype=np.int64)
            Xc = s * (smap.pos[arr] @ T_old[:3, :3].T + T_old[:3, 3])
            smap.pos[arr] = (Xc - T_new[:3, 3]) @ T_new[:3, :3]
            smap.ref_dist[arr] *= s
            st.new_points += len(arr)
        # observations the optimised map rejects
        for k in np.flatnonzero(~sol.ok).tolist():
            pid = int(snap.pids[snap.prob.obs_pt[k]])
            kid = int(snap.kf_ids[snap.prob.obs_kf[k]])
            if smap.valid[pid] and smap.obs[pid].get(kid) == int(snap.obs_kp[k]):
                smap.erase_observation(pid, kid)
                st.removed_obs += 1
        # keyframes still waiting for the mapper: with the newest keyframe of the map
        if queued:
            newest = max(corr)
            T_old, T_new, s = corr[newest]
            for q in queued:
                q.T_c_w = _follow(q.T_c_w, T_old, T_new, s)
                if camera_K is not None and level_sigma2 is not None:
                    _refine(smap, q, camera_K, level_sigma2)
                st.queued += 1
    return st


def _refine(smap: SlamMap, q: Keyframe, K: Arr, level_sigma2: Arr) -> None:
    idx = np.flatnonzero(q.point_ids >= 0)
    pids = q.point_ids[idx]
    ok = smap.valid[pids]
    idx, pids = idx[ok], pids[ok]
    if len(idx) < 10:
        return
    isig2 = 1.0 / level_sigma2[np.minimum(q.feats.octave[idx], len(level_sigma2) - 1)]
    T, inl = optimize_pose(q.T_c_w, smap.pos[pids], q.feats.un[idx], isig2, K)
    if inl.sum() >= 10:
        q.T_c_w = T


class GlobalBA:
    """Runs global BAs for the loop closer: inline (solved and merged at once) or in its own thread."""

    def __init__(self, smap: SlamMap, camera: Any, level_sigma2: Arr, *, iterations: int = 10,
                 threaded: bool = False, stats: dict[str, int] | None = None,
                 record: Callable[[str, float, float], None] | None = None,
                 queued: Callable[[], list[Keyframe]] | None = None,
                 solve: Callable[..., Solution] = solve_global_ba) -> None:
        self.map = smap
        self.camera = camera
        self.level_sigma2 = level_sigma2
        self.iterations = iterations
        self.threaded = threaded
        self.stats = stats if stats is not None else {}
        self._record = record
        self._queued = queued
        self._solve = solve
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._pending: tuple[Snapshot, Solution, threading.Event] | None = None
        self.error: BaseException | None = None

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def running(self) -> bool:
        """Whether a global BA is being solved in its thread now."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        """A global BA of the map as it is now (after a loop correction); any running one is dropped."""
        self.abort()
        snap = take_snapshot(self.map, self.level_sigma2)
        if snap is None:
            return
        self._count("global_ba")
        stop = threading.Event()
        self._stop = stop
        if not self.threaded:
            sol = self._solve_timed(snap, stop)
            self._merge(snap, sol)
            return
        previous = self._thread
        self._thread = threading.Thread(target=self._run, args=(snap, stop, previous), name="orb_global_ba",
                                        daemon=True)
        self._thread.start()

    def _solve_timed(self, snap: Snapshot, stop: threading.Event) -> Solution:
        t0 = time.perf_counter()
        sol = self._solve(snap.prob, self.camera.K, max_iterations=self.iterations, should_stop=stop.is_set)
        if self._record is not None:
            self._record("global_ba", t0, time.perf_counter() - t0)
        log.info("global BA: %d keyframes, %d points, %d observations, %d iterations, %.1f s",
                 len(snap.kf_ids), len(snap.pids), len(snap.obs_kp), sol.iterations, time.perf_counter() - t0)
        return sol

    def _run(self, snap: Snapshot, stop: threading.Event, previous: threading.Thread | None) -> None:
        if previous is not None:
            previous.join()  # the aborted one stops at its next iteration: never two solves at once
        try:
            sol = self._solve_timed(snap, stop)
        except Exception as exc:  # the map stays as it is; the back end goes on
            log.exception("global BA failed")
            self.error = exc
            self._count("global_ba_failed")
            return
        with self._lock:
            if stop.is_set():
                self._count("global_ba_aborted")
                return
            self._pending = (snap, sol, stop)

    def abort(self) -> None:
        """Drop the running or finished-but-unmerged global BA (a new loop correction moved the map)."""
        with self._lock:
            self._stop.set()
            if self._pending is not None:
                self._count("global_ba_aborted")
            self._pending = None

    def poll(self) -> bool:
        """Merge a finished global BA into the map; True when one was merged.  Call it where no local
        BA is in flight (the loop closer calls it from the mapping thread, between keyframes)."""
        with self._lock:
            item, self._pending = self._pending, None
        if item is None:
            return False
        self._merge(item[0], item[1])
        return True

    def _merge(self, snap: Snapshot, sol: Solution) -> None:
        t0 = time.perf_counter()
        queued = self._queued() if self._queued is not None else []
        st = merge_global_ba(self.map, snap, sol, queued=queued, camera_K=self.camera.K,
                             level_sigma2=self.level_sigma2)
        if self._record is not None:
            self._record("global_ba_merge", t0, time.perf_counter() - t0)
        self._count("global_ba_merged")
        self._count("global_ba_removed_obs", st.removed_obs)
        self._count("global_ba_new_keyframes", st.new_keyframes)
        self._count("global_ba_new_points", st.new_points)
        log.info("global BA merged: %d keyframes optimised, %d made meanwhile and %d points with them, "
                 "%d queued keyframes moved, %d observations removed", st.keyframes, st.new_keyframes,
                 st.new_points, st.queued, st.removed_obs)

    def join(self, timeout_s: float | None = None) -> bool:
        """Wait for the running global BA (if any); False on timeout."""
        th = self._thread
        if th is not None:
            th.join(timeout_s)
            return not th.is_alive()
        return True

    def close(self, *, wait: bool = True) -> None:
        """At the end of a run: wait for the running global BA and merge it (``wait``), or drop it."""
        if wait:
            self.join()
            self.poll()
        else:
            self.abort()
            self.join()


def global_bundle_adjust(smap: SlamMap, camera: CameraModel, level_sigma2: Arr, *, iterations: int = 10,
                         remove_outliers: bool = True, should_stop: Callable[[], bool] | None = None) -> int:
    """Bundle-adjust the whole map in place now (first keyframe held).  Returns observations removed."""
    snap = take_snapshot(smap, level_sigma2)
    if snap is None:
        return 0
    sol = solve_global_ba(snap.prob, camera.K, max_iterations=iterations, should_stop=should_stop)
    if not remove_outliers:
        sol.ok[:] = True
    st = merge_global_ba(smap, snap, sol)
    log.info("global BA: %d keyframes, %d observations removed", st.keyframes, st.removed_obs)
    return st.removed_obs
