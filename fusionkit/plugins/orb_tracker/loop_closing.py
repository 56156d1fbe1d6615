"""Loop closing: place recognition on every new keyframe, Sim3 verification, pose-graph correction.

Runs in the back end (called by :class:`~fusionkit.plugins.orb_tracker.mapping.LocalMapper` after it has
mapped a keyframe, in its thread), so tracking never waits for it.  Per keyframe, in the manner of
ORB-SLAM's loop closer:

1. **Detection.**  The keyframe's bag of words (:mod:`vocabulary`) queries the keyframe database,
   excluding its covisible keyframes and those of the last few seconds; a candidate must score at
   least the lowest score between the keyframe and its covisible neighbours.  Candidates are grouped
   with their covisible keyframes, and a group must be seen again by ``min_consistency`` consecutive
   keyframes (consistent groups share a keyframe) before it is tried.
2. **Verification.**  Descriptor matches between the keyframe's and the candidate's map points give
   3D-3D pairs; a RANSAC Sim3 (Umeyama on 3-point samples, inliers by reprojection in both images and
   3D agreement) is accepted when ``min_inliers`` agree and they do not lie on one plane (an aliased
   texture patch on another surface fits a Sim3 as well as a true revisit), then the points of the
   candidate's covisible group are projected with that Sim3 and ``min_matches`` in all must be found.
   The correction may not move the keyframe by more than ``max_drift`` times the path travelled since
   the loop keyframe (10 %: more than a tracker that kept tracking drifts).
3. **Correction.**  The keyframe and its covisible keyframes are moved rigidly with the Sim3 (their
   points with them); the loop group's points are fused into them (duplicates merged); then a Sim3 pose
   graph (consecutive keyframes, covisibility edges of weight >= 100, all loop edges; the loop keyframe
   held) spreads the correction over the whole map, and every point follows its reference keyframe.
   Keyframes still queued for mapping are re-posed on their (moved) points.
4. **Global bundle adjustment** (``global_ba_iterations > 0``, :mod:`global_ba`): after each
   correction, of the whole map; in its own thread when mapping has one (merged into the map, with
   what was made meanwhile, at the next keyframe), at once when mapping is inline.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import Sim3, inv_se3
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.global_ba import GlobalBA
from fusionkit.plugins.orb_tracker.matching import TH_LOW, match_brute_force, match_windowed
from fusionkit.plugins.orb_tracker.optimize import optimize_pose, project_points
from fusionkit.plugins.orb_tracker.posegraph import (
    PoseGraphEdge,
    optimize_pose_graph,
    ransac_sim3,
    relative,
    se3_from_sim3,
    sim3_from_se3,
)
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap
from fusionkit.plugins.orb_tracker.vocabulary import BowVector, KeyframeDatabase

__all__ = ["LoopCloser"]

log = logging.getLogger(__name__)
Arr = NDArray[np.float64]


def _flatness(P: Arr) -> float:
    """Spread of points off their best-fit plane: smallest over largest principal standard deviation."""
    if len(P) < 4:
        return 0.0
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return float(sv[-1] / max(sv[0], 1e-12))


class LoopCloser:
    """Detects loops on new keyframes and corrects the map (see the module docstring)."""

    def __init__(self, smap: SlamMap, camera: CameraModel, level_sigma2: Arr, db: KeyframeDatabase, *,
                 min_consistency: int = 3, min_inliers: int = 20, min_matches: int = 40,
                 exclude_recent_s: float = 3.0, covis_edge_min: int = 100, pgo_iterations: int = 20,
                 scale_factor: float = 1.2, min_depth_spread: float = 0.04, max_drift: float = 0.1,
                 global_ba_iterations: int = 0, covisibility_weights: bool = False,
                 stats: dict[str, int] | None = None,
                 record: Callable[[str, float, float], None] | None = None,
                 queued: Callable[[], list[Keyframe]] | None = None,
                 threaded: Callable[[], bool] | None = None) -> None:
        self.map = smap
        self.camera = camera
        self.level_sigma2 = level_sigma2
        self.db = db
        self.min_consistency = min_consistency
        self.min_inliers = min_inliers
        self.min_matches = min_matches
        self.exclude_recent_ns = int(exclude_recent_s * 1e9)
        self.covis_edge_min = covis_edge_min
        self.pgo_iterations = pgo_iterations
        self.log_scale = float(np.log(scale_factor))
        self.min_depth_spread = min_depth_spread
        self.max_drift = max_drift
        self.global_ba_iterations = global_ba_iterations
        self.covisibility_weights = covisibility_weights
        self.stats = stats if stats is not None else {}
        self._record = record
        self._queued = queued
        self._threaded = threaded
        #: the global BA after each correction (its own thread when mapping has one), or None
        self.global_ba: GlobalBA | None = None
        if global_ba_iterations > 0:
            self.global_ba = GlobalBA(smap, camera, level_sigma2, iterations=global_ba_iterations,
                                      stats=self.stats, record=record, queued=queued)
        self._groups: list[tuple[set[int], int]] = []
        self.last_loop_kf = -(10**9)
        self.loop_edges: list[tuple[int, int]] = []
        #: (current keyframe id, loop keyframe id, t_ns of the current keyframe) of every closed loop
        self.loops: list[tuple[int, int, int]] = []

    def _count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def _timed(self, name: str, t0: float) -> None:
        if self._record is not None:
            self._record(name, t0, time.perf_counter() - t0)

    # ---- entry point
    def process(self, kf: Keyframe) -> bool:
        """Add the keyframe to the database; detect, verify and close a loop.  True when one was closed."""
        if self.global_ba is not None:
            self.global_ba.poll()  # a global BA that finished meanwhile: merged here, between keyframes
        if kf.bad:
            return False
        t0 = time.perf_counter()
        vec = self.db.voc.transform(kf.feats.desc)
        cands = self._detect(kf, vec)
        self.db.add(kf.id, vec)
        found = self._verify(kf, cands) if cands else None
        self._timed("loop_detection", t0)
        if found is None:
            return False
        t0 = time.perf_counter()
        self._correct(kf, *found)
        self._timed("loop_correction", t0)
        return True

    # ---- detection
    def _neighbours(self, kid: int, n: int = 10) -> list[int]:
        kf = self.map.keyframes.get(kid)
        if kf is None:
            return []
        return [k for k, _ in sorted(kf.covis.items(), key=lambda kv: -kv[1])[:n]]

    def _detect(self, kf: Keyframe, vec: BowVector) -> list[int]:
        if kf.id < self.last_loop_kf + 10 or len(self.db) < 10:
            self._groups = []
            return []
        with self.map.lock:
            covis = self.map.covisible(kf, 10_000)
            recent = {k.id for k in self.map.keyframes.values() if abs(k.t_ns - kf.t_ns) < self.exclude_recent_ns}
        covis_ids = {k.id for k in covis}
        min_score = 1.0
        for cid in covis_ids:
            v = self.db.vectors.get(cid)
            if v is not None:
                min_score = min(min_score, vec.score(v))
        if not covis_ids:
            min_score = 0.0
        exclude = covis_ids | recent | {kf.id}
        cands = self.db.query(vec, exclude=exclude, min_score=min_score, neighbours=self._neighbours)
        groups: list[tuple[set[int], int]] = []
        enough: list[int] = []
        for cid, _ in cands:
            group = {cid, *self._neighbours(cid)}
            count = 0
            for prev, n in self._groups:
                if group & prev:
                    count = max(count, n + 1)
            groups.append((group, count))
            if count >= self.min_consistency:
                enough.append(cid)
        self._groups = groups
        if enough:
            self._count("loop_candidates")
        return enough

    # ---- verification
    def _points_of(self, kf: Keyframe) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
        idx = np.flatnonzero(kf.point_ids >= 0)
        pids = kf.point_ids[idx]
        ok = self.map.valid[pids]
        return idx[ok], pids[ok]

    def _sig2(self, octave: NDArray[Any]) -> Arr:
        return self.level_sigma2[np.minimum(octave, len(self.level_sigma2) - 1)]

    def _verify(self, kf: Keyframe, cands: list[int]) -> tuple[Keyframe, Sim3, NDArray[np.int64]] | None:
        K = self.camera.K
        with self.map.lock:
            idx1, pid1 = self._points_of(kf)
            X1 = self.map.pos[pid1].copy()
            T1 = kf.T_c_w.copy()
        for cid in cands:
            with self.map.lock:
                c = self.map.keyframes.get(cid)
                if c is None or c.bad:
                    continue
                idx2, pid2 = self._points_of(c)
                X2 = self.map.pos[pid2].copy()
                T2 = c.T_c_w.copy()
            q, t = match_brute_force(kf.feats.desc[idx1], c.feats.desc[idx2], ratio=0.75, max_dist=TH_LOW)
            if len(q) < self.min_inliers:
                continue
            P1 = X1[q] @ T1[:3, :3].T + T1[:3, 3]
            P2 = X2[t] @ T2[:3, :3].T + T2[:3, 3]
            S12, inl = ransac_sim3(P1, P2, kf.feats.un[idx1[q]], c.feats.un[idx2[t]],
                                   self._sig2(kf.feats.octave[idx1[q]]), self._sig2(c.feats.octave[idx2[t]]), K,
                                   min_inliers=self.min_inliers, rng=np.random.default_rng(kf.id))
            log.debug("loop candidate %d for keyframe %d: %d matches, Sim3 %s (%d inliers)", cid, kf.id, len(q),
                      S12 is not None, int(inl.sum()))
            if S12 is None:
                continue
            if _flatness(P1[inl]) < self.min_depth_spread:
                # one planar patch: a texture repeated on another surface matches as consistently as a
                # revisit (the simulator's room tiles one texture over every surface); a revisit sees
                # several surfaces
                self._count("loop_rejected_planar")
                continue
            S_cw = S12 @ sim3_from_se3(T2)  # the keyframe's corrected pose
            with self.map.lock:
                group = [c, *self.map.covisible(c, 10)]
                loop_pids = np.unique(np.concatenate([g.point_ids[g.point_ids >= 0] for g in group]))
                loop_pids = loop_pids[self.map.valid[loop_pids]]
                Xl = self.map.pos[loop_pids].copy()
                desc = self.map.desc[loop_pids].copy()
                oct_l = self.map.ref_octave[loop_pids].copy()
                dist_l = self.map.ref_dist[loop_pids].copy()  # loop-world units, as the pose below
            # refine the corrected pose on the loop's points found by projection (a wide search first,
            # then the fusion's narrow one must find enough)
            T_corr = se3_from_sim3(S_cw)
            q, t = self._match_projected(kf, T_corr, Xl, desc, oct_l, dist_l, radius_px=10.0)
            if len(q) >= self.min_matches // 2:
                isig2 = 1.0 / self._sig2(kf.feats.octave[t])
                T_opt, ok_pose = optimize_pose(T_corr, Xl[q], kf.feats.un[t], isig2, K)
                if ok_pose.sum() >= self.min_matches // 2:
                    T_corr = T_opt
                    S_cw = Sim3(S_cw.s, T_corr[:3, :3], T_corr[:3, 3] * S_cw.s)
            q, _ = self._match_projected(kf, T_corr, Xl, desc, oct_l, dist_l, radius_px=4.0)
            n = len(q)
            log.debug("loop candidate %d: %d matches by projection", cid, n)
            if n >= self.min_matches:
                moved = float(np.linalg.norm(S_cw.inverse().t - inv_se3(T1)[:3, 3]))
                path = self._path_length(c.id, kf.id)
                if moved > self.max_drift * path:
                    # more drift than a tracker that kept tracking makes: an aliased place
                    log.debug("loop candidate %d: correction %.3f over a path of %.3f refused", cid, moved, path)
                    self._count("loop_rejected_drift")
                    continue
                self._count("loops_verified")
                return c, S_cw, loop_pids
            self._count("loop_rejected_projection")
        self._count("loop_rejected_geometry")
        return None

    def _match_projected(self, kf: Keyframe, T_c_w: Arr, X: Arr, desc: NDArray[np.uint8],
                         octv: NDArray[np.int64], ref_dist: Arr,
                         radius_px: float = 4.0) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Search points by projection; a point must lie within its scale-invariance distance range (the
        pyramid level predicted from its distance exists), and is matched near that level."""
        uv, z = project_points(T_c_w, X, self.camera.K)
        lo, hi = kf.feats.un.min(0), kf.feats.un.max(0)
        centre = -T_c_w[:3, :3].T @ T_c_w[:3, 3]
        dist = np.linalg.norm(X - centre, axis=1)
        n_levels = len(self.level_sigma2)
        pred_f = octv + np.log(np.maximum(ref_dist, 1e-9) / np.maximum(dist, 1e-9)) / self.log_scale
        ok = (z > 0) & np.all(uv >= lo, axis=1) & np.all(uv <= hi, axis=1)
        ok &= (pred_f > -0.8) & (pred_f < n_levels - 0.2)
        inside = np.flatnonzero(ok)
        if len(inside) == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        o = np.clip(np.round(pred_f[inside]), 0, n_levels - 1).astype(np.int64)
        radius = radius_px * self.level_sigma2[o] ** 0.5
        q, t = match_windowed(uv[inside], desc[inside], kf.feats, radius, oct_lo=o - 1, oct_hi=o + 1,
                              max_dist=TH_LOW, ratio=0.8)
        return inside[q], t

    def _path_length(self, a: int, b: int) -> float:
        """Distance travelled between keyframes ``a`` and ``b`` along the good keyframes (map units)."""
        with self.map.lock:
            lo, hi = min(a, b), max(a, b)
            c = np.array([k.centre_w for k in sorted(self.map.good_keyframes(), key=lambda k: k.id)
                          if lo <= k.id <= hi])
        return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0

    # ---- correction
    def _correct(self, kf: Keyframe, loop_kf: Keyframe, S_cw: Sim3, loop_pids: NDArray[np.int64]) -> None:
        smap = self.map
        if self.global_ba is not None:
            self.global_ba.abort()  # its snapshot is of the map before this correction
        with smap.lock:
            # the current keyframe's neighbourhood (ORB-SLAM's connections: >= 15 shared points), never
            # a keyframe of the loop's side
            loop_side = {loop_kf.id, *self._neighbours(loop_kf.id, 10_000)}
            connected = [kf, *(k for k in smap.covisible(kf, 10_000)
                               if kf.covis.get(k.id, 0) >= 15 and k.id not in loop_side)]
            conn_ids = {k.id for k in connected}
            before = {k.id: set(k.covis) for k in connected}
            T_cw = kf.T_c_w.copy()
            corrected: dict[int, Sim3] = {}
            non_corrected: dict[int, Sim3] = {}
            for k in connected:
                S_ic = sim3_from_se3(k.T_c_w) @ sim3_from_se3(T_cw).inverse()
                corrected[k.id] = S_ic @ S_cw
                non_corrected[k.id] = sim3_from_se3(k.T_c_w)
            corrected_by: dict[int, int] = {}
            for k in connected:
                _, pids = self._points_of(k)
                new = [p for p in pids.tolist() if p not in corrected_by]
                if not new:
                    continue
                arr = np.asarray(new, dtype=np.int64)
                smap.pos[arr] = corrected[k.id].inverse().apply(non_corrected[k.id].apply(smap.pos[arr]))
                smap.ref_dist[arr] /= corrected[k.id].s
                for p in new:
                    corrected_by[p] = k.id
            for k in connected:
                k.T_c_w = se3_from_sim3(corrected[k.id])
            # fuse the loop group's points into the corrected keyframes
            loop_pids = loop_pids[smap.valid[loop_pids]]
            fused = 0
            for k in connected:
                fused += self._fuse_into(k, loop_pids)
            self._count("loop_fused_points", fused)
            loop_links: list[tuple[int, int]] = []
            for k in connected:
                smap.covisible(k, 1)
                for other, w in k.covis.items():
                    if other not in before[k.id] and other not in conn_ids and w >= 15:
                        loop_links.append((k.id, other))
            if not loop_links:
                loop_links = [(kf.id, loop_kf.id)]
            # the pose graph, on a snapshot
            kfs = sorted(smap.good_keyframes(), key=lambda k: k.id)
            node = {k.id: n for n, k in enumerate(kfs)}
            S0 = [corrected.get(k.id, sim3_from_se3(k.T_c_w)) for k in kfs]
            S_meas = [non_corrected.get(k.id, sim3_from_se3(k.T_c_w)) for k in kfs]
            edges: list[PoseGraphEdge] = []
            seen: set[tuple[int, int]] = set()

            def add(a: int, b: int, poses: list[Sim3], weight: float = 1.0) -> None:
                if a not in node or b not in node or a == b:
                    return
                key = (min(a, b), max(a, b))
                if key in seen:
                    return
                seen.add(key)
                i, j = node[a], node[b]
                edges.append(PoseGraphEdge(i, j, relative(poses[i], poses[j]), weight))

            for a, b in loop_links:
                add(a, b, S0)
            for a, b in self.loop_edges:
                add(a, b, S0)
            def weight(a: Keyframe, b_id: int) -> float:
                # covisibility weights: an edge is as stiff as the points its keyframes share, so the
                # correction bends the graph where the map is weakly held together (fast turns)
                if not self.covisibility_weights:
                    return 1.0
                return max(a.covis.get(b_id, 0), 15) / self.covis_edge_min

            for n in range(1, len(kfs)):
                add(kfs[n - 1].id, kfs[n].id, S_meas, weight(kfs[n - 1], kfs[n].id))
            for k in kfs:
                for other, w in k.covis.items():
                    if w >= self.covis_edge_min:
                        add(k.id, other, S_meas, weight(k, other))
            ref_of: dict[int, int] = {}
            for pid in np.flatnonzero(smap.valid[: smap.n]).tolist():
                r = corrected_by.get(pid)
                if r is None:
                    obs = [o for o in smap.obs[pid] if o in node]
                    if not obs:
                        continue
                    r = min(obs)
                ref_of[pid] = r
        t0 = time.perf_counter()
        S_opt = optimize_pose_graph(S0, edges, {node[loop_kf.id]}, max_nfev=self.pgo_iterations)
        self._timed("pose_graph_optimization", t0)
        with smap.lock:
            for n, k in enumerate(kfs):
                if not k.bad:
                    k.T_c_w = se3_from_sim3(S_opt[n])
            by_ref: dict[int, list[int]] = {}
            for pid, r in ref_of.items():
                if smap.valid[pid]:
                    by_ref.setdefault(r, []).append(pid)
            for r, members in by_ref.items():
                n = node[r]
                arr = np.asarray(members, dtype=np.int64)
                smap.pos[arr] = S_opt[n].inverse().apply(S0[n].apply(smap.pos[arr]))
                smap.ref_dist[arr] *= S0[n].s / S_opt[n].s
            last = kfs[-1]
            # queued keyframes are still in the uncorrected world: S_q_new = S_q_old S_last_old^-1 S_last_new
            shift = S_meas[node[last.id]].inverse() @ S_opt[node[last.id]]
            for q in self._queued() if self._queued is not None else []:
                self._repose(q, shift)
        if self.global_ba is not None:
            self.global_ba.threaded = self._threaded() if self._threaded is not None else False
            self.global_ba.start()
        self.loop_edges.extend(loop_links)
        self.last_loop_kf = kf.id
        self.loops.append((kf.id, loop_kf.id, kf.t_ns))
        self._count("loops_closed")
        log.info("loop closed: keyframe %d (t=%.2f s) with keyframe %d (t=%.2f s), Sim3 scale %.3f, %d edges, "
                 "%d points fused", kf.id, kf.t_ns / 1e9, loop_kf.id, loop_kf.t_ns / 1e9,
                 S_cw.s, len(edges), fused)

    def close(self, *, wait: bool = True) -> None:
        """End of the run: wait for a running global BA and merge it (``wait``), or drop it."""
        if self.global_ba is not None:
            self.global_ba.close(wait=wait)

    def _fuse_into(self, k: Keyframe, loop_pids: NDArray[np.int64]) -> int:
        smap = self.map
        cand = loop_pids[~np.isin(loop_pids, k.point_ids)]
        if len(cand) == 0:
            return 0
        q, t = self._match_projected(k, k.T_c_w, smap.pos[cand], smap.desc[cand], smap.ref_octave[cand],
                                     smap.ref_dist[cand])
        n = 0
        for pid, kp in zip(cand[q].tolist(), t.tolist(), strict=True):
            if not smap.valid[pid] or k.id in smap.obs[pid]:
                continue
            cur = int(k.point_ids[kp])
            if cur >= 0 and smap.valid[cur]:
                smap.replace_point(cur, pid)
            else:
                k.point_ids[kp] = pid
                smap.obs[pid][k.id] = kp
            n += 1
        return n

    def _repose(self, q: Keyframe, shift: Sim3) -> None:
        """A keyframe queued before the correction: move it like its neighbours, then refine on its points."""
        S = sim3_from_se3(q.T_c_w) @ shift
        T = se3_from_sim3(S)
        idx = np.flatnonzero(q.point_ids >= 0)
        pids = q.point_ids[idx]
        ok = self.map.valid[pids]
        idx, pids = idx[ok], pids[ok]
        if len(idx) >= 10:
            isig2 = 1.0 / self._sig2(q.feats.octave[idx])
            T2, inl = optimize_pose(T, self.map.pos[pids], q.feats.un[idx], isig2, self.camera.K)
            if inl.sum() >= 10:
                T = T2
        q.T_c_w = T


