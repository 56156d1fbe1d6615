"""Local mapping: keyframe insertion, new map points by triangulation, point culling, local BA.

Runs in one of three ways (the tracker's ``mapping``):

* inline (``process_pending``): right after each keyframe, in the tracking thread (deterministic);
* a background thread (``LocalMapper.start()``), so that tracking never waits for it; what tracking sees
  of the map then depends on how far the thread has got (timing);
* pipelined (``LocalMapper.start(pipelined=True)``): a background thread whose effects on the map come at
  fixed points of the tracking, so that runs are repeatable and still overlap.  For keyframe ``k`` the
  thread first inserts it, culls recent points, triangulates and fuses (the tracker waits for this before
  it touches the map in the frame after the keyframe: only that frame's ORB extraction overlaps), reads
  the local BA problem, and then solves the BA while tracking goes on.  The solution, keyframe culling and
  loop closing of ``k`` go into the map when the next keyframe ``k + 1`` arrives (again while tracking is
  held out of the map), before ``k + 1`` is inserted; ``k + 1`` first follows its reference keyframe's BA
  correction.  So every frame is tracked on the same map whatever the thread's speed: tracking sees
  keyframe ``k``'s new points from the frame after it, and its BA correction from the frame after ``k + 1``.

Timings are recorded as profiler tasks of the node.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from itertools import chain

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import inv_se3
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.matching import TH_LOW, match_pairs, match_windowed
from fusionkit.plugins.orb_tracker.optimize import (
    CHI2_2DOF,
    BAProblem,
    orthonormalize,
    project_points,
    solve_local_ba,
    triangulate,
)
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["LocalMapper", "bundle_adjust"]

log = logging.getLogger(__name__)
Arr = NDArray[np.float64]


def bundle_adjust(smap: SlamMap, camera: CameraModel, level_sigma2: Arr, opt: list[Keyframe],
                  *, fix_first: bool = False, max_nfev: int = 15,
                  should_stop: Callable[[], bool] | None = None, remove_outliers: bool = True) -> int:
    """Local BA over the keyframes ``opt`` and all their points; keyframes that only see those
    points are held fixed.  Bad observations (chi2 > 5.991) are removed afterwards (``remove_outliers``).
    Returns the number of observations removed.
    """
    setup = ba_setup(smap, level_sigma2, opt, fix_first=fix_first)
    if setup is None:
        return 0
    solution = solve_local_ba(setup.prob, camera.K, max_iterations=max_nfev, should_stop=should_stop)
    return ba_apply(smap, setup, solution, remove_outliers=remove_outliers)


@dataclass
class BASetup:
    """A local BA read from the map (:func:`ba_setup`): the problem, and where its results go back."""

    prob: BAProblem
    kf_list: list[Keyframe]
    fixed: NDArray[np.bool_]
    pids_all: NDArray[np.int64]
    obs_kf: NDArray[np.intp]
    obs_pt: NDArray[np.intp]


def ba_setup(smap: SlamMap, level_sigma2: Arr, opt: list[Keyframe], *, fix_first: bool = False) -> BASetup | None:
    """The local BA of :func:`bundle_adjust` as read from the map now (None: nothing to optimize).  The
    problem is a copy: it can be solved while the map changes, and :func:`ba_apply` writes the result."""
    with smap.lock:
        opt = [kf for kf in opt if not kf.bad]
        if not opt:
            return None
        pids_all = np.unique(np.concatenate([kf.point_ids[kf.point_ids >= 0] for kf in opt]))
        pids_all = pids_all[smap.valid[pids_all]]
        if len(pids_all) == 0:
            return None
        opt_ids = {kf.id for kf in opt}
        kf_list = list(opt)
        # every observation of those points, point by point in the map's order: keyframe id, keypoint
        obs = list(map(smap.obs.__getitem__, pids_all.tolist()))
        counts = np.fromiter(map(len, obs), dtype=np.intp, count=len(obs))
        total = int(counts.sum())
        kids = np.fromiter(chain.from_iterable(obs), dtype=np.int64, count=total)
        kp = np.fromiter(chain.from_iterable(map(dict.values, obs)), dtype=np.intp, count=total)
        owner = np.repeat(np.arange(len(obs), dtype=np.intp), counts)
        # slots: the keyframes to optimize, then the other (good) observers in the order they first appear
        slot_of = {kf.id: s for s, kf in enumerate(kf_list)}
        uk, first_at = np.unique(kids, return_index=True)
        for kid in uk[np.argsort(first_at, kind="stable")].tolist():
            if kid not in slot_of:
                other = smap.keyframes.get(kid)
                if other is not None and not other.bad:
                    slot_of[kid] = len(kf_list)
                    kf_list.append(other)
        slot = np.array([slot_of.get(k, -1) for k in uk.tolist()], dtype=np.intp)[np.searchsorted(uk, kids)]
        keep = slot >= 0
        poses = np.stack([kf.T_c_w for kf in kf_list])
        fixed = np.array([kf.id not in opt_ids for kf in kf_list])
        if fix_first or not fixed.any():
            first = int(np.argmin([kf.id for kf in kf_list]))
            fixed[first] = True
        okf = slot[keep]
        opt_pt = owner[keep]
        oi = kp[keep]
        uv = np.empty((len(okf), 2))
        octv = np.empty(len(okf), dtype=np.int64)
        for s, kf in enumerate(kf_list):
            sel = okf == s
            uv[sel] = kf.feats.un[oi[sel]]
            octv[sel] = kf.feats.octave[oi[sel]]
        rel = tuple((s, slot_of[kf.motion_prior[0]], kf.motion_prior[1], kf.motion_prior[2])
                    for s, kf in enumerate(kf_list) if kf.motion_prior is not None and kf.motion_prior[0] in slot_of)
        prob = BAProblem(poses, fixed, smap.pos[pids_all].copy(), okf, opt_pt, uv,
                         1.0 / np.sqrt(level_sigma2[np.minimum(octv, len(level_sigma2) - 1)]), rel)
    log.debug("BA: %d kfs (%d fixed), %d points, %d obs", len(kf_list), int(fixed.sum()), len(pids_all), len(okf))
    return BASetup(prob, kf_list, fixed, pids_all, okf, opt_pt)


def ba_apply(smap: SlamMap, setup: BASetup, solution: tuple[Arr, Arr, NDArray[np.bool_]], *,
             remove_outliers: bool = True) -> int:
    """Write a solved :func:`ba_setup` problem back: free poses, the points still in the map, and (with
    ``remove_outliers``) the observations over the chi-square bound taken out; returns how many."""
    kf_list, fixed, pids_all, okf, opt_pt = setup.kf_list, setup.fixed, setup.pids_all, setup.obs_kf, setup.obs_pt
    new_poses, new_pts, ok = solution
    with smap.lock:
        for s, kf in enumerate(kf_list):
            if not fixed[s]:
                kf.T_c_w = new_poses[s]
        alive = smap.valid[pids_all]
        smap.pos[pids_all[alive]] = new_pts[alive]
        removed = 0
        for k in (np.flatnonzero(~ok).tolist() if remove_outliers else []):
            pid = int(pids_all[opt_pt[k]])
            if smap.valid[pid]:
                smap.erase_observation(pid, kf_list[okf[k]].id)
                removed += 1
        return removed


class LocalMapper:
    """The back end: takes keyframes from tracking and grows and refines the map around them."""

    def __init__(self, smap: SlamMap, camera: CameraModel, level_sigma2: Arr, *, ba_window: int = 8,
                 neighbours: int = 6, ba_nfev: int = 15, min_parallax_deg: float = 1.14593,
                 widest_first: bool = False, fast_turn_rad_s: float | None = None,
                 fast_turn_new_points: bool = False, fast_turn_min_parallax_deg: float | None = None,
                 record: Callable[[str, float, float], None] | None = None) -> None:
        self.map = smap
        self.camera = camera
        self.level_sigma2 = level_sigma2
        self.ba_window = ba_window
        self.neighbours = neighbours
        self.ba_nfev = ba_nfev
        self.cos_min_parallax = float(np.cos(np.radians(min_parallax_deg)))
        self.widest_first = widest_first
        self.fast_turn_rad_s = fast_turn_rad_s
        self.fast_turn_new_points = fast_turn_new_points
        self.cos_turn_parallax = (None if fast_turn_min_parallax_deg is None
                                  else float(np.cos(np.radians(fast_turn_min_parallax_deg))))
        self._record = record
        self._queue: queue.Queue[Keyframe | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._busy = threading.Event()
        self._points_ready = threading.Condition()
        self._points_ready_id = -1  # newest keyframe whose new map points exist (triangulated, fused)
        self._abort = threading.Event()
        self.recent_points: list[int] = []
        self.pipelined = False
        self._taken: Keyframe | None = None  # pipelined: the keyframe taken from the queue, not yet inserted
        self._follow: dict[int, tuple[Keyframe, Arr]] = {}  # pipelined: kf id -> (reference kf, T_kf_ref)
        self._complete: set[int] = set()  # pipelined: keyframes mapped completely before tracking goes on
        #: pipelined: the keyframe mapped last, its BA problem (None: nothing to optimize) and solution
        self._solved: tuple[Keyframe, BASetup | None, tuple[Arr, Arr, NDArray[np.bool_]] | None] | None = None
        self.error: BaseException | None = None
        self.stats: dict[str, int] = {}
        #: further back-end steps run on every mapped keyframe, in order (keyframe culling, loop closing)
        self.after_keyframe: list[tuple[str, Callable[[Keyframe], object]]] = []

    # ---- threading
    def start(self, *, pipelined: bool = False) -> None:
        """Run the back end in a thread; ``pipelined``: with effects at fixed points (module docstring)."""
        self.pipelined = pipelined
        self._thread = threading.Thread(target=self._run_pipelined if pipelined else self._run,
                                        name="orb_local_mapping", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    @property
    def threaded(self) -> bool:
        return self._thread is not None

    def idle(self) -> bool:
        return not self._busy.is_set() and self._queue.empty()

    def pending(self) -> int:
        return self._queue.qsize()

    def insert(self, kf: Keyframe, *, interrupt_ba: bool = False,
               follow: tuple[Keyframe, Arr] | None = None, complete: bool = False) -> None:
        """Queue a keyframe (tracking calls this; never blocks).  ``interrupt_ba`` stops a running BA.
        ``follow`` (pipelined): the reference keyframe and ``T_kf_ref``, the keyframe's pose relative to it;
        the keyframe follows it when the previous keyframe's BA correction is applied.  ``complete``
        (pipelined): map this keyframe completely (BA, culling, loop closing) before tracking may go on."""
        self._busy.set()
        if interrupt_ba:
            self._abort.set()
        if follow is not None:
            self._follow[kf.id] = follow
        if complete:
            self._complete.add(kf.id)
        self._queue.put(kf)

    def queued(self) -> list[Keyframe]:
        """The keyframes waiting to be mapped (oldest first), with one taken but not yet in the map."""
        with self._queue.mutex:
            waiting = [kf for kf in self._queue.queue if kf is not None]
        taken = self._taken
        return waiting if taken is None else [taken, *waiting]

    def wait_idle(self, timeout_s: float | None = None) -> bool:
        """Block until the queue is empty and no keyframe is being processed; False on timeout."""
        t_end = None if timeout_s is None else time.perf_counter() + timeout_s
        while not self.idle():
            if self._thread is None or not self._thread.is_alive():
                return self.idle()
            if t_end is not None and time.perf_counter() > t_end:
                return False
            time.sleep(0.002)
        return True

    def new_points_ready(self, kf_id: int) -> bool:
        """Whether keyframe ``kf_id`` has been mapped up to its new points (triangulated and fused)."""
        return self._points_ready_id >= kf_id

    def wait_new_points(self, kf_id: int, timeout_s: float) -> bool:
        """Block until keyframe ``kf_id`` has its new map points (or the thread stopped); False on timeout.

        Tracking calls this before it searches the local map of the frames after a keyframe, so that
        what it finds does not depend on how far a slow back end has got."""
        deadline = time.monotonic() + timeout_s
        with self._points_ready:
            while self._points_ready_id < kf_id:
                left = deadline - time.monotonic()
                if left <= 0 or self._thread is None or not self._thread.is_alive() or self.error is not None:
                    return self._points_ready_id >= kf_id
                self._points_ready.wait(min(left, 0.05))
        return True

    def process_pending(self) -> None:
        """Inline mode: handle every queued keyframe now."""
        while not self._queue.empty():
            kf = self._queue.get()
            if kf is not None:
                self._abort.clear()
                self._process(kf)
        self._busy.clear()

    def _run(self) -> None:
        while True:
            kf = self._queue.get()
            if kf is None:
                break
            self._busy.set()
            self._abort.clear()
            try:
                self._process(kf)
            except Exception as exc:  # keep the thread alive; tracking reads the error
                log.exception("local mapping failed on keyframe %d", kf.id)
                self.error = exc
            if self._queue.empty():
                self._busy.clear()

    def _run_pipelined(self) -> None:
        """Pipelined mode (module docstring): per keyframe, finish the previous one (its BA solution,
        keyframe culling, loop closing), map the new one up to its BA problem (tracking waits for both),
        then solve that BA while tracking goes on.  A stop (None) finishes the last keyframe."""
        while True:
            kf = self._queue.get()
            self._busy.set()
            self._taken = kf
            try:
                t0 = time.perf_counter()
                self._finish_solved(kf)
                if kf is None:
                    break
                self._map_until_ba(kf)
                complete = kf.id in self._complete
                self._complete.discard(kf.id)
                if not complete:  # tracking may go on now, while the BA is solved
                    self._signal_points_ready(kf.id)
                setup = self._solved[1] if self._solved is not None else None
                if setup is not None:
                    t1 = time.perf_counter()
                    solution = solve_local_ba(setup.prob, self.camera.K, max_iterations=self.ba_nfev)
                    if self._record is not None:
                        self._record("local_ba", t1, time.perf_counter() - t1)
                    self._solved = (kf, setup, solution)
                if complete:  # as inline: the BA result, culling and loop closing first
                    self._finish_solved(None)
                    self._signal_points_ready(kf.id)
                if self._record is not None:
                    self._record("cycle", t0, time.perf_counter() - t0)
            except Exception as exc:  # keep the thread alive; tracking reads the error
                log.exception("local mapping failed on keyframe %d", -1 if kf is None else kf.id)
                self.error = exc
                self._solved = None
                self._complete.clear()
            finally:
                self._taken = None
            if self._queue.empty():
                self._busy.clear()
        self._busy.clear()

    def _signal_points_ready(self, kf_id: int) -> None:
        with self._points_ready:
            self._points_ready_id = max(self._points_ready_id, kf_id)
            self._points_ready.notify_all()

    def rescale_pending(self, s: float) -> None:
        """Pipelined: scale the BA solution not yet in the map with the map (``Tracker.rescale_map``);
        waits for the solve to end first."""
        self.wait_idle()
        if self._solved is not None and self._solved[2] is not None:
            poses, pts, ok = self._solved[2]
            poses = poses.copy()
            poses[:, :3, 3] *= s
            self._solved = (self._solved[0], self._solved[1], (poses, pts * s, ok))

    def _map_until_ba(self, kf: Keyframe) -> None:
        """Pipelined: the steps of :meth:`_process_steps` before local BA, then the BA problem read
        (``_solved`` holds it, its solution still None)."""
        self._timed("keyframe_insertion", lambda: self._insert(kf))
        self._taken = None
        self._timed("map_point_culling", lambda: self._cull_points(kf))
        self._timed("create_new_map_points", lambda: self._triangulate(kf))
        self._timed("fuse_neighbours", lambda: self._fuse(kf))
        with self.map.lock:
            window = [kf, *self.map.covisible(kf, self.ba_window - 1)]
        t0 = time.perf_counter()
        setup = ba_setup(self.map, self.level_sigma2, window)
        if self._record is not None:
            self._record("local_ba_setup", t0, time.perf_counter() - t0)
        self._solved = (kf, setup, None)

    def _finish_solved(self, nxt: Keyframe | None) -> None:
        """Pipelined: the previous keyframe's BA solution into the map, the next keyframe ``nxt`` moved
        with its reference keyframe, then the previous keyframe's after-steps (culling, loop closing)."""
        prev: Keyframe | None = None
        moved = False
        if self._solved is not None:
            prev, setup, solution = self._solved
            self._solved = None
            if setup is not None and solution is not None:
                t0 = time.perf_counter()
                n = ba_apply(self.map, setup, solution)
                if self._record is not None:
                    self._record("local_ba_apply", t0, time.perf_counter() - t0)
                self.stats["ba_removed_obs"] = self.stats.get("ba_removed_obs", 0) + n
                moved = True
        if nxt is not None and nxt.id in self._follow:
            ref, T_kf_ref = self._follow.pop(nxt.id)
            if moved and not ref.bad:  # (nothing moved: the keyframe's pose is as tracked)
                with self.map.lock:
                    nxt.T_c_w = orthonormalize(T_kf_ref @ ref.T_c_w)
        if prev is not None:
            for name, step in self.after_keyframe:
                self._timed(name, lambda step=step: step(prev))  # type: ignore[misc]

    def _timed(self, name: str, fn: Callable[[], object]) -> object:
        t0 = time.perf_counter()
        out = fn()
        if self._record is not None:
            self._record(name, t0, time.perf_counter() - t0)
        return out

    # ---- the work
    def _process(self, kf: Keyframe) -> None:
        t0 = time.perf_counter()
        self._process_steps(kf)
        if self._record is not None:
            self._record("cycle", t0, time.perf_counter() - t0)

    def _process_steps(self, kf: Keyframe) -> None:
        self._timed("keyframe_insertion", lambda: self._insert(kf))
        self._timed("map_point_culling", lambda: self._cull_points(kf))
        self._timed("create_new_map_points", lambda: self._triangulate(kf))
        self._timed("fuse_neighbours", lambda: self._fuse(kf))
        with self._points_ready:
            self._points_ready_id = max(self._points_ready_id, kf.id)
            self._points_ready.notify_all()
        if self._queue.empty():
            self._timed("local_ba", lambda: self._local_ba(kf))
        for name, step in self.after_keyframe:
            self._timed(name, lambda step=step: step(kf))  # type: ignore[misc]

    def _insert(self, kf: Keyframe) -> None:
        self.map.add_keyframe(kf)
        self.map.add_observations(kf)
        self.map.covisible(kf, 1)

    def _cull_points(self, kf: Keyframe) -> None:
        smap = self.map
        keep = []
        with smap.lock:
            for pid in self.recent_points:
                if not smap.valid[pid]:
                    continue
                ratio = smap.found[pid] / max(smap.visible[pid], 1)
                age = kf.id - smap.first_kf[pid]
                nobs = len(smap.obs[pid])
                if ratio < 0.25 or (age >= 2 and nobs <= 2):
                    self.stats["culled_ratio" if ratio < 0.25 else "culled_obs"] = self.stats.get(
                        "culled_ratio" if ratio < 0.25 else "culled_obs", 0) + 1
                    smap.erase_point(pid)
                elif age < 3:
                    keep.append(pid)
        self.recent_points = keep

    def _triangulate(self, kf: Keyframe) -> None:
        smap = self.map
        K = self.camera.K
        fast = self.fast_turn_rad_s
        if fast is not None and kf.turn_rate_rad_s > fast and not self.fast_turn_new_points:
            self.stats["fast_turn_keyframes"] = self.stats.get("fast_turn_keyframes", 0) + 1
            return
        with smap.lock:
            neigh = smap.covisible(kf, self.neighbours)
            depth = smap.median_depth(kf)
        Rwc1 = kf.T_c_w[:3, :3].T
        c1 = kf.centre_w
        if fast is not None and self.cos_turn_parallax is None:
            neigh = [o for o in neigh if o.turn_rate_rad_s <= fast]
        if self.widest_first:  # the widest baselines claim the keypoints first: better-conditioned depths
            neigh.sort(key=lambda o: -float(np.linalg.norm(o.centre_w - c1)))
        created = 0
        for other in neigh:
            c2 = other.centre_w
            if np.linalg.norm(c2 - c1) / max(depth, 1e-9) < 0.01:
                continue
            free1 = np.flatnonzero(kf.point_ids < 0)
            free2 = np.flatnonzero(other.point_ids < 0)
            if len(free1) < 8 or len(free2) < 8:
                continue
            # fundamental matrix from the poses: F21 = K^-T [t21]x R21 K^-1
            T21 = other.T_c_w @ inv_se3(kf.T_c_w)
            R21, t21 = T21[:3, :3], T21[:3, 3]
            tx = np.array([[0, -t21[2], t21[1]], [t21[2], 0, -t21[0]], [-t21[1], t21[0], 0]])
            Kinv = np.linalg.inv(K)
            F21 = Kinv.T @ tx @ R21 @ Kinv
            u1 = np.hstack([kf.feats.un[free1], np.ones((len(free1), 1))]).astype(np.float32)
            u2 = np.hstack([other.feats.un[free2], np.ones((len(free2), 1))]).astype(np.float32)
            lines = u1 @ F21.T.astype(np.float32)  # epipolar lines in the other image, one per query
            lines /= np.maximum(np.linalg.norm(lines[:, :2], axis=1, keepdims=True), 1e-12)
            dist = lines @ u2.T  # signed point-line distances, pixels
            sig2 = self.level_sigma2[np.minimum(other.feats.octave[free2], len(self.level_sigma2) - 1)]
            mask = dist * dist < (3.84 * sig2).astype(np.float32)[None, :]
            o1 = kf.feats.octave[free1].astype(np.int8)
            o2 = other.feats.octave[free2].astype(np.int8)
            mask &= np.abs(o1[:, None] - o2[None, :]) <= 1
            pq, pt = np.nonzero(mask)
            qi, ti = match_pairs(kf.feats.desc[free1], other.feats.desc[free2], pq, pt, ratio=0.7,
                                 max_dist=TH_LOW)
            if len(qi) == 0:
                continue
            i1, i2 = free1[qi], free2[ti]
            xn1 = self.camera.normalized(kf.feats.un[i1])
            xn2 = self.camera.normalized(other.feats.un[i2])
            X = triangulate(kf.T_c_w, other.T_c_w, xn1, xn2)
            # parallax, depth and reprojection checks
            r1 = np.hstack([xn1, np.ones((len(xn1), 1))]) @ Rwc1.T
            r2 = np.hstack([xn2, np.ones((len(xn2), 1))]) @ other.T_c_w[:3, :3]
            cosp = (r1 * r2).sum(1) / (np.linalg.norm(r1, axis=1) * np.linalg.norm(r2, axis=1))
            uv1, z1 = project_points(kf.T_c_w, X, K)
            uv2, z2 = project_points(other.T_c_w, X, K)
            s1 = self.level_sigma2[np.minimum(kf.feats.octave[i1], len(self.level_sigma2) - 1)]
            s2 = self.level_sigma2[np.minimum(other.feats.octave[i2], len(self.level_sigma2) - 1)]
            e1 = ((uv1 - kf.feats.un[i1]) ** 2).sum(1) / s1
            e2 = ((uv2 - other.feats.un[i2]) ** 2).sum(1) / s2
            cos_min = self.cos_min_parallax
            if fast is not None and other.turn_rate_rad_s > fast and self.cos_turn_parallax is not None:
                cos_min = min(cos_min, self.cos_turn_parallax)  # the partner's pose is from a fast turn
            good = (cosp < cos_min) & (z1 > 0) & (z2 > 0) & (e1 < CHI2_2DOF) & (e2 < CHI2_2DOF)
            good &= np.all(np.isfinite(X), axis=1)
            log.debug("kf %d-%d: free %d/%d mask %d matches %d cos %d z %d e %d good %d", kf.id, other.id,
                      len(free1), len(free2), int(mask.sum()), len(qi), int((cosp < self.cos_min_parallax).sum()),
                      int(((z1 > 0) & (z2 > 0)).sum()), int(((e1 < CHI2_2DOF) & (e2 < CHI2_2DOF)).sum()),
                      int(good.sum()))
            if not good.any():
                continue
            with smap.lock:
                # the keypoints may have been claimed meanwhile (another neighbour, or fusion)
                still = (kf.point_ids[i1[good]] < 0) & (other.point_ids[i2[good]] < 0)
                g = np.flatnonzero(good)[still]
                if len(g) == 0:
                    continue
                ids = smap.add_points(X[g], kf.feats.desc[i1[g]], other, i2[g], kf, i1[g])
            self.recent_points.extend(ids.tolist())
            self.stats["created"] = self.stats.get("created", 0) + len(ids)
            created += len(ids)
        log.debug("keyframe %d: %d new map points", kf.id, created)

    def _project_into(self, src: Keyframe, dst: Keyframe) -> int:
        """Add observations in ``dst`` of ``src``'s points it does not see yet (search by projection)."""
        smap = self.map
        with smap.lock:
            idx = np.flatnonzero(src.point_ids >= 0)
            pids = src.point_ids[idx]
            keep = smap.valid[pids] & ~np.isin(pids, dst.point_ids)
            idx, pids = idx[keep], pids[keep]
            if len(pids) == 0:
                return 0
            X = smap.pos[pids].copy()
            desc = smap.desc[pids].copy()
        uv, z = project_points(dst.T_c_w, X, self.camera.K)
        lo, hi = dst.feats.un.min(0), dst.feats.un.max(0)
        inside = (z > 0) & np.all(uv >= lo, axis=1) & np.all(uv <= hi, axis=1)
        sel = np.flatnonzero(inside)
        if len(sel) == 0:
            return 0
        octv = src.feats.octave[idx[sel]].astype(np.int64)
        radius = 3.0 * self.level_sigma2[np.minimum(octv, len(self.level_sigma2) - 1)] ** 0.5
        q, t = match_windowed(uv[sel], desc[sel], dst.feats, radius, oct_lo=octv - 2, oct_hi=octv + 2,
                              max_dist=TH_LOW, ratio=0.8, available=dst.point_ids < 0)
        if len(q) == 0:
            return 0
        s2 = self.level_sigma2[np.minimum(dst.feats.octave[t], len(self.level_sigma2) - 1)]
        e2 = ((uv[sel[q]] - dst.feats.un[t]) ** 2).sum(1) / s2
        good = e2 < CHI2_2DOF
        q, t = q[good], t[good]
        with smap.lock:
            added = 0
            for pid, kp in zip(pids[sel[q]].tolist(), t.tolist(), strict=True):
                if smap.valid[pid] and dst.point_ids[kp] < 0 and dst.id not in smap.obs[pid]:
                    dst.point_ids[kp] = pid
                    smap.obs[pid][dst.id] = kp
                    added += 1
        return added

    def _fuse(self, kf: Keyframe) -> None:
        with self.map.lock:
            neigh = self.map.covisible(kf, self.neighbours)
        added = 0
        for other in neigh:
            added += self._project_into(kf, other)
            added += self._project_into(other, kf)
        self.stats["fused_obs"] = self.stats.get("fused_obs", 0) + added

    def _local_ba(self, kf: Keyframe) -> None:
        with self.map.lock:
            window = [kf, *self.map.covisible(kf, self.ba_window - 1)]
        n = bundle_adjust(self.map, self.camera, self.level_sigma2, window, max_nfev=self.ba_nfev,
                          should_stop=self._abort.is_set if self.threaded else None)
        self.stats["ba_removed_obs"] = self.stats.get("ba_removed_obs", 0) + n
