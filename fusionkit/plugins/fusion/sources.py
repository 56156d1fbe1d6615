"""Measurement sources of ``fusion_ekf``: records on the measurement ports turned into filter measurements
(models, noise, gates), and the tracker maps behind the visual-pose ports: each map's tie to the world (its
first pose, re-ties after turns and rejections, a first scale from an inertial baseline, a tie known from an
earlier session), the stillness test on the tracker, the prior sent back to the tracker and the map session
written at the end.

No records leave here: :class:`Sources` returns :class:`Measurement` objects for the node to hand to the
engine (or hands map ties to it itself), and the node emits what it computes.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.filters import Filter, chi2_gate
from fusionkit.core.filters.base import initialize_block
from fusionkit.core.filters.inertial import exp_so3_fast
from fusionkit.core.filters.measurements import (
    PoseMeasurement,
    PositionMeasurement,
    VelocityMeasurement,
    VisualPoseMeasurement,
    VisualVelocityMeasurement,
)
from fusionkit.core.frames import Sim3
from fusionkit.core.mapstore import MapSession, MapTie, merge_ties
from fusionkit.core.node import NodeContext
from fusionkit.core.state import Block, State, StateLayout
from fusionkit.core.types import GpsFix, MapRescale, PoseEstimate, PosePrior, Record, TwistEstimate
from fusionkit.plugins.fusion.aiding import velocity_at_imu
from fusionkit.plugins.fusion.config import FusionConfig, SourceConfig
from fusionkit.plugins.fusion.engine import FusionEngine, Measurement
from fusionkit.plugins.fusion.geodesy import EnuOrigin
from fusionkit.plugins.fusion.vi_align import Alignment, VisualInertialWindow

F = NDArray[np.float64]

_ROT = ("roll", "pitch", "yaw")


def scale_block_of(block: str, per_map: bool) -> str:
    """The scale block of visual-map block ``vmap<i>``: ``scale`` for ``vmap0`` (or for every map when
    the maps share one scale), else ``scale<i>``."""
    i = int(block[4:])
    return "scale" if i == 0 or not per_map else f"scale{i}"


def extra_scale_blocks(config: FusionConfig) -> list[Block]:
    """The per-map scale blocks ``scale1 ...`` that ``per_map_scale`` adds to the state."""
    if not config.per_map_scale:
        return []
    return [Block(f"scale{i}", "vector", 1, f"visual units per metre of vmap{i}")
            for i in range(1, config.max_visual_maps)]


@dataclass
class VisualMap:
    """A tracker map tied to the world: its state block, its origin (first position, visual units) and
    recent positions for the stillness check."""

    block: str
    origin: F
    window: deque[tuple[int, F]]
    scale_block: str = "scale"  #: the map's scale block (its own with ``per_map_scale``)
    port: str = ""  #: the source whose poses are in this map
    first_t_ns: int = 0  #: the map's first pose
    keyframes: list[F] = field(default_factory=list)  #: raw tracker positions, every 10th pose
    n: int = 0
    anchor_t_ns: int = 0  #: when the map frame was last tied to the world (``reanchor_s``)
    last_t_ns: int = 0  #: the map's latest pose
    last_R: F | None = None  #: the map's latest camera rotation (R_vmap_cam)
    turned_rad: float = 0.0  #: the camera's rotation since the last anchor, rad
    scale_var_rel: float = 0.0  #: relative scale variance to add with the next fused pose (turns)
    after_turn: bool = False  #: poses were skipped in a fast turn: tie again at the next one
    rescaled_t_ns: int = -(2**62)  #: when the tracker was last told to rescale this map (``map_rescale``)


class Sources:
    """The measurement ports of one ``fusion_ekf`` node: their models and gates, the ENU origin of its GPS
    fixes, and its visual maps.  ``engine`` is set by the node when the filter starts."""

    def __init__(self, name: str, config: FusionConfig, ctx: NodeContext, layout: StateLayout,
                 T_imu_sensor: dict[str, F], session_in: MapSession | None) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.layout = layout
        self.T_imu_sensor = T_imu_sensor
        self.session_in = session_in
        self.engine: FusionEngine | None = None
        self.models = {port: self._model(port, src) for port, src in config.sources.items()}
        self.gates = {port: (None if src.gate_probability >= 1 else chi2_gate(self.models[port].dim,
                                                                                 src.gate_probability))
                      for port, src in config.sources.items()}
        self.enu: EnuOrigin | None = None
        self.vmaps: dict[str, VisualMap] = {}
        self.rejections: dict[str, int] = {}  #: gated-out measurements in a row, per port
        self.prior_map: tuple[str, str, str] | None = None  #: (port, map frame, camera frame) of the latest pose
        self._baseline: dict[str, tuple[F, F]] = {}
        self._warned: set[str] = set()
        self._zupt_model = VelocityMeasurement(layout, frame="world")
        self._windows: dict[str, VisualInertialWindow] = {}  #: visual-inertial alignment per map (frame_id)
        self._aligned_at: dict[str, int] = {}  #: t_ns of each map's latest alignment
        #: maps merged into an older one: frame_id -> (older frame_id, Sim3 raw older <- raw merged)
        self.merged: dict[str, tuple[str, Sim3]] = {}

    def imu(self, t_ns: int, gyro_rad_s: F, accel_m_s2: F) -> None:
        """A raw IMU sample, for the visual-inertial alignments under way."""
        for w in self._windows.values():
            w.imu(t_ns, gyro_rad_s, accel_m_s2)

    def _model(self, port: str, src: SourceConfig) -> Any:
        T = self.T_imu_sensor[port]
        if src.model in ("pose", "visual_pose"):
            # map block chosen per record (frame_id) for visual poses; this one serves dims and gating
            if src.model == "visual_pose" and self.c.max_visual_maps:
                return VisualPoseMeasurement(self.layout, src.measures, T, "vmap0")
            return PoseMeasurement(self.layout, src.measures, T)
        if src.model in ("position", "gps"):
            return PositionMeasurement(self.layout, src.measures, T[:3, 3])
        return VelocityMeasurement(self.layout, [m for m in src.measures], frame=src.velocity_frame)

    def _warn_once(self, key: str, msg: str, *args: Any) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning(msg, *args)


    def noise(self, src: SourceConfig, model: Any, cov: F | None, kind: str) -> F:
        if kind == "pose":
            pm: PoseMeasurement = model
            var = [src.position_std_m**2] * len(pm.pos_axes) + [src.rotation_std_rad**2] * (pm.dim - len(pm.pos_axes))
            R = np.diag(var)
            if src.use_record_covariance and cov is not None and np.asarray(cov).shape == (6, 6):
                rows = list(pm.pos_axes) + ([3, 4, 5] if pm.full_rotation else
                                            [3 + _ROT.index(m) for m in pm.measures if m in _ROT])
                R = np.asarray(cov, dtype=float)[np.ix_(rows, rows)]
            return R
        axes = model.axes
        std = src.velocity_std_m_s if kind == "velocity" else src.position_std_m
        if src.use_record_covariance and cov is not None and np.asarray(cov).shape[0] >= 3:
            return np.asarray(cov, dtype=float)[np.ix_(axes, axes)]
        return np.eye(len(axes)) * std**2

    def measurement(self, port: str, src: SourceConfig, rec: Record) -> tuple[int, Measurement] | None:
        gate = self.gates[port]
        if src.model in ("pose", "visual_pose", "position"):
            if not isinstance(rec, PoseEstimate):
                self.ctx.count(f"{port}_wrong_type")
                return None
            if rec.status in src.skip_status:
                self.ctx.count(f"{port}_skipped")
                return None
            if src.model == "position":
                model = self.models[port]
                z = np.asarray(rec.p_m, dtype=float)[model.axes]
                cov = None if rec.covariance is None else np.asarray(rec.covariance)[:3, :3]
                return rec.t_ns, Measurement(port, model, z, self.noise(src, model, cov, "position"), gate)
            R_meas = Rotation.from_quat(rec.quat_xyzw).as_matrix()
            z_pose = (np.asarray(rec.p_m, dtype=float), R_meas)
            if src.model == "pose" or self.c.max_visual_maps == 0:
                model = self.models[port]
                return rec.t_ns, Measurement(port, model, z_pose, self.noise(src, model, rec.covariance, "pose"),
                                             gate)
            return self._visual(port, src, rec, z_pose, gate)
        if src.model == "gps":
            if not isinstance(rec, GpsFix):
                self.ctx.count(f"{port}_wrong_type")
                return None
            if rec.status < 0:
                self.ctx.count(f"{port}_no_fix")
                return None
            if self.enu is None:
                self.enu = EnuOrigin(rec.latitude_deg, rec.longitude_deg, rec.altitude_m)
            model = self.models[port]
            z = self.enu.enu(rec.latitude_deg, rec.longitude_deg, rec.altitude_m)[model.axes]
            return rec.t_ns, Measurement(port, model, z, self.noise(src, model, rec.covariance_enu_m2, "gps"), gate)
        if not isinstance(rec, TwistEstimate):
            self.ctx.count(f"{port}_wrong_type")
            return None
        model = self.models[port]
        eng = self.engine
        w = np.zeros(3) if eng is None or eng.u is None else eng.u.gyro_rad_s - eng.flt.x["bg"]
        v = velocity_at_imu(self.T_imu_sensor[port], np.asarray(rec.linear_m_s, dtype=float), w)
        return rec.t_ns, Measurement(port, model, v[model.axes], self.noise(src, model, rec.covariance, "velocity"),
                                     gate)

    def _visual(self, port: str, src: SourceConfig, rec: PoseEstimate, z: tuple[F, F],
                gate: float | None) -> tuple[int, Measurement] | None:
        """A tracker pose in its map: the map's first pose ties it to the world (its position becomes
        the map frame's origin, so the tie does not depend on the still unknown scale)."""
        T = self.T_imu_sensor[port]
        if rec.frame_id in self.merged:  # a map merged into an older one: its pose in the older map
            fid, sim = self.merged[rec.frame_id]
            z = (sim.s * sim.R @ z[0] + sim.t, sim.R @ z[1])
            rec = PoseEstimate(rec.t_ns, z[0], Rotation.from_matrix(z[1]).as_quat(), fid, rec.child_frame_id,
                               rec.covariance, rec.status)
            self.ctx.count("visual_poses_of_merged_maps")
        vm = self.vmaps.get(rec.frame_id)
        self._window_pose(port, src, rec, z, T)
        newer = None if vm is None or self.prior_map is None else self.vmaps.get(self.prior_map[1])
        if (self.c.merge_returning_maps != "off" and vm is not None and newer is not None and newer is not vm
                and newer.port == port and newer.first_t_ns > vm.last_t_ns):
            self._merge(port, src, rec, z, vm, newer)
            return None
        if vm is None:
            known = self.session_in.tie(rec.frame_id) if self.session_in is not None else None
            s0: float | None = None
            if known is None and self.c.init.scale_baseline_m is not None:
                s0 = self._baseline_scale(rec.frame_id, T, z[0])
                if s0 is None:
                    return None
            used = {v.block for v in self.vmaps.values()}
            free = [f"vmap{i}" for i in range(self.c.max_visual_maps) if f"vmap{i}" not in used]
            recycled = not free
            block = free[0] if free else ""
            if recycled:
                # the map seen longest ago gives its block to the new one (it is no longer tied)
                old = min(self.vmaps, key=lambda k: self.vmaps[k].last_t_ns)
                self.ctx.count("visual_maps_recycled")
                self._warn_once("vmaps", "more visual maps than max_visual_maps=%d: the block of the map seen "
                                "longest ago is reused (first: %r for %r)", self.c.max_visual_maps, old,
                                rec.frame_id)
                block = self.vmaps.pop(old).block
                self.merged = {f: v for f, v in self.merged.items() if v[0] != old}  # no tie to go through
            origin = np.zeros(3) if known is not None else z[0].copy()
            vm = self.vmaps[rec.frame_id] = VisualMap(block, origin, deque(), scale_block_of(block,
                                                                                             self.c.per_map_scale),
                                                        port, rec.t_ns, anchor_t_ns=rec.t_ns, last_t_ns=rec.t_ns)
            self.ctx.count("visual_maps")
            model = VisualPoseMeasurement(self.layout, src.measures, T, vm.block, vm.scale_block)
            if known is not None:
                self.ctx.count("visual_maps_from_session")
                self.ctx.log.info("visual map %r known from the session: output moves into its world", rec.frame_id)
                m = Measurement(port, model, z, self.noise(src, model, rec.covariance, "pose"), None)
                m.on_apply = self._map_from_session(vm.block, known, T, vm.scale_block)
            else:
                self.ctx.log.info("visual map %r tied to the world as %s (scale block %s) at t_ns=%d", rec.frame_id,
                                  vm.block, vm.scale_block, rec.t_ns)
                m = Measurement(port, model, (np.zeros(3), z[1]), self.noise(src, model, rec.covariance, "pose"),
                                None)
                # a recycled block's own scale starts afresh (a new map's unit is its own)
                fresh = recycled and self.c.per_map_scale and s0 is None
                m.on_apply = self._map_initializer(vm.block, T, src, s0, scale_block=vm.scale_block,
                                                   fresh_scale=fresh)
            m.init_only = True
            return rec.t_ns, m
        vm.n += 1
        t_prev, vm.last_t_ns = vm.last_t_ns, rec.t_ns
        self.prior_map = (port, rec.frame_id, rec.child_frame_id)
        if vm.n % 10 == 0:
            vm.keyframes.append(z[0].copy())
        z_rel = (z[0] - vm.origin, z[1])
        self._visual_still(vm, rec.t_ns, z[0], src)
        handover = self._align(port, rec, vm)
        if handover is not None:
            return handover
        model = VisualPoseMeasurement(self.layout, src.measures, T, vm.block, vm.scale_block)
        R = self.noise(src, model, rec.covariance, "pose")
        if src.metric_noise:  # metres -> visual units at the current scale
            s = float(self.engine.flt.x[vm.scale_block][0]) if self.engine is not None else 1.0
            n_p = len(model.pos_axes)
            R[:n_p, :] *= s
            R[:, :n_p] *= s
        m = Measurement(port, model, z_rel, R, gate)
        turn = 0.0 if vm.last_R is None else float(np.linalg.norm(Rotation.from_matrix(vm.last_R.T @ z[1]).as_rotvec()))
        vm.last_R = z[1]
        vm.turned_rad += turn
        if src.scale_turn_std is not None:
            vm.scale_var_rel += src.scale_turn_std**2 * turn
        dt_s = (rec.t_ns - t_prev) * 1e-9
        if src.turn_skip_rad_s is not None and dt_s > 0 and turn / dt_s > src.turn_skip_rad_s:
            # a fast turn: the IMU carries the pose through it; tie the map again after it
            vm.after_turn = True
            self.ctx.count(f"{port}_skipped_turning")
            return None
        var_rel, vm.scale_var_rel = vm.scale_var_rel, 0.0
        if var_rel > 0:
            m.on_apply = self._scale_diffusion(var_rel, vm.scale_block)
        rejected = self.rejections.get(port, 0)
        due = ((src.reanchor_s is not None and rec.t_ns - vm.anchor_t_ns >= src.reanchor_s * 1e9)
               or (src.reanchor_rotation_rad is not None and vm.turned_rad >= src.reanchor_rotation_rad))
        lost_scale = src.reanchor_after_rejections is not None and rejected >= src.reanchor_after_rejections
        after_turn, vm.after_turn = vm.after_turn, False
        if not (due or lost_scale or after_turn):
            return rec.t_ns, m
        # fuse this pose against the old anchor (unless the old anchor is not to be trusted), then tie the
        # map again at it
        assert self.engine is not None
        if after_turn and not lost_scale:
            self.ctx.count(f"{port}_anchors_after_turn")
        elif not lost_scale:
            result = self.engine.measure(rec.t_ns, m)
            self.ctx.count(f"{port}_{result}")
            self.rejections[port] = rejected + 1 if result == "rejected" else 0
        else:
            self.rejections[port] = 0
            self.ctx.count(f"{port}_scale_resets")
            self.ctx.log.info("visual map %r: %d poses in a row gated out at t_ns=%d: tied again, scale found anew",
                              rec.frame_id, rejected, rec.t_ns)
        vm.origin = z[0].copy()
        vm.anchor_t_ns = rec.t_ns
        vm.turned_rad = 0.0
        anchor = Measurement(port, model, (np.zeros(3), z[1]), R, None, init_only=True)
        # after rejections the map frame is tied anew, rotation included (the tracker's map moved)
        sb = vm.scale_block
        tie = (self._map_initializer(vm.block, T, src, scale_std_frac=src.reanchor_scale_std_frac, scale_block=sb)
               if lost_scale
               else self._map_retie(vm.block, T, src, sb) if src.reanchor_keep_rotation
               else self._map_initializer(vm.block, T, src, scale_block=sb))
        grow = m.on_apply if after_turn and not lost_scale else None

        def re_tie(flt: Filter, z_a: Any) -> None:
            if grow is not None:
                grow(flt, z_a)
            tie(flt, z_a)

        anchor.on_apply = re_tie
        self.engine.measure(rec.t_ns, anchor)
        self.ctx.count(f"{port}_anchors")
        return None

    # -- map merging and whole-map rescales -------------------------------------------------------------
    def _merge(self, port: str, src: SourceConfig, rec: PoseEstimate, z: tuple[F, F], vm: VisualMap,
               newer: VisualMap) -> None:
        """The source's poses are back in an older map ``vm`` after ``newer``: tie the older map again at
        the current estimate (an init-only measurement: the output does not jump; the map keeps its own
        scale; ``correct``: after fusing the pose against the older tie), express the newer map by it
        (``merged``: its later poses are fused in the older map, its session tie follows the older map's)
        and free the newer map's block."""
        assert self.engine is not None
        T = self.T_imu_sensor[port]
        fid_new = next(k for k, v in self.vmaps.items() if v is newer)
        model = VisualPoseMeasurement(self.layout, src.measures, T, vm.block, vm.scale_block)
        R = self.noise(src, model, rec.covariance, "pose")
        if src.metric_noise:
            s, n_p = float(self.engine.flt.x[vm.scale_block][0]), len(model.pos_axes)
            R[:n_p, :] *= s
            R[:, :n_p] *= s
        # raw older <- raw newer from the one camera pose both maps hold now: the measured one in the older
        # map and the filter's in the newer (z_n = o_n + s_n R_wnᵀ (p + R l - p_wn), R_zn = R_wnᵀ R R_is)
        x = self.engine.flt.x
        p_wn, R_wn = x[newer.block]
        s_o, s_n = float(x[vm.scale_block][0]), float(x[newer.scale_block][0])
        z_n = newer.origin + s_n * R_wn.T @ (x["p"] + x["R"] @ T[:3, 3] - p_wn)
        R_on = z[1] @ (R_wn.T @ x["R"] @ T[:3, :3]).T
        k = s_o / s_n
        sim = Sim3(k, R_on, z[0] - k * R_on @ z_n)
        if self.c.merge_returning_maps == "correct":  # the older tie as it was: a loop-closure-like update
            result = self.engine.measure(rec.t_ns, Measurement(port, model, (z[0] - vm.origin, z[1]), R, None))
            self.ctx.count(f"{port}_{result}")
        vm.origin = z[0].copy()
        vm.anchor_t_ns = vm.last_t_ns = rec.t_ns
        vm.turned_rad, vm.scale_var_rel, vm.after_turn, vm.last_R = 0.0, 0.0, False, z[1]
        vm.window.clear()
        anchor = Measurement(port, model, (np.zeros(3), z[1]), R, None, init_only=True)
        anchor.on_apply = self._map_initializer(vm.block, T, src, scale_block=vm.scale_block)
        self.engine.measure(rec.t_ns, anchor)
        self.merged[fid_new] = (rec.frame_id, sim)
        for fid, (into, s2) in list(self.merged.items()):  # maps merged into the newer one follow it
            if into == fid_new:
                self.merged[fid] = (rec.frame_id, sim @ s2)
        del self.vmaps[fid_new]
        self._windows.pop(fid_new, None)
        self.prior_map = (port, rec.frame_id, rec.child_frame_id)
        self.ctx.count("visual_maps_merged")
        self.ctx.log.info("visual map %r: poses back in it after %r at t_ns=%d: tied again, %r merged into it "
                          "(scale ratio %.4f), block %s freed", rec.frame_id, fid_new, rec.t_ns, fid_new, k,
                          newer.block)

    def map_rescale(self, t_ns: int) -> MapRescale | None:
        """A whole-map correction for the tracker's current map (``map_rescale``) when its scale has settled
        away from 1: the filter's scale block, the map's origin, recent positions and merged maps are
        multiplied by the same factor at ``t_ns`` (an init-only measurement, replayed in order), and the
        record returned tells the tracker to do the same to its map."""
        rc = self.c.map_rescale
        if rc is None or self.engine is None or self.prior_map is None:
            return None
        fid = self.prior_map[1]
        vm = self.vmaps.get(fid)
        if (vm is None or vm.n < rc.min_poses or fid in self._windows
                or t_ns - vm.rescaled_t_ns < rc.min_interval_s * 1e9):
            return None
        flt, lay = self.engine.flt, self.layout
        i_s = lay.slice(vm.scale_block).start
        s = float(flt.x[vm.scale_block][0])
        if s <= 0 or np.sqrt(max(float(flt.P[i_s, i_s]), 0.0)) > rc.settled_std_frac * s:
            return None
        if abs(np.log(s)) < np.log1p(rc.deadband_frac):
            return None
        k = 1.0 / s
        sb = vm.scale_block

        def apply(f: Filter, z: Any) -> None:  # s' = k s: the map's metric positions stay as they are
            x, P = f.x.copy(), f.P.copy()
            x[sb] = [k * float(x[sb][0])]
            P[i_s, :] *= k
            P[:, i_s] *= k
            f.x, f.P = x, P

        m = Measurement("map_rescale", self.models[vm.port], None, np.zeros((0, 0)), None, on_apply=apply,
                        init_only=True)
        self.engine.measure(t_ns, m)
        vm.origin = k * vm.origin
        vm.window = deque((t, k * p) for t, p in vm.window)
        vm.keyframes = [k * p for p in vm.keyframes]
        for f2, (into, sim) in list(self.merged.items()):
            if into == fid:
                self.merged[f2] = (into, Sim3(k * sim.s, sim.R, k * sim.t))
        vm.rescaled_t_ns = t_ns
        self.ctx.count("map_rescales_sent")
        self.ctx.log.info("visual map %r: scale %.4f settled (sigma %.2f %%): the tracker is told to multiply its "
                          "map by %.5f at t_ns=%d", fid, s, 100 * np.sqrt(float(flt.P[i_s, i_s])) / s, k, t_ns)
        return MapRescale(t_ns, fid, k)

    # -- visual-inertial alignment ---------------------------------------------------------------------
    def _window_pose(self, port: str, src: SourceConfig, rec: PoseEstimate, z: tuple[F, F], T: F) -> None:
        """Feed a map's pose to its alignment window (started, with the inertial integration, at the map's
        first pose)."""
        vi = self.c.init.visual_inertial
        if vi is None or self.engine is None:
            return
        fid = rec.frame_id
        w = self._windows.get(fid)
        if w is None:
            if fid in self._aligned_at or (self.session_in is not None and self.session_in.tie(fid) is not None):
                return  # done, or known from the session
            x, P, lay = self.engine.flt.x, self.engine.flt.P, self.layout
            iv = lay.slice("v")
            v_std = max(float(np.sqrt(np.max(np.diag(P[iv, iv])))), 1e-3)
            w = self._windows[fid] = VisualInertialWindow(
                x["R"], x["p"], x["v"], x["bg"], T, self.c.gravity_m_s2,
                vi.accel_noise_density or self.c.accel_noise_density, src.position_std_m, src.metric_noise,
                self.c.init.accel_bias_std_m_s2, vi.tilt_std_rad, v_std,
                self.c.accel_random_walk if vi.accel_bias_walk is None else vi.accel_bias_walk, vi.bias_segment_s)
            self._aligned_at[fid] = rec.t_ns
            if self.engine.u is not None:  # the sample the filter holds now
                w.imu(self.engine.t_ns, self.engine.u.gyro_rad_s, self.engine.u.accel_m_s2)
        w.pose(rec.t_ns, z[0], z[1])

    def _align(self, port: str, rec: PoseEstimate, vm: VisualMap) -> tuple[int, Measurement] | None:
        """Align the map's window when due; hand a confident result to the filter (an init-only
        measurement at the pose's time, so that a late pose is replayed in order)."""
        vi = self.c.init.visual_inertial
        w = self._windows.get(rec.frame_id)
        if vi is None or w is None or w.span_s < vi.min_window_s:
            return None
        last = w.span_s >= vi.max_window_s
        if not last and rec.t_ns - self._aligned_at[rec.frame_id] < vi.every_s * 1e9:
            return None
        self._aligned_at[rec.frame_id] = rec.t_ns
        a = w.align()
        if last:
            del self._windows[rec.frame_id]
        if a is None:
            return None
        rel = a.scale_std / a.scale
        self.ctx.count("visual_inertial_alignments")
        if rel > vi.handover_scale_std_frac:
            return None
        if not vi.repeat:
            self._windows.pop(rec.frame_id, None)
        self.ctx.count("visual_inertial_handovers")
        self.ctx.log.info("visual map %r: visual-inertial alignment over %.2f s (%d poses): scale %.5f +- %.2f %%, "
                          "tilt %.4f rad, accel bias %s", rec.frame_id, w.span_s, a.n_poses, a.scale, 100 * rel,
                          a.tilt_rad, np.round(a.ba, 4))
        vm.anchor_t_ns = rec.t_ns
        vm.turned_rad = 0.0
        vm.scale_var_rel = 0.0
        m = Measurement(port, self.models[port], None, np.zeros((0, 0)), None, init_only=True)
        m.on_apply = self._handover(a, vm.block, vm.origin.copy(), a.rotation_rms_rad / np.sqrt(a.n_poses),
                                    vm.scale_block)
        return rec.t_ns, m

    def _handover(self, a: Alignment, block: str, origin: F, rot_std: float, scale_block: str = "scale") -> Any:
        """Replace the filter's position, velocity, attitude, accelerometer bias, scale and the map's tie by
        the alignment's, with its covariance carried through ``∂(state)/∂(unknowns)`` (their correlations
        with the rest of the state dropped); the world yaw keeps the filter's own uncertainty."""
        lay = self.layout
        names = ["p", "v", "R", "ba", scale_block, block]
        idx = lay.indices(names)

        def vals(d: F) -> dict[str, Any]:
            p, v, R, ba, s, R_wv, p_wv = a.values(d, origin)
            return {"p": p, "v": v, "R": R, "ba": ba, scale_block: np.array([s]), block: (p_wv, R_wv)}

        def apply(flt: Filter, z: Any) -> None:
            x, P = flt.x.copy(), flt.P.copy()
            iR = lay.slice("R")
            ez = x["R"].T @ np.array([0.0, 0.0, 1.0])
            cov = np.zeros((19, 19))
            cov[:15, :15] = a.cov
            cov[15, 15] = float(ez @ P[iR, iR] @ ez)
            cov[16:, 16:] = np.eye(3) * rot_std**2
            v0 = vals(np.zeros(19))
            G = np.zeros((len(idx), 19))
            eps = 1e-6
            for i in range(19):
                e = np.zeros(19)
                e[i] = eps
                vp, vn = vals(e), vals(-e)
                G[:, i] = np.concatenate([lay.block(nm).residual(vp[nm], v0[nm])
                                          - lay.block(nm).residual(vn[nm], v0[nm]) for nm in names]) / (2 * eps)
            for nm in names:
                x[nm] = v0[nm]
            P[idx, :] = 0.0
            P[:, idx] = 0.0
            P[np.ix_(idx, idx)] = G @ cov @ G.T
            flt.x, flt.P = x, 0.5 * (P + P.T)

        return apply

    def _map_retie(self, block: str, T: F, src: SourceConfig, scale_block: str = "scale") -> Any:
        """Move a visual map's origin to the current camera position, keeping the map frame's rotation
        (and what the filter knows of it): ``p_wv' = p + R l - R_wv z_p / s`` with the new anchor's
        ``z_p = 0``.  The full Jacobian of the new state, the block's own columns included, carries P."""
        l = T[:3, 3]
        lay = self.layout
        sl = lay.slice(block)
        blk = lay.block(block)
        Rz = np.eye(3) * src.position_std_m**2

        def value_of(x: State, dz: F) -> tuple[F, F]:
            R_wv = x[block][1]
            return x["p"] + x["R"] @ l - R_wv @ dz / float(x[scale_block][0]), R_wv

        def apply(flt: Filter, z: Any) -> None:
            x, P = flt.x, flt.P
            s = float(x[scale_block][0])
            n = lay.size
            v0 = value_of(x, np.zeros(3))
            eps = 1e-6
            J = np.zeros((blk.size, n))
            for i in range(n):
                e = np.zeros(n)
                e[i] = eps
                J[:, i] = (blk.residual(value_of(x.boxplus(e), np.zeros(3)), v0)
                           - blk.residual(value_of(x.boxplus(-e), np.zeros(3)), v0)) / (2 * eps)
            G = np.eye(n)
            G[sl, :] = J
            Jz = np.zeros((n, 3))
            Jz[sl.start:sl.start + 3, :] = -v0[1] / s * (s if src.metric_noise else 1.0)
            x_new = x.copy()
            x_new[block] = v0
            P_new = G @ P @ G.T + Jz @ Rz @ Jz.T
            flt.x, flt.P = x_new, 0.5 * (P_new + P_new.T)

        return apply

    def _scale_diffusion(self, var_rel: float, scale_block: str = "scale") -> Any:
        """Grow the scale's variance by ``var_rel * scale^2`` (replayed with the measurement it rides on)."""
        i_s = self.layout.slice(scale_block).start

        def apply(flt: Filter, z: Any) -> None:
            P = flt.P.copy()
            P[i_s, i_s] += var_rel * float(flt.x[scale_block][0]) ** 2
            flt.P = P

        return apply

    def _visual_still(self, vm: VisualMap, t_ns: int, z_p: F, src: SourceConfig) -> None:
        """Zero-velocity update when the tracker's velocity, fitted over a window, is below 3 sigma of
        what its noise allows (works before the scale is known: it is a test on visual units)."""
        assert self.engine is not None
        w = self.c.init.visual_still_window_s * 1e9
        win = vm.window
        win.append((t_ns, z_p.copy()))
        while win and win[0][0] < t_ns - w:
            win.popleft()
        n = len(win)
        if n < 5 or win[-1][0] - win[0][0] < 0.8 * w:
            return
        t = np.array([(ti - win[0][0]) * 1e-9 for ti, _ in win])
        P = np.array([p for _, p in win])
        tc = t - t.mean()
        v = (tc @ (P - P.mean(axis=0))) / float(tc @ tc)  # least-squares velocity, visual units/s
        sigma_v = src.position_std_m / np.sqrt(float(tc @ tc))
        if float(np.linalg.norm(v)) < 3.0 * sigma_v:
            # the fitted velocity is that of the window's middle: apply it there (lag buffer and replay),
            # so that the start of a motion is not taken for stillness
            t_mid = win[0][0] + round(float(t.mean()) * 1e9)
            if self.c.init.visual_still_model == "velocity":  # the fitted velocity, visual units/s
                m = Measurement("visual_still", VisualVelocityMeasurement(self.layout, vm.block, vm.scale_block), v,
                                np.eye(3) * sigma_v**2, None)
            else:
                m = Measurement("visual_still", self._zupt_model, np.zeros(3),
                                np.eye(3) * self.c.zupt.velocity_std_m_s**2, None)
            res = self.engine.measure(t_mid, m)
            self.ctx.count("visual_still_updates" if res != "too_old" else "visual_still_too_old")

    def _baseline_scale(self, frame_id: str, T: F, z_p: F) -> float | None:
        """The first scale of a map that starts in motion: tracker displacement over inertial displacement
        since its first pose, once the body has moved ``init.scale_baseline_m``."""
        assert self.engine is not None
        x = self.engine.flt.x
        p_c = x["p"] + x["R"] @ T[:3, 3]
        first = self._baseline.get(frame_id)
        if first is None:
            self._baseline[frame_id] = (z_p.copy(), p_c.copy())
            return None
        dp = float(np.linalg.norm(p_c - first[1]))
        dz = float(np.linalg.norm(z_p - first[0]))
        assert self.c.init.scale_baseline_m is not None
        if dp < self.c.init.scale_baseline_m or dz <= 0:
            self.ctx.count("visual_baseline_waiting")
            return None
        del self._baseline[frame_id]
        self.ctx.log.info("visual map %r: first scale %.4f from a %.2f m baseline", frame_id, dz / dp, dp)
        return dz / dp

    def _map_initializer(self, block: str, T: F, src: SourceConfig, s0: float | None = None,
                         scale_std_frac: float | None = None, scale_block: str = "scale",
                         fresh_scale: bool = False) -> Any:
        """Tie a new visual map's frame to the world through the current estimate (at scale ``s0`` when
        a baseline gave one; with ``scale_std_frac`` the current scale gets that relative sigma, its
        correlations dropped; ``fresh_scale``: the scale block starts again at init.scale / init.scale_std)."""
        l, R_is = T[:3, 3], T[:3, :3]
        i_s = self.layout.slice(scale_block)
        s_std = self.c.init.scale_baseline_std_frac * (s0 or 1.0)
        if fresh_scale and s0 is None and scale_std_frac is None:
            s0, s_std = self.c.init.scale, self.c.init.scale_std

        def value_of(x: State, z: tuple[F, F]) -> tuple[F, F]:
            p_c = x["p"] + x["R"] @ l
            R_wv = x["R"] @ R_is @ z[1].T
            return p_c - R_wv @ z[0] / float(x[scale_block][0]), R_wv

        def z_boxplus(z: tuple[F, F], dz: F) -> tuple[F, F]:
            return z[0] + dz[:3], z[1] @ exp_so3_fast(dz[3:6])

        Rz = np.diag([src.position_std_m**2] * 3 + [src.rotation_std_rad**2] * 3)

        def apply(flt: Filter, z: tuple[F, F]) -> None:
            x, P = flt.x, flt.P
            if s0 is not None or scale_std_frac is not None:
                x = x.copy()
                std = s_std
                if s0 is not None:
                    x[scale_block] = [s0]
                else:
                    assert scale_std_frac is not None
                    std = scale_std_frac * float(x[scale_block][0])
                P = P.copy()
                P[i_s, :] = 0.0
                P[:, i_s] = 0.0
                P[i_s, i_s] = std**2
            flt.x, flt.P = initialize_block(x, P, block, value_of, z, Rz, z_boxplus)

        return apply

    def _map_from_session(self, block: str, tie: MapTie, T: F, scale_block: str = "scale") -> Any:
        """A map known from an earlier run: move the whole estimate into that run's world (a yaw and a
        translation: both worlds are gravity aligned), then take the stored tie and scale."""
        l, R_is = T[:3, 3], T[:3, :3]
        lay = self.layout

        def apply(flt: Filter, z: tuple[F, F]) -> None:
            x = flt.x.copy()
            R_old = tie.R_world_map @ z[1] @ R_is.T
            p_old = tie.to_world(z[0]) - R_old @ l
            D = R_old @ x["R"].T
            psi = float(np.arctan2(D[1, 0], D[0, 0]))
            Rz = np.array([[np.cos(psi), -np.sin(psi), 0.0], [np.sin(psi), np.cos(psi), 0.0], [0.0, 0.0, 1.0]])
            t = p_old - Rz @ x["p"]
            J = np.eye(lay.size)
            for b in lay:
                if b.kind == "pose":
                    x[b.name] = (Rz @ x[b.name][0] + t, Rz @ x[b.name][1])
                    J[lay.slice(b.name).start:lay.slice(b.name).start + 3,
                      lay.slice(b.name).start:lay.slice(b.name).start + 3] = Rz
            x["p"] = Rz @ x["p"] + t
            x["v"] = Rz @ x["v"]
            x["R"] = Rz @ x["R"]
            for name in ("p", "v"):
                sl = lay.slice(name)
                J[sl, sl] = Rz
            P = J @ flt.P @ J.T
            x[block] = (tie.p_world_map, tie.R_world_map)
            x[scale_block] = [tie.scale]
            idx = lay.indices([block, scale_block])
            P[idx, :] = 0.0
            P[:, idx] = 0.0
            P[np.ix_(idx, idx)] = tie.covariance
            flt.x, flt.P = x, P

        return apply

    def session(self) -> MapSession:
        """The ties of this run's visual maps (in each tracker map's own frame, not the anchored one)."""
        assert self.engine is not None
        x, P, lay = self.engine.flt.x, self.engine.flt.P, self.layout
        out = MapSession(self.c.map_frame)
        for fid, vm in self.vmaps.items():
            p_wv, R_wv = x[vm.block]
            s = float(x[vm.scale_block][0])
            idx = lay.indices([vm.block, vm.scale_block])
            out.maps[fid] = MapTie(fid, p_wv - R_wv @ vm.origin / s, R_wv.copy(), s, P[np.ix_(idx, idx)].copy(),
                                   np.array(vm.keyframes).reshape(-1, 3))
        for fid, (into, sim) in self.merged.items():  # a merged map: its tie through the older map's
            if into in out.maps:
                out.maps[fid] = merge_ties(out.maps[into], sim, fid)
        return out

    def tracker_prior(self, t_ns: int) -> PosePrior | None:
        """The tracker camera's pose in its own map as the filter predicts it (map units), for the
        ``tracker_prior`` control output: ``z_p = origin + s R_wvᵀ (p + R l - p_wv)``, ``z_R = R_wvᵀ R R_is``."""
        assert self.engine is not None and self.prior_map is not None
        port, fid, child = self.prior_map
        vm = self.vmaps.get(fid)
        if vm is None:
            return None
        x = self.engine.flt.x
        T = self.T_imu_sensor[port]
        p_wv, R_wv = x[vm.block]
        z_p = vm.origin + float(x[vm.scale_block][0]) * R_wv.T @ (x["p"] + x["R"] @ T[:3, 3] - p_wv)
        z_R = R_wv.T @ x["R"] @ T[:3, :3]
        return PosePrior(t_ns, z_p, Rotation.from_matrix(z_R).as_quat(), fid, child)