def attach_back_end(mapper: Any, smap: SlamMap, camera: CameraModel, level_sigma2: Arr,
                    db: KeyframeDatabase | None, *, culling: bool, culling_ratio: float, loop_closing: bool,
                    min_consistency: int = 3, min_matches: int = 40, global_ba_iterations: int = 0,
                    covisibility_weights: bool = False,
                    record: Callable[[str, float, float], None] | None = None) -> LoopCloser | None:
    """Add keyframe culling and place recognition / loop closing to a local mapper's per-keyframe steps.

    Without loop closing, each mapped keyframe still enters the database (for relocalization)."""
    from fusionkit.plugins.orb_tracker.culling import cull_keyframes

    stats: dict[str, int] = mapper.stats
    if culling:
        def cull(kf: Keyframe) -> None:
            n = cull_keyframes(smap, kf, culling_ratio, on_cull=(lambda k: db.erase(k.id)) if db is not None else None)
            stats["keyframes_culled"] = stats.get("keyframes_culled", 0) + n

        mapper.after_keyframe.append(("keyframe_culling", cull))
    if db is None:
        return None
    if not loop_closing:
        def add(kf: Keyframe) -> None:
            if not kf.bad:
                db.add(kf.id, db.voc.transform(kf.feats.desc))

        mapper.after_keyframe.append(("place_recognition", add))
        return None
    closer = LoopCloser(smap, camera, level_sigma2, db, min_consistency=min_consistency, min_matches=min_matches,
                        global_ba_iterations=global_ba_iterations, covisibility_weights=covisibility_weights,
                        stats=stats, record=record,
                        queued=mapper.queued,
                        # its own thread only beside a free-running mapping thread; inline and pipelined
                        # mapping must stay repeatable, so there it is solved and merged at once
                        threaded=lambda: bool(mapper.threaded) and not getattr(mapper, "pipelined", False))
    mapper.after_keyframe.append(("loop_closing", closer.process))
    return closer
