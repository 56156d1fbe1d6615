"""Tracking: one frame in, a pose and a state out (initializing, ok, lost).

Per frame: ORB extraction; while no map, two-view initialization; then a constant-velocity motion
model (or an external prior) predicts the pose, the last frame's points are searched by projection,
the pose is refined by a robust pose-only optimization, and the local map (points of the covisible
keyframes) is searched and optimized again.  When the motion model fails, the reference keyframe is
matched by descriptors; when that fails, the frame is lost and relocalization (PnP RANSAC against
every map point) is tried on the following frames.  Keyframes go to the local mapper.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import inv_se3
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.features import Features, OrbExtractor
from fusionkit.plugins.orb_tracker.initializer import reconstruct
from fusionkit.plugins.orb_tracker.loop_closing import LoopCloser, attach_back_end
from fusionkit.plugins.orb_tracker.mapping import LocalMapper, bundle_adjust
from fusionkit.plugins.orb_tracker.matching import (
    TH_HIGH,
    TH_LOW,
    match_brute_force,
    match_windowed,
    orientation_consistent,
)
from fusionkit.plugins.orb_tracker.optimize import optimize_pose, orthonormalize, project_points
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap
from fusionkit.plugins.orb_tracker.turn_scale import TurnCorrection, TurnScaleKeeper, rescale_turn
from fusionkit.plugins.orb_tracker.vocabulary import KeyframeDatabase, Vocabulary, default_vocabulary

__all__ = ["Frame", "Tracker"]

log = logging.getLogger(__name__)
Arr = NDArray[np.float64]

INITIALIZING, OK, LOST = "initializing", "ok", "lost"

#: Longest wait (seconds) of a frame's local-map search for the new map points of the keyframe that
#: tracking inserted last (thread mapping): bounds a stalled back end, never reached by a working one.
NEW_POINTS_WAIT_S = 5.0


@dataclass
class Frame:
    """A tracked frame: features, pose ``T_c_w`` and the map point matched to each keypoint (-1: none)."""

    t_ns: int
    feats: Features
    T_c_w: Arr
    point_ids: NDArray[np.int64]
    ref_kf: Keyframe | None = None
    T_rel: Arr | None = None  # T_c_refkf: pose relative to the reference keyframe when tracked

    def refresh(self) -> None:
        """Follow the reference keyframe after the back end moved it (ORB-SLAM's UpdateLastFrame)."""
        if self.ref_kf is not None and self.T_rel is not None and not self.ref_kf.bad:
            self.T_c_w = orthonormalize(self.T_rel @ self.ref_kf.T_c_w)


def _rescaled_prior(prior: tuple[int, Arr, Arr], s: float) -> tuple[int, Arr, Arr]:
    """A keyframe's motion prior in a map scaled by ``s``: translation times ``s``, its information / s^2."""
    T = prior[1].copy()
    T[:3, 3] *= s
    info = prior[2].copy()
    info[:3, :] /= s
    info[:, :3] /= s
    return prior[0], T, info


def _null_task(name: str) -> contextlib.AbstractContextManager[None]:
    return contextlib.nullcontext()


class Tracker:
    """Monocular ORB tracking with a map and a local mapper (see the module docstring)."""

    def __init__(self, cfg: OrbTrackerConfig, camera: CameraModel,
                 task: Callable[[str], Any] = _null_task,
                 record: Callable[[str, float, float], None] | None = None) -> None:
        self.cfg = cfg
        self.camera = camera
        self.task = task
        self._record = record
        self.extractor = OrbExtractor(cfg.n_features, cfg.scale_factor, cfg.n_levels, cfg.fast_threshold,
                                      cfg.grid_cols, cfg.grid_rows, min_fast_threshold=cfg.min_fast_threshold)
        self.sigma2 = self.extractor.level_sigma2
        self.counters: dict[str, int] = {}
        self.vocabulary: Vocabulary | None = None
        if cfg.loop_closing or cfg.relocalize:
            self.vocabulary = Vocabulary.load(cfg.vocabulary) if cfg.vocabulary else default_vocabulary()
        self._reset_map()

    # ---- state
    def _reset_map(self, smap: SlamMap | None = None) -> None:
        old = getattr(self, "mapper", None)
        if old is not None:
            old.stop()
        old_closer = getattr(self, "loop_closer", None)
        if old_closer is not None:
            old_closer.close(wait=False)  # a global BA of the dropped map is dropped with it
        self.map = smap if smap is not None else SlamMap()
        self.mapper = LocalMapper(self.map, self.camera, self.sigma2, ba_window=self.cfg.ba_window,
                                  neighbours=self.cfg.triangulation_neighbours, ba_nfev=self.cfg.ba_iterations,
                                  min_parallax_deg=self.cfg.triangulation_min_parallax_deg,
                                  widest_first=self.cfg.triangulation_widest_first,
                                  fast_turn_rad_s=self.cfg.fast_turn_rad_s,
                                  fast_turn_new_points=self.cfg.fast_turn_new_points,
                                  fast_turn_min_parallax_deg=self.cfg.fast_turn_min_parallax_deg,
                                  record=self._record)
        self.db = KeyframeDatabase(self.vocabulary) if self.vocabulary is not None else None
        self.loop_closer: LoopCloser | None = attach_back_end(
            self.mapper, self.map, self.camera, self.sigma2, self.db, culling=self.cfg.keyframe_culling,
            culling_ratio=self.cfg.keyframe_culling_ratio, loop_closing=self.cfg.loop_closing,
            min_consistency=self.cfg.loop_min_consistency, min_matches=self.cfg.loop_min_matches,
            global_ba_iterations=self.cfg.loop_global_ba_iterations,
            covisibility_weights=self.cfg.loop_covisibility_weights, record=self._record)
        if self.cfg.mapping in ("thread", "pipelined"):
            self.mapper.start(pipelined=self.cfg.mapping == "pipelined")
        self.state = INITIALIZING if not self.map.keyframes else LOST
        if self.db is not None:
            for kf in self.map.good_keyframes():
                self.db.add(kf.id, self.db.voc.transform(kf.feats.desc))
        self.init_ref: Frame | None = None
        self.init_ref_age = 0
        self.last: Frame | None = None
        self.ref_kf: Keyframe | None = None
        self.velocity: Arr | None = None  # T_cur_last of the last tracked step, per frame
        self.frames_since_kf = 0
        self.lost_frames = 0
        self.T_c_w_last_good = np.eye(4)
        self.n_inliers = 0
        self.scale_samples: list[float] = []
        self._slow_scale_samples: list[float] = []  # the same outside turns with a weighted prior
        self.init_t_ns: tuple[int, int] | None = None  # times of the two keyframes the map started from
        self._awaiting_points: int | None = None  # keyframe id whose new map points tracking waits for
        self.turn_scale = (None if self.cfg.turn_speed_rad_s is None else TurnScaleKeeper(
            self.cfg.turn_speed_rad_s, settle_frames=self.cfg.turn_speed_settle_frames,
            tolerance=self.cfg.turn_speed_tolerance))
        # the weighted priors chained since the reference keyframe: (T_cur_refkf, rotation variance,
        # translation sigma), None when a frame since had none (then the next keyframe gets no motion prior)
        self._prior_chain: tuple[Arr, float, float] | None = None

    def use_map(self, smap: SlamMap) -> None:
        """Track against a stored map (``map_io.load_map``): the state is 'lost' until a relocalization."""
        self._reset_map(smap)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def close(self) -> None:
        self.mapper.stop()
        if self.cfg.mapping == "inline":
            self.mapper.process_pending()
        if self.loop_closer is not None:
            self.loop_closer.close()  # a global BA still running: waited for and merged

    # ---- entry point
    def track(self, t_ns: int, grey: NDArray[np.uint8], prior_T_cur_last: Arr | None = None,
              prior_map_units: bool = False) -> tuple[str, Arr]:
        """Track one grey image; returns (state, ``T_c_w``).  ``prior_T_cur_last``: the camera's
        relative motion since the previous frame from an external source (metres, or this map's units
        when ``prior_map_units``: only such a prior can be a weighted term, ``prior_rotation_std_rad``)."""
        self._pose_prior: tuple[Arr, Arr] | None = None
        with self.task("orb_extract"):
            feats = self.extractor.extract(grey, self.camera)
        self._count("frames")
        if self.mapper.error is not None:
            raise RuntimeError("local mapping thread failed") from self.mapper.error
        if self.state == INITIALIZING:
            with self.task("initialize"):
                self._initialize(t_ns, feats)
            T = self.last.T_c_w if (self.state == OK and self.last is not None) else np.eye(4)
            return self.state, T
        if self.cfg.mapping == "pipelined":  # the back end's map changes since the last keyframe first
            self._wait_for_new_points()
        frame = Frame(t_ns, feats, np.eye(4), -np.ones(len(feats), dtype=np.int64))
        ok = False
        if self.state == OK and self.last is not None:
            with self.map.lock:
                self.last.refresh()
            ok = self._track_ok(frame, prior_T_cur_last, prior_map_units)
        else:
            if self.last is not None and self.lost_frames < self.cfg.recently_lost_frames:
                # recently lost: the motion model carried over the lost frames, searched wide
                with self.task("track_recently_lost"):
                    ok = self._track_recently_lost(frame)
                if ok:
                    self._count("recoveries_by_motion_model")
            if not ok and self.cfg.relocalize:
                with self.task("relocalize"):
                    ok = self._relocalize(frame)
                if ok:
                    self._count("relocalizations")
        if ok:
            with self.task("track_local_map"):
                if self.state != OK:  # just relocalized: a coarse pose, search wider first
                    self._track_local_map(frame, radius_scale=4.0, min_inliers=10)
                ok = self._track_local_map(frame)
        if ok:
            if self.last is not None and self.state == OK:
                self.velocity = orthonormalize(frame.T_c_w @ inv_se3(self.last.T_c_w))
            self.state = OK
            self.lost_frames = 0
            self.last = frame
            self.T_c_w_last_good = frame.T_c_w
            self.frames_since_kf += 1
            if self._need_keyframe(frame):
                with self.task("keyframe_insertion"):
                    self._insert_keyframe(frame)
                if self.ref_kf is not None and self.mapper.threaded:
                    self._awaiting_points = self.ref_kf.id
            if self.ref_kf is not None and frame.ref_kf is not self.ref_kf:
                frame.ref_kf = self.ref_kf
                frame.T_rel = frame.T_c_w @ inv_se3(self.ref_kf.T_c_w)
            if self.mapper.threaded is False:
                self.mapper.process_pending()
            if self.turn_scale is not None:
                self._keep_turn_scale(frame)
            return OK, frame.T_c_w
        self._count("lost_frames")
        if self.turn_scale is not None:
            self.turn_scale.reset()
        self.state = LOST
        self._prior_chain = None
        self.lost_frames += 1
        if (self.lost_frames >= self.cfg.reset_after_lost_frames and self.cfg.mode != "localization"
                and len(self.map.keyframes) <= self.cfg.reset_max_keyframes):
            log.warning("tracking lost for %d frames with a map of %d keyframes: resetting the map",
                        self.lost_frames, len(self.map.keyframes))
            self._count("map_resets")
            self._reset_map()
            return INITIALIZING, self.T_c_w_last_good
        return LOST, self.T_c_w_last_good

    # ---- initialization
    def _initialize(self, t_ns: int, feats: Features) -> None:
        if len(feats) < self.cfg.init_min_matches:
            self._count("init_too_few_features")
            self.init_ref = None
            return
        cur = Frame(t_ns, feats, np.eye(4), -np.ones(len(feats), dtype=np.int64))
        if self.init_ref is None:
            self.init_ref, self.init_ref_age = cur, 0
            return
        self.init_ref_age += 1
        res, reason, n = reconstruct(self.init_ref.feats, feats, self.camera, self.sigma2,
                                     min_points=self.cfg.init_min_points,
                                     min_parallax_deg=self.cfg.init_min_parallax_deg)
        if res is None:
            self._count("init_retries")
            log.debug("initialization: %s", reason)
            if n < self.cfg.init_min_matches or self.init_ref_age >= self.cfg.init_max_frames:
                self.init_ref, self.init_ref_age = cur, 0
            return
        ref = self.init_ref
        kf0 = Keyframe(self.map.new_keyframe_id(), ref.t_ns, np.eye(4), ref.feats,
                       -np.ones(len(ref.feats), dtype=np.int64))
        kf1 = Keyframe(self.map.new_keyframe_id(), t_ns, res.T_cur_ref, feats,
                       -np.ones(len(feats), dtype=np.int64))
        self.map.add_keyframe(kf0)
        self.map.add_keyframe(kf1)
        self.map.add_points(res.points_ref, feats.desc[res.idx_cur], kf0, res.idx_ref, kf1, res.idx_cur)
        bundle_adjust(self.map, self.camera, self.sigma2, [kf0, kf1], fix_first=True, max_nfev=30)
        # scale: median depth of the first keyframe = 1 map unit
        depth = self.map.median_depth(kf0)
        if not np.isfinite(depth) or depth <= 0 or self.map.tracked_points(kf1) < self.cfg.init_min_points // 2:
            self._count("init_rejected_after_ba")
            self._reset_map()
            return
        s = 1.0 / depth
        if self.cfg.init_baseline_m is not None:  # scale hook: a metric baseline from outside
            s = self.cfg.init_baseline_m / max(float(np.linalg.norm(kf1.centre_w - kf0.centre_w)), 1e-12)
            self._count("metric_initializations")
        with self.map.lock:
            self.map.pos[: self.map.n] *= s
            kf1.T_c_w = kf1.T_c_w.copy()
            kf1.T_c_w[:3, 3] *= s
        self.map.covisible(kf0, 1)
        self.map.covisible(kf1, 1)
        n_frames = max(self.init_ref_age, 1)
        step = kf1.T_c_w.copy()
        step[:3, 3] /= n_frames
        self.velocity = step if n_frames == 1 else None
        self.last = Frame(t_ns, feats, kf1.T_c_w.copy(), kf1.point_ids.copy(), kf1, np.eye(4))
        self.ref_kf = kf1
        self.frames_since_kf = 0
        self.state = OK
        self.init_t_ns = (ref.t_ns, t_ns)
        self._count("initializations")
        log.info("initialized (%s, %d points, parallax %.1f deg) after %d frames", res.model,
                 len(res.points_ref), res.parallax_deg, n_frames)

    def rescale_map(self, s: float) -> None:
        """Scale hook: multiply the whole map (points, keyframe and frame positions, velocity) by ``s``.

        Poses are ``T_c_w``: scaling the world by ``s`` scales every translation by ``s``.
        """
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"map scale factor must be positive and finite, got {s!r}")
        if self.mapper.pipelined:
            self.mapper.rescale_pending(s)
        with self.map.lock:
            self.map.pos[: self.map.n] *= s
            for kf in self.map.keyframes.values():
                kf.T_c_w = kf.T_c_w.copy()
                kf.T_c_w[:3, 3] *= s
                if kf.motion_prior is not None:
                    kf.motion_prior = _rescaled_prior(kf.motion_prior, s)
            if self._prior_chain is not None:
                T_ch = self._prior_chain[0].copy()
                T_ch[:3, 3] *= s
                self._prior_chain = (T_ch, self._prior_chain[1], self._prior_chain[2] * s)
            for fr in (self.last,):
                if fr is not None:
                    fr.T_c_w = fr.T_c_w.copy()
                    fr.T_c_w[:3, 3] *= s
                    if fr.T_rel is not None:
                        fr.T_rel = fr.T_rel.copy()
                        fr.T_rel[:3, 3] *= s
            if self.velocity is not None:
                self.velocity = self.velocity.copy()
                self.velocity[:3, 3] *= s
            self.T_c_w_last_good = self.T_c_w_last_good.copy()
            self.T_c_w_last_good[:3, 3] *= s
            self.scale_samples = [x * s for x in self.scale_samples]
            self._slow_scale_samples = [x * s for x in self._slow_scale_samples]
        self._count("map_rescales")

    def _keep_turn_scale(self, frame: Frame) -> None:
        """After a fast turn, scale what the turn created back to the walking speed before it
        (``turn_scale.py``).  A loop correction moves the map under the frames: the speeds measured
        across it mean nothing, so the keeper starts again."""
        assert self.turn_scale is not None
        n_loops = len(self.loop_closer.loops) if self.loop_closer is not None else 0
        if n_loops != getattr(self, "_turn_scale_loops", 0):
            self._turn_scale_loops = n_loops
            self.turn_scale.reset()
        corr = self.turn_scale.step(frame.t_ns, inv_se3(frame.T_c_w)[:3, 3], getattr(self, "_turn_rate", 0.0),
                                    self.map._next_kf, self.map.n)
        if corr is None:
            return
        pids = frame.point_ids[frame.point_ids >= 0]
        if len(pids) and float(np.mean(pids < corr.first_point)) > 0.5:
            # the frame is held mostly by points older than the turn (a map seen before): they set the scale
            self._count("turn_rescales_skipped_old_map")
            return
        self._rescale_turn(corr)

    def _rescale_turn(self, corr: TurnCorrection) -> None:
        """Apply ``corr`` to the map (``turn_scale.rescale_turn``) and to the tracking state."""
        with self.map.lock:
            n_kf, n_pt, cut = rescale_turn(self.map, corr, [*self.map.keyframes.values(), *self.mapper.queued()],
                                           [] if self.last is None else [self.last.point_ids])
            if self.last is not None:
                self.last.T_c_w = corr.moved(self.last.T_c_w)
                if self.last.ref_kf is not None:
                    self.last.T_rel = self.last.T_c_w @ inv_se3(self.last.ref_kf.T_c_w)
                self.T_c_w_last_good = self.last.T_c_w
            if self.velocity is not None:
                self.velocity = self.velocity.copy()
                self.velocity[:3, 3] *= corr.s
        self._count("turn_rescales")
        self._count("turn_rescale_cut_obs", cut)
        log.info("fast turn: scaled %d keyframes and %d points by %.3f (walking speed before the turn), "
                 "%d older observations cut", n_kf, n_pt, corr.s, cut)

    # ---- tracking with a map
    def _predict(self, prior_T_cur_last: Arr | None) -> Arr:
        assert self.last is not None
        V = self.velocity if self.velocity is not None else np.eye(4)
        if prior_T_cur_last is not None and self.cfg.prior_weight != "ignore":
            P = np.eye(4)
            P[:3, :3] = prior_T_cur_last[:3, :3]
            prior_norm = float(np.linalg.norm(prior_T_cur_last[:3, 3]))
            if self.cfg.prior_weight == "full" and len(self.scale_samples) >= 3 and prior_norm > 1e-6:
                P[:3, 3] = prior_T_cur_last[:3, 3] * float(np.median(self.scale_samples[-20:]))
            else:
                P[:3, 3] = V[:3, 3]
            V = P
            self._count("prior_used")
        return orthonormalize(V @ self.last.T_c_w)

    def _weighted_prior(self, frame: Frame, prior: Arr) -> tuple[Arr, Arr] | None:
        """The prior as a term of the pose optimization: the pose it predicts and its information
        (``[rho | phi]``, camera frame), or None when not configured or the turn is slow."""
        assert self.last is not None
        cfg = self.cfg
        dt = (frame.t_ns - self.last.t_ns) * 1e-9
        if cfg.prior_rotation_std_rad is None or dt <= 0:
            return None
        angle = float(np.arccos(np.clip((np.trace(prior[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
        if angle / dt < cfg.prior_min_turn_rad_s:
            return None
        info = np.zeros(6)
        info[3:] = cfg.prior_rotation_std_rad ** -2
        step = prior.copy()
        if cfg.prior_translation_std_frac is not None and len(self._slow_scale_samples) >= 3:
            # the translation at the map's own scale before the turn (the sender's scale may be off)
            step[:3, 3] *= float(np.median(self._slow_scale_samples[-20:]))
            sigma = cfg.prior_translation_std_frac * float(np.linalg.norm(step[:3, 3]))
            info[:3] = max(sigma, 1e-6) ** -2
        self._count("prior_weighted")
        return orthonormalize(step @ self.last.T_c_w), np.diag(info)

    def _track_ok(self, frame: Frame, prior: Arr | None, prior_map_units: bool = False) -> bool:
        assert self.last is not None
        if prior is not None and prior_map_units and self.cfg.prior_weight != "ignore":
            self._pose_prior = self._weighted_prior(frame, prior)
        ch = self._prior_chain
        if self._pose_prior is None or ch is None or self.cfg.prior_keyframe_motion is False:
            self._prior_chain = None
        else:
            assert prior is not None and self.cfg.prior_rotation_std_rad is not None
            w_t = float(self._pose_prior[1][0, 0])
            sig_t = w_t ** -0.5 if w_t > 0 else np.inf  # a step without a translation term: none for the chain
            self._prior_chain = (self._pose_prior[0] @ inv_se3(self.last.T_c_w) @ ch[0],
                                 ch[1] + self.cfg.prior_rotation_std_rad ** 2, ch[2] + sig_t)
        with self.task("track_motion_model"):
            frame.T_c_w = self._predict(prior)
            ok = self._track_last_frame(frame)
        if not ok:
            with self.task("track_reference_keyframe"):
                ok = self._track_reference_keyframe(frame)
            self._count("reference_keyframe_tracking")
        if ok and prior is not None:
            vis = float(np.linalg.norm((frame.T_c_w @ inv_se3(self.last.T_c_w))[:3, 3]))
            pn = float(np.linalg.norm(prior[:3, 3]))
            if pn > 1e-3:
                self.scale_samples.append(vis / pn)
                if self._pose_prior is None:
                    self._slow_scale_samples.append(vis / pn)
        return ok

    def _pose_from_matches(self, frame: Frame, kp_idx: NDArray[np.intp], pids: NDArray[np.int64],
                           min_inliers: int) -> bool:
        if len(kp_idx) < min_inliers:
            return False
        with self.map.lock:
            X = np.take(self.map.pos, pids, axis=0)  # np.take: a copy, several times faster than X[idx]
        isig2 = 1.0 / self.sigma2[np.minimum(frame.feats.octave[kp_idx], len(self.sigma2) - 1)]
        pp = getattr(self, "_pose_prior", None)
        T, inl = optimize_pose(frame.T_c_w, X, np.take(frame.feats.un, kp_idx, axis=0), isig2, self.camera.K,
                               prior_T_c_w=None if pp is None else pp[0],
                               prior_information=None if pp is None else pp[1])
        log.debug("pose optimization: %d matches, %d inliers", len(kp_idx), int(inl.sum()))
        if inl.sum() < min_inliers:
            return False
        frame.T_c_w = T
        frame.point_ids[:] = -1
        frame.point_ids[kp_idx[inl]] = pids[inl]
        self.n_inliers = int(inl.sum())
        return True

    def _track_last_frame(self, frame: Frame) -> bool:
        last = self.last
        assert last is not None
        sel = np.flatnonzero(last.point_ids >= 0)
        with self.map.lock:
            sel = sel[self.map.valid[last.point_ids[sel]]]
            X = np.take(self.map.pos, last.point_ids[sel], axis=0)
        if len(sel) < 10:
            return False
        uv, z = project_points(frame.T_c_w, X, self.camera.K)
        octv = last.feats.octave[sel].astype(np.int64)
        for factor in (1.0, 2.0):
            radius = np.asarray(self.cfg.search_radius_px * factor * self.cfg.scale_factor ** octv, dtype=np.float64)
            q, t = match_windowed(uv, np.take(last.feats.desc, sel, axis=0), frame.feats, radius, oct_lo=octv - 1,
                                  oct_hi=octv + 1, max_dist=TH_HIGH, ratio=np.inf)
            keep = z[q] > 0
            q, t = q[keep], t[keep]
            if last.feats.angle is not None and frame.feats.angle is not None:
                rot_ok = orientation_consistent(last.feats.angle[sel[q]], frame.feats.angle[t])
                q, t = q[rot_ok], t[rot_ok]
            log.debug("last-frame search: %d of %d projected, factor %.0f", len(q), len(sel), factor)
            if len(q) >= 20:
                return self._pose_from_matches(frame, t, last.point_ids[sel[q]], 10)
        return False

    def _track_reference_keyframe(self, frame: Frame) -> bool:
        kf = self.ref_kf
        if kf is None:
            return False
        with self.map.lock:
            sel = np.flatnonzero(kf.point_ids >= 0)
            sel = sel[self.map.valid[kf.point_ids[sel]]]
            pids = kf.point_ids[sel].copy()
        q, t = match_brute_force(kf.feats.desc[sel], frame.feats.desc, ratio=0.75, max_dist=TH_HIGH)
        if len(q) < 15:
            return False
        assert self.last is not None
        frame.T_c_w = self.last.T_c_w.copy()
        return self._pose_from_matches(frame, t, pids[q], 10)

    def _local_points(self, frame: Frame) -> NDArray[np.int64]:
        """Points of the keyframes covisible with the reference keyframe and those seeing the frame's points."""
        smap = self.map
        with smap.lock:
            kfs: dict[int, Keyframe] = {}
            if self.ref_kf is not None and not self.ref_kf.bad:
                kfs[self.ref_kf.id] = self.ref_kf
                for kf in smap.covisible(self.ref_kf, self.cfg.local_keyframes):
                    kfs[kf.id] = kf
            # the newest keyframes too: they may still be in the mapper's queue
            for kf in list(smap.keyframes.values())[-3:]:
                kfs.setdefault(kf.id, kf)
            if not kfs:
                return np.zeros(0, dtype=np.int64)
            # the union of their points, in increasing id (a mask over the map: cheaper than np.unique)
            member = np.zeros(smap.n + 1, dtype=bool)
            for kf in kfs.values():
                member[kf.point_ids] = True  # -1 (no point) marks the spare last entry
            member[-1] = False
            member[: smap.n] &= smap.valid[: smap.n]
            return np.flatnonzero(member)

    def _wait_for_new_points(self) -> None:
        """Let the back end create the new points of the keyframe inserted last before the local map is
        searched: with a slow (starved) mapping thread, the frames after a keyframe would otherwise be
        tracked on a map without them, few points would be found, and the outcome (down to a lost frame)
        would depend on timing.  Costs nothing when the mapper is ahead."""
        kid = self._awaiting_points
        if kid is None:
            return
        self._awaiting_points = None
        if not self.mapper.threaded or self.mapper.new_points_ready(kid):
            return
        with self.task("wait_for_new_points"):  # pipelined: no time limit, the results must not depend on it
            ready = self.mapper.wait_new_points(kid, math.inf if self.cfg.mapping == "pipelined"
                                                else NEW_POINTS_WAIT_S)
        self._count("waited_for_new_points")
        if not ready:
            self._count("new_points_wait_timeouts")
            log.warning("local mapping did not create the new points of keyframe %d within %.1f s", kid,
                        NEW_POINTS_WAIT_S)

    def _track_local_map(self, frame: Frame, radius_scale: float = 1.0, min_inliers: int | None = None) -> bool:
        if len(frame.feats) < self.cfg.min_tracked:
            return False
        self._wait_for_new_points()
        pids = self._local_points(frame)
        is_matched = np.zeros(self.map.n, dtype=bool)
        is_matched[frame.point_ids[frame.point_ids >= 0]] = True
        cand = pids[~is_matched[pids]]
        if len(cand):
            with self.map.lock:
                X = np.take(self.map.pos, cand, axis=0)
                desc = np.take(self.map.desc, cand, axis=0)
                ref_dist = self.map.ref_dist[cand].copy()
                ref_oct = self.map.ref_octave[cand].copy()
            uv, z = project_points(frame.T_c_w, X, self.camera.K)
            (x_lo, y_lo), (x_hi, y_hi) = frame.feats.extent()  # the image's extent
            u, v = uv[:, 0], uv[:, 1]
            inside = (z > 0) & (u >= x_lo - 5) & (v >= y_lo - 5) & (u <= x_hi + 5) & (v <= y_hi + 5)
            centre = inv_se3(frame.T_c_w)[:3, 3]
            dist = np.linalg.norm(X - centre, axis=1)
            pred_f = ref_oct + np.log(ref_dist / np.maximum(dist, 1e-9)) / np.log(self.cfg.scale_factor)
            # in the scale-invariance range of the point: a pyramid level could detect it here
            inside &= (pred_f > -0.8) & (pred_f < self.cfg.n_levels - 0.2)
            pred = np.clip(np.round(pred_f), 0, self.cfg.n_levels - 1).astype(np.int64)
            idx = np.flatnonzero(inside)
            with self.map.lock:
                self.map.visible[cand[idx]] += 1
            available = frame.point_ids < 0
            radius = radius_scale * self.cfg.local_radius_px * self.cfg.scale_factor ** pred[idx]
            q, t = match_windowed(uv[idx], desc[idx], frame.feats, radius, oct_lo=pred[idx] - 1,
                                  oct_hi=pred[idx] + 1, max_dist=TH_HIGH, ratio=0.8, available=available,
                                  ratio_same_level=True)
            frame.point_ids[t] = cand[idx[q]]
        kp = np.flatnonzero(frame.point_ids >= 0)
        log.debug("local map: %d candidates, %d matched in total", len(cand), len(kp))
        need = self.cfg.min_tracked if min_inliers is None else min_inliers
        ok = self._pose_from_matches(frame, kp, frame.point_ids[kp].copy(), need)
        if ok:
            with self.map.lock:
                found = frame.point_ids[frame.point_ids >= 0]
                self.map.found[found] += 1
        return ok

    # ---- keyframes
    def _need_keyframe(self, frame: Frame) -> bool:
        prev_t, self._prev_ok_t_ns = getattr(self, "_prev_ok_t_ns", None), frame.t_ns
        self._turn_rate = 0.0  # the camera's rotation rate over the last tracked step, rad/s
        if prev_t is not None and self.velocity is not None and frame.t_ns > prev_t:
            c = (np.trace(self.velocity[:3, :3]) - 1.0) / 2.0
            self._turn_rate = float(np.arccos(np.clip(c, -1.0, 1.0))) / ((frame.t_ns - prev_t) * 1e-9)
        if self.cfg.mode == "localization":  # the loaded map stays as it is
            return False
        if self.ref_kf is None:
            return True
        if self.frames_since_kf < self.cfg.keyframe_min_frames:
            return False
        fast = self.cfg.fast_turn_rad_s
        if (fast is not None and self._turn_rate > fast and self.frames_since_kf < self.cfg.fast_turn_keyframe_frames
                and self.n_inliers >= 2 * self.cfg.min_tracked):
            return False  # in a fast turn: wider baselines between keyframes, unless tracking runs thin
        live = self.mapper.threaded and self.cfg.mapping == "thread"  # decisions on the back end's progress
        idle = self.mapper.idle() or not live or self.cfg.mapping_max_lag_keyframes == 0
        c1 = self.frames_since_kf >= self.cfg.keyframe_max_frames or idle
        # (the reference keyframe's tracked points are counted only where c2 can decide: a loop over its points)
        c2 = c1 and self.n_inliers > 15 and self.n_inliers < self.cfg.keyframe_ratio * self.map.tracked_points(
            self.ref_kf, 2)
        weak = self.n_inliers < 2 * self.cfg.min_tracked
        lag_ok = self.mapper.pending() <= max(self.cfg.mapping_max_lag_keyframes, 1) - 1 or not live
        return bool((c1 and c2) or weak) and (lag_ok or self.cfg.mapping_max_lag_keyframes == 0)

    def _insert_keyframe(self, frame: Frame) -> None:
        if (self.cfg.mapping == "thread" and self.mapper.threaded and self.cfg.mapping_max_lag_keyframes == 0
                and not self.mapper.idle()):
            with self.task("wait_for_mapping"):
                self.mapper.wait_idle()
            self._count("waited_for_mapping")
        kf = Keyframe(self.map.new_keyframe_id(), frame.t_ns, frame.T_c_w.copy(), frame.feats,
                      frame.point_ids.copy(), turn_rate_rad_s=getattr(self, "_turn_rate", 0.0))
        ch, self._prior_chain = self._prior_chain, (np.eye(4), 0.0, 0.0)
        if ch is not None and self.ref_kf is not None and ch[1] > 0:
            info = np.zeros(6)
            info[3:] = 1.0 / ch[1]
            if np.isfinite(ch[2]):
                info[:3] = max(ch[2], 1e-6) ** -2
            kf.motion_prior = (self.ref_kf.id, orthonormalize(ch[0]), np.diag(info))
            self._count("keyframe_motion_priors")
        follow, complete = None, False
        if self.cfg.mapping == "pipelined":  # the frame's link to the keyframe, before the back end may move it
            if self.ref_kf is not None:
                follow = (self.ref_kf, frame.T_c_w @ inv_se3(self.ref_kf.T_c_w))
            frame.ref_kf, frame.T_rel = kf, frame.T_c_w @ inv_se3(kf.T_c_w)  # (the identity, rounded as inline)
            sync = self.cfg.mapping_complete_turn_rad_s
            complete = sync is not None and kf.turn_rate_rad_s >= sync
            if complete:
                self._count("keyframes_mapped_completely")
        self.mapper.insert(kf, follow=follow, complete=complete)
        self.ref_kf = kf
        self.frames_since_kf = 0
        self._count("keyframes")

    def _track_recently_lost(self, frame: Frame) -> bool:
        assert self.last is not None
        V = self.velocity if self.velocity is not None else np.eye(4)
        T = self.last.T_c_w
        for _ in range(self.lost_frames + 1):
            T = V @ T
        frame.T_c_w = orthonormalize(T)
        return self._track_local_map(frame, radius_scale=4.0, min_inliers=max(10, self.cfg.min_tracked // 2))

    # ---- relocalization
    def _relocalize(self, frame: Frame) -> bool:
        """PnP RANSAC against candidate keyframes: those the place recognition proposes (or, without a
        vocabulary, those sharing most descriptor matches with the frame) and the newest ones; the first
        that yields a pose wins."""
        smap = self.map
        if len(frame.feats) < 30:
            return False
        with smap.lock:
            kfs = smap.good_keyframes()
        if not kfs:
            return False
        by_id = {kf.id: kf for kf in kfs}
        ranked = [k for k in self._relocalization_candidates(frame) if k in by_id][:5]
        for kid in dict.fromkeys([*ranked, *(kf.id for kf in kfs[-3:])]):
            kf = by_id[kid]
            if self._relocalize_against(frame, kf):
                self.ref_kf = kf
                return True
        return False

    def _relocalization_candidates(self, frame: Frame) -> list[int]:
        """Keyframe ids, most likely first: a bag-of-words query of the keyframe database (scores summed
        over covisible groups), or a descriptor vote over every map point when there is no vocabulary."""
        smap = self.map
        if self.db is not None and len(self.db):
            vec = self.db.voc.transform(frame.feats.desc)

            def neighbours(kid: int) -> list[int]:
                kf = smap.keyframes.get(kid)
                return [] if kf is None else [k for k, _ in sorted(kf.covis.items(), key=lambda kv: -kv[1])[:10]]

            return [k for k, _ in self.db.query(vec, neighbours=neighbours, max_results=5)]
        with smap.lock:
            pids = np.flatnonzero(smap.valid[: smap.n])
            desc = smap.desc[pids].copy()
        if len(pids) < 30:
            return []
        _, t = match_brute_force(frame.feats.desc, desc, ratio=0.8, max_dist=TH_LOW + 14)
        votes: dict[int, int] = {}
        with smap.lock:
            for pid in pids[t].tolist():
                for kid in smap.obs[pid]:
                    votes[kid] = votes.get(kid, 0) + 1
        return [k for k, _ in sorted(votes.items(), key=lambda kv: -kv[1])]

    def _relocalize_against(self, frame: Frame, kf: Keyframe) -> bool:
        with self.map.lock:
            sel = np.flatnonzero(kf.point_ids >= 0)
            sel = sel[self.map.valid[kf.point_ids[sel]]]
            pids = kf.point_ids[sel].copy()
            X = self.map.pos[pids].copy()
            desc = self.map.desc[pids].copy()
        if len(pids) < 15:
            return False
        q, t = match_brute_force(frame.feats.desc, desc, ratio=0.75, max_dist=TH_HIGH)
        if len(q) < 15:
            return False
        try:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(X[t], frame.feats.un[q], self.camera.K, None,
                                                     iterationsCount=300, reprojectionError=4.0,
                                                     confidence=0.99, flags=cv2.SOLVEPNP_EPNP)
        except cv2.error:
            return False
        log.debug("relocalization against keyframe %d: %d matches, PnP %s with %d inliers", kf.id, len(q), ok,
                  0 if inl is None else len(inl))
        if not ok or inl is None or len(inl) < 10:
            return False
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = np.asarray(tvec).ravel()
        frame.T_c_w = T
        inl = inl.ravel()
        return self._pose_from_matches(frame, q[inl], pids[t[inl]], 10)
