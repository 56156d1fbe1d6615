"""The ``orb_tracker`` node: camera frames in, camera poses out (with a tracking state on every pose).

Optional inputs: ``prior`` (poses, e.g. IMU dead reckoning or the fusion graph) and ``prior_twist``
(velocities); either gives the motion model the camera's relative motion between two frames.  ``control``
takes :class:`~fusionkit.core.types.PosePrior` feedback (the fusion graph's prediction of the camera in
this tracker's own map, in map units; used first) and :class:`~fusionkit.core.types.MapRescale` (multiply
the current map by a factor, e.g. to make it metric; a rescale of another map is ignored).  After a map
reset the poses carry a new frame id (``<world_frame>_<k>`` for the k-th new map), so that a consumer can
tell the maps apart.  Without ``camera.intrinsics`` in the configuration, the camera of the first frame is
taken from the recording's calibration (``NodeContext.calibration``).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import exp_so3, inv_se3
from fusionkit.core.node import NodeContext
from fusionkit.core.profiling import TaskRecord
from fusionkit.core.types import CameraFrame, MapRescale, PoseEstimate, PosePrior, Record, TwistEstimate
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.features import to_grey
from fusionkit.plugins.orb_tracker.tracking import INITIALIZING, LOST, Tracker

__all__ = ["OrbTracker"]

Arr = np.ndarray


class OrbTracker:
    """Monocular ORB visual SLAM front end with a local-mapping back end (see ``tracking.py``)."""

    plugin_name: ClassVar[str] = "orb_tracker"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[OrbTrackerConfig]] = OrbTrackerConfig
    inputs: ClassVar[dict[str, str]] = {"camera": "camera", "prior": "pose", "prior_twist": "twist",
                                        "control": "control"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("prior", "prior_twist", "control")
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: OrbTrackerConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.camera = CameraModel.from_config(config.camera)
        self.T_body_cam = np.asarray(config.T_body_cam, dtype=float) if config.T_body_cam is not None else None
        self.tracker: Tracker | None = None
        self._camera_looked_up = self.camera is not None
        if self.camera is not None:
            self._start_tracker()
        self._t_last: int | None = None
        self._last_state = INITIALIZING
        self._T_w_c_last = np.eye(4)
        self._prior_poses: deque[tuple[int, Arr]] = deque(maxlen=400)
        self._prior_twists: deque[tuple[int, Arr, Arr]] = deque(maxlen=400)
        self._control_poses: deque[tuple[int, Arr]] = deque(maxlen=400)  # T_map_cam, map units
        self._prior_from_control = False  # the last prior came from `control` (map units)

    def _start_tracker(self) -> None:
        assert self.camera is not None
        self.tracker = Tracker(self.c, self.camera, task=self.ctx.task, record=self._record_task)
        if self.c.map_load is not None:
            self._load_map(self.c.map_load)

    def _camera_from_recording(self, frame: CameraFrame) -> None:
        """No intrinsics configured: take the camera of the first frame from the recording's calibration
        (EuRoC sensor.yaml, KITTI calib.txt, a bag's calibration files), if the reader has it."""
        cams = getattr(self.ctx.calibration, "cameras", None) or {}
        cam = cams.get(frame.camera_id) or cams.get(frame.frame_id)
        if cam is None:
            known = ", ".join(sorted(cams)) or "none"
            self.ctx.log.warning("%s: camera.intrinsics is not set and the recording's calibration has no camera "
                                 "%r (cameras: %s): every frame is reported 'lost'", self.name, frame.camera_id,
                                 known)
            return
        try:
            self.camera = CameraModel.from_calibration(cam)
        except ValueError as exc:
            self.ctx.log.warning("%s: camera %r of the recording's calibration cannot be used (%s): every frame "
                                 "is reported 'lost'", self.name, frame.camera_id, exc)
            return
        self.ctx.log.info("%s: camera %r from the recording's calibration: %s, intrinsics %s, distortion %s",
                          self.name, frame.camera_id, self.camera.model,
                          self.camera.config()["intrinsics"], self.camera.config()["distortion"])
        self.ctx.count("camera_from_recording")
        self._start_tracker()

    def _record_task(self, task: str, start_s: float, duration_s: float) -> None:
        """Back-end timings, appended as records of their own.

        Inline mapping is part of the tracking cycle (``local_mapping/<task>``); a mapping thread is
        reported as ``<node>@<thread>`` with one cycle per keyframe it processed."""
        if not self.ctx.profiler.enabled:
            return
        thread = threading.current_thread()
        if thread is threading.main_thread():
            if task != "cycle":
                self.ctx.profiler.records.append(TaskRecord(self.name, f"local_mapping/{task}", start_s, duration_s))
        else:
            self.ctx.profiler.records.append(TaskRecord(f"{self.name}@{thread.name}", task, start_s, duration_s))

    # ---- inputs
    @property
    def map_frame(self) -> str:
        """Frame id of the current map: ``world_frame``, then ``world_frame_<k>`` after the k-th reset."""
        k = self.tracker.counters.get("map_resets", 0) if self.tracker is not None else 0
        return self.c.world_frame if k == 0 else f"{self.c.world_frame}_{k}"

    def process(self, port: str, record: Record) -> None:
        if port == "control":
            if isinstance(record, PosePrior) and self.c.control_prior:
                if record.frame_id == self.map_frame:
                    self._control_poses.append((record.t_ns, _matrix(record.p_m, record.quat_xyzw)))
                else:
                    self.ctx.count("control_priors_other_map")
            elif isinstance(record, MapRescale):
                self._rescale(record)
            return
        if port == "prior":
            if isinstance(record, PoseEstimate):
                self._prior_poses.append((record.t_ns, record.matrix()))
            return
        if port == "prior_twist":
            if isinstance(record, TwistEstimate):
                self._prior_twists.append((record.t_ns, np.asarray(record.linear_m_s, float),
                                           np.asarray(record.angular_rad_s, float)))
            return
        if not isinstance(record, CameraFrame):
            self.ctx.count("unexpected_records")
            return
        if self._t_last is not None and record.t_ns <= self._t_last:
            self.ctx.count("frames_out_of_order")
            self.ctx.log.warning("%s: frame at t_ns=%d is not after the previous one (%d): skipped", self.name,
                                 record.t_ns, self._t_last)
            return
        t_prev = self._t_last
        self._t_last = record.t_ns
        img = np.asarray(record.image)
        if img.ndim not in (2, 3) or img.size == 0:
            self.ctx.count("frames_unreadable")
            self._emit(record.t_ns, LOST)
            return
        if not self._camera_looked_up:
            self._camera_looked_up = True
            self._camera_from_recording(record)
        if self.tracker is None:
            self.ctx.count("frames_without_calibration")
            self._emit(record.t_ns, LOST)
            return
        prior = self._prior_motion(t_prev, record.t_ns) if t_prev is not None else None
        with self.ctx.task("track"):
            state, T_c_w = self.tracker.track(record.t_ns, to_grey(img), prior, self._prior_from_control)
        if state != self._last_state:
            self.ctx.log.info("%s: tracking %s -> %s at t_ns=%d", self.name, self._last_state, state, record.t_ns)
            self.ctx.count(f"state_{state}")
        self._last_state = state
        if state != LOST:
            self._T_w_c_last = inv_se3(T_c_w)
        self._emit(record.t_ns, state)

    def _rescale(self, rec: MapRescale) -> None:
        """A whole-map scale correction: the map, the last pose and the stored priors in map units."""
        if self.tracker is None or rec.frame_id != self.map_frame or self.tracker.state == INITIALIZING:
            self.ctx.count("control_rescales_other_map")
            return
        k = float(rec.factor)
        mapper = self.tracker.mapper
        if mapper.threaded and not mapper.pipelined:
            mapper.wait_idle()  # no local BA in flight that would write positions in the old units
        elif mapper.threaded:  # a held BA solution would reach the map in the old units
            self.ctx.count("control_rescales_pipelined")
            self.ctx.log.warning("%s: MapRescale with mapping 'pipelined': a local BA solved before it still "
                                 "reaches the map in the old units", self.name)
        try:
            self.tracker.rescale_map(k)
        except ValueError as exc:
            self.ctx.log.warning("%s: MapRescale at t_ns=%d ignored: %s", self.name, rec.t_ns, exc)
            return
        self._T_w_c_last = self._T_w_c_last.copy()
        self._T_w_c_last[:3, 3] *= k
        for i, (t, T) in enumerate(self._control_poses):
            T = T.copy()
            T[:3, 3] *= k
            self._control_poses[i] = (t, T)
        self.ctx.count("control_map_rescales")
        self.ctx.log.info("%s: map %r multiplied by %.5f at t_ns=%d", self.name, rec.frame_id, k, rec.t_ns)

    def _emit(self, t_ns: int, state: str) -> None:
        T = self._T_w_c_last
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        self.ctx.emit("pose", PoseEstimate(t_ns, T[:3, 3].copy(), q, self.map_frame, self.c.camera_frame,
                                           None, state))

    # ---- priors
    def _cam_motion(self, T_b0_b1: Arr) -> Arr:
        """Relative body motion -> the camera's ``T_c1_c0``."""
        T_c0_c1 = T_b0_b1 if self.T_body_cam is None else inv_se3(self.T_body_cam) @ T_b0_b1 @ self.T_body_cam
        return inv_se3(T_c0_c1)

    def _prior_motion(self, t0: int, t1: int) -> Arr | None:
        self._prior_from_control = False
        if self.c.prior_weight == "ignore":
            return None
        if self._control_poses:  # camera poses in this map already: T_c1_c0 directly
            a = _pose_at(self._control_poses, t0, tol_ns=20_000_000)
            b = _pose_at(self._control_poses, t1, tol_ns=20_000_000)
            if self.c.prior_rotation_std_rad is not None:  # with the weighted prior only (measured with it)
                b = self._extrapolated(t1, b)
            if a is not None and b is not None:
                self.ctx.count("control_priors_used")
                self._prior_from_control = True
                return inv_se3(inv_se3(a) @ b)
        if self._prior_poses:
            a = _pose_at(self._prior_poses, t0)
            b = _pose_at(self._prior_poses, t1)
            if a is not None and b is not None:
                return self._cam_motion(inv_se3(a) @ b)
        if self._prior_twists:
            tw = min(self._prior_twists, key=lambda x: abs(x[0] - t1))
            if abs(tw[0] - t1) < 0.5e9:
                dt = (t1 - t0) / 1e9
                T = np.eye(4)
                T[:3, :3] = exp_so3(tw[2] * dt)
                T[:3, 3] = tw[1] * dt
                return self._cam_motion(T)
        return None

    def _extrapolated(self, t1: int, b: Arr | None) -> Arr | None:
        """The sender's pose at ``t1`` when its newest prior is older (its prior for ``t1`` may follow
        this frame): carried on at the motion between its last two priors (a sample at 3.5 rad/s is
        17 mrad, a tenth of a frame's turn)."""
        cp = self._control_poses
        t_new, T_new = cp[-1]
        if b is None or t_new >= t1 or len(cp) < 2 or cp[-2][0] >= t_new:
            return b
        t_old, T_old = cp[-2]
        if t1 - t_new > 4 * (t_new - t_old):
            return b
        step = inv_se3(T_old) @ T_new  # T_old_new, over t_new - t_old
        f = (t1 - t_new) / (t_new - t_old)
        T = np.eye(4)
        T[:3, :3] = exp_so3(f * Rotation.from_matrix(step[:3, :3]).as_rotvec())
        T[:3, 3] = f * step[:3, 3]
        return T_new @ T

    def _load_map(self, path: str) -> None:
        from fusionkit.plugins.orb_tracker.map_io import load_map

        assert self.tracker is not None and self.camera is not None
        smap, header = load_map(path)
        cam = header.get("camera") or {}
        mine = [self.camera.fx, self.camera.fy, float(self.camera.K[0, 2]), float(self.camera.K[1, 2])]
        if cam.get("intrinsics") is not None and not np.allclose(cam["intrinsics"], mine):
            self.ctx.log.warning("%s: map %s was made with camera intrinsics %s, this camera has %s", self.name, path,
                                 cam["intrinsics"], mine)
        self.tracker.use_map(smap)
        self.ctx.log.info("%s: loaded map %s (%d keyframes, %d points), mode %s", self.name, path,
                          header.get("n_keyframes"), header.get("n_points"), self.c.mode)

    def close(self) -> None:
        if self.tracker is not None:
            self.tracker.close()
            if self.c.map_save is not None and self.c.mode == "slam":
                from fusionkit.plugins.orb_tracker.map_io import save_map

                save_map(self.tracker.map, self.c.map_save, camera=self.camera.config() if self.camera else None,
                         features={"n_features": self.c.n_features, "scale_factor": self.c.scale_factor,
                                   "n_levels": self.c.n_levels})
            for key, n in {**self.tracker.counters, **self.tracker.mapper.stats}.items():
                self.ctx.count(key, n)


def _matrix(p: Arr, quat_xyzw: Arr) -> Arr:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    T[:3, 3] = p
    return T


def _pose_at(poses: deque[tuple[int, Arr]], t_ns: int, tol_ns: int = 100_000_000) -> Arr | None:
    """The prior pose nearest ``t_ns`` (within ``tol_ns``), or None."""
    best = min(poses, key=lambda x: abs(x[0] - t_ns))
    return best[1] if abs(best[0] - t_ns) <= tol_ns else None
