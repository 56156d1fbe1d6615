"""The ``hector_lidar`` source node: LaserScan (+ IMU attitude, + pose prior) in, 2D pose out.

Per scan: drop unusable beams (NaN, out of range), turn the rest into body-frame points, level them
with the IMU's roll and pitch, predict (prior or motion model), match, emit the pose (z = 0, yaw only)
with the Hessian covariance.  At the end the finest map level is written as ``map.pgm`` + ``map.yaml``
(+ ``map.png``) into the run directory.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.mapstore import MapSession, OccupancyGrid, save_grid, save_session
from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, LaserScan, PoseEstimate, Record
from fusionkit.errors import GraphError
from fusionkit.io.trajectory import Trajectory, write_tum
from fusionkit.plugins.hector_lidar.attitude import TiltFilter, level_points, tilt_only
from fusionkit.plugins.hector_lidar.config import HectorConfig
from fusionkit.plugins.hector_lidar.consistency import MapConflict, map_conflict
from fusionkit.plugins.hector_lidar.graphslam import GraphSlam, GraphSlamConfig
from fusionkit.plugins.hector_lidar.grid import MultiResGrid
from fusionkit.plugins.hector_lidar.mapio import write_map
from fusionkit.plugins.hector_lidar.matcher import transform_points
from fusionkit.plugins.hector_lidar.slam import HectorSlam, compose, relative

__all__ = ["HectorLidar"]


def _yaw_of(quat_xyzw: np.ndarray) -> float:
    x, y, z, w = quat_xyzw
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


class HectorLidar:
    """Hector-style scan matching with attitude compensation; see :mod:`fusionkit.plugins.hector_lidar`."""

    plugin_name: ClassVar[str] = "hector_lidar"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[HectorConfig]] = HectorConfig
    inputs: ClassVar[dict[str, str]] = {"laser": "laser", "imu": "imu", "prior": "pose"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("imu", "prior")
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: HectorConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self.slam = HectorSlam(config)
        self.T_body_laser = self._static(config.laser_frame)
        self.R_imu_body = self._static(config.imu_frame)[:3, :3].T
        self._tilt = TiltFilter(config.tilt_gain)
        self._R_world_imu: np.ndarray | None = None
        self._t_att: int | None = None
        self._imu_seen = False
        self._beams = config.beams
        self._prior: tuple[int, np.ndarray] | None = None
        self._prior_at_last_scan: np.ndarray | None = None
        self._warned: set[str] = set()
        self.map_files: list[str] = []
        self.graph: GraphSlam | None = None
        if config.loop_closure:
            self.graph = GraphSlam(graph_config(config))
        self._loop_times: list[int] = []
        self._front_poses: list[np.ndarray] = []  # the streamed pose of every scan the graph got
        self.optimized: np.ndarray | None = None  # (N, 3) x, y, yaw after close() with loop_closure
        self.graph_poses: np.ndarray | None = None  # (N, 3) the graph's own result, chosen or not
        self.conflict: dict[str, MapConflict] = {}  # "graph" / "streamed": the consistency check
        self.chose_graph: bool | None = None

    def _static(self, frame: str) -> np.ndarray:
        tree = self.ctx.tree
        if frame == self.c.body_frame or not (tree.has_frame(frame) and tree.has_frame(self.c.body_frame)):
            return np.eye(4)
        try:
            return np.asarray(tree.lookup(self.c.body_frame, frame), dtype=np.float64)
        except GraphError:
            return np.eye(4)

    def _skip(self, key: str, msg: str, t_ns: int) -> None:
        self.ctx.count(key)
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning("%s: scan at t=%d ns skipped: %s (counted as %r; further ones not logged)",
                                 self.name, t_ns, msg, key)

    # -- inputs ---------------------------------------------------------------------------------------

    def process(self, port: str, record: Record) -> None:
        if port == "laser" and isinstance(record, LaserScan):
            self._scan(record)
        elif port == "imu" and isinstance(record, ImuSample):
            self._imu(record)
        elif port == "prior" and isinstance(record, PoseEstimate):
            p = record.p_m
            self._prior = (record.t_ns, np.array([p[0], p[1], _yaw_of(record.quat_xyzw)]))
        else:
            self.ctx.count(f"ignored_{port}_records")

    def _imu(self, rec: ImuSample) -> None:
        self._imu_seen = True
        if rec.orientation_quat_xyzw is not None and np.all(np.isfinite(rec.orientation_quat_xyzw)):
            self._R_world_imu = Rotation.from_quat(rec.orientation_quat_xyzw).as_matrix()
            self._t_att = rec.t_ns
            return
        if not (np.all(np.isfinite(rec.gyro_rad_s)) and np.all(np.isfinite(rec.accel_m_s2))):
            self.ctx.count("imu_nonfinite")
            return
        self._tilt.update(rec.t_ns, rec.gyro_rad_s, rec.accel_m_s2)
        if self._tilt.R is not None:
            self._R_world_imu = self._tilt.R
            self._t_att = rec.t_ns

    def _attitude(self, t_ns: int) -> tuple[np.ndarray | None, bool]:
        """``(R_tilt of the body, usable)``; usable False means skip the scan."""
        mode = self.c.attitude
        if mode == "off" or (mode == "auto" and not self._imu_seen):
            return None, True
        fresh = (self._R_world_imu is not None and self._t_att is not None
                 and abs(t_ns - self._t_att) <= self.c.imu_timeout_s * 1e9)
        if not fresh:
            if mode == "imu":
                self._skip("scans_skipped_no_attitude", "no recent IMU attitude (attitude: imu)", t_ns)
                return None, False
            self.ctx.count("scans_unlevelled")
            return None, True
        assert self._R_world_imu is not None
        return tilt_only(self._R_world_imu @ self.R_imu_body), True

    def _points(self, scan: LaserScan) -> np.ndarray | None:
        r = np.asarray(scan.ranges_m, dtype=np.float64)
        n = len(r)
        if not (np.isfinite(scan.angle_min_rad) and np.isfinite(scan.angle_increment_rad)):
            self._skip("scans_skipped_bad_geometry", "angle_min or angle_increment is not finite", scan.t_ns)
            return None
        if self._beams is None and n > 0:
            self._beams = n
        if self._beams is not None and n < self._beams:
            self._skip("scans_skipped_short", f"{n} ranges, {self._beams} declared", scan.t_ns)
            return None
        lo = max(scan.range_min_m, self.c.min_range_m)
        hi = min(scan.range_max_m, self.c.max_range_m)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (r >= lo) & (r <= hi)
        if np.isnan(r).any():
            self.ctx.count("scans_with_nan_ranges")
        if int(ok.sum()) < self.c.min_points:
            key = "scans_skipped_no_valid_ranges" if not ok.any() else "scans_skipped_too_few_points"
            self._skip(key, f"{int(ok.sum())} usable ranges of {n} (min_points {self.c.min_points})", scan.t_ns)
            return None
        a = scan.angle_min_rad + scan.angle_increment_rad * np.flatnonzero(ok)
        rr = r[ok]
        pts_l = np.column_stack((rr * np.cos(a), rr * np.sin(a), np.zeros(len(rr)), np.ones(len(rr))))
        return (pts_l @ self.T_body_laser.T)[:, :3]

    def _prediction(self, t_ns: int) -> np.ndarray | None:
        if self._prior is None or abs(t_ns - self._prior[0]) > self.c.prior_timeout_s * 1e9:
            self._prior_at_last_scan = None
            return None
        now = self._prior[1]
        before, self._prior_at_last_scan = self._prior_at_last_scan, now
        if self.slam.xi is None:
            return now.copy()
        if before is None:
            return None
        return compose(self.slam.xi, relative(before, now))

    def _scan(self, scan: LaserScan) -> None:
        with self.ctx.task("preprocess"):
            pts = self._points(scan)
            if pts is None:
                return
            R_tilt, usable = self._attitude(scan.t_ns)
            if not usable:
                return
            xy, _ = level_points(pts, R_tilt, self.c.sensor_height_m, self.c.ground_margin_m,
                                 self.c.max_point_height_m)
            if R_tilt is not None:
                self.ctx.count("points_dropped_ground_or_ceiling", int(len(pts) - len(xy)))
            if len(xy) < self.c.min_points:
                self._skip("scans_skipped_too_few_points", f"{len(xy)} points left after levelling", scan.t_ns)
                return
        pred = self._prediction(scan.t_ns)
        with self.ctx.task("match"):
            res = self.slam.step(xy, pred, self.T_body_laser[:2, 3])
        self.ctx.count("scans_matched")
        if res.searched:
            self.ctx.count("correlative_searches")
        if res.map_updated:
            self.ctx.count("map_updates")
        self._emit(scan.t_ns, res.xi, res.covariance)
        if self.graph is not None:
            with self.ctx.task("loop_closure"):
                if not self.graph.poses:
                    self.graph.set_initial(res.xi)
                self.graph.add(xy, res.xi)
            self._loop_times.append(scan.t_ns)
            self._front_poses.append(np.asarray(res.xi, dtype=np.float64).copy())

    def _emit(self, t_ns: int, xi: np.ndarray, cov3: np.ndarray) -> None:
        cov = np.diag([0.0, 0.0, self.c.unobserved_variance, self.c.unobserved_variance,
                       self.c.unobserved_variance, 0.0])
        idx = [0, 1, 5]
        cov[np.ix_(idx, idx)] = cov3
        q = np.array([0.0, 0.0, np.sin(xi[2] / 2.0), np.cos(xi[2] / 2.0)])
        self.ctx.emit("pose", PoseEstimate(t_ns, np.array([xi[0], xi[1], 0.0]), q, self.c.map_frame,
                                           self.c.body_frame, cov))

    def close(self) -> None:
        out = self.ctx.output_dir
        level = self.slam.grid.finest
        if self.graph is not None and self._loop_times:
            g = self.graph
            with self.ctx.task("loop_closure"):
                self.graph_poses = g.finish()
                self.optimized = self._choose(g)
            self.ctx.count("loop_closures", g.loops)
            self.ctx.count("loop_closures_rejected_aliased", g.rejected_aliased)
            self.ctx.count("loop_closures_rejected_inconsistent", g.rejected_inconsistent)
            self.ctx.count("graph_aliased_steps", len(g.ambiguous_steps))
            self.ctx.count("loop_result_graph" if self.chose_graph else "loop_result_streamed")
            if out is not None:
                results = (("trajectory_optimized.tum", self.optimized), ("trajectory_graph.tum", self.graph_poses))
                for fname, P in results:
                    q = np.column_stack((np.zeros((len(P), 2)), np.sin(P[:, 2] / 2), np.cos(P[:, 2] / 2)))
                    write_tum(out / fname, Trajectory.from_arrays(
                        self._loop_times, np.column_stack((P[:, :2], np.zeros(len(P)))), q))
            if self.c.write_map and self.chose_graph:  # else the streamed poses' own map
                level = self._optimized_map().finest
        if out is None or not self.c.write_map or self.slam.xi is None:
            return
        paths = write_map(level, out, self.c.map_name)
        grid = OccupancyGrid(self.c.map_frame, level.res, level.origin.copy(), level.prob().astype(np.float32))
        save_grid(out / f"{self.c.map_name}_grid.npz", grid)
        save_session(out / f"{self.c.map_name}_session.json",
                     MapSession(self.c.map_frame, grids={self.c.map_frame: f"{self.c.map_name}_grid.npz"}))
        self.map_files = [p.name for p in paths] + [f"{self.c.map_name}_grid.npz", f"{self.c.map_name}_session.json"]
        self.ctx.count("map_files_written", len(self.map_files))

    def _choose(self, g: GraphSlam) -> np.ndarray:
        """The offline result: the graph's poses, or (``loop_result: checked``) the streamed ones where the
        graph's map contradicts itself more (:func:`map_conflict` on the graph's node scans, both ways)."""
        assert self.graph_poses is not None
        front = np.array(self._front_poses).reshape(-1, 3)
        nodes = np.asarray(g.node_scans, dtype=np.intp)
        sensor = self.T_body_laser[:2, 3]
        kw = {"block_m": self.c.loop_check_block_m, "tolerance_m": self.c.loop_check_tolerance_m}
        self.conflict = {"graph": map_conflict(np.array(g.poses), g.pts, sensor, **kw),
                         "streamed": map_conflict(front[nodes], g.pts, sensor, **kw)}
        cg, cs = self.conflict["graph"].fraction, self.conflict["streamed"].fraction
        self.chose_graph = self.c.loop_result == "graph" or cg < cs
        self.ctx.log.info("%s: map conflict of the loop-closed graph %.4f, of the streamed poses %.4f: "
                          "trajectory_optimized.tum is the %s (loop_result: %s)", self.name, cg, cs,
                          "graph's" if self.chose_graph else "streamed poses", self.c.loop_result)
        return self.graph_poses if self.chose_graph else front

    def _optimized_map(self) -> MultiResGrid:
        """The occupancy grid rebuilt from the graph's node scans at their loop-closed poses (finest level)."""
        assert self.graph is not None and self.optimized is not None
        c = self.c
        grid = MultiResGrid(c.resolution_m, 1, c.initial_size_m, c.p_occupied, c.p_free, c.logodds_clamp)
        sensor = self.T_body_laser[:2, 3]
        for k, pts in zip(self.graph.node_scans, self.graph.pts, strict=True):
            xi = self.optimized[k]  # the graph's pose of that node
            ends = transform_points(xi, pts)
            origin = transform_points(xi, sensor[None, :])[0]
            grid.integrate(origin, ends, np.ones(len(ends), bool))
        return grid


def graph_config(c: HectorConfig) -> GraphSlamConfig:
    """The graph back end's settings from the node's schema."""
    return GraphSlamConfig(
        submap_scans=c.loop_submap_scans, window_m=c.search_window_m, window_rad=c.search_window_rad,
        motion_penalty=c.search_motion_penalty, motion_window=c.motion_window,
        free_space_weight=c.loop_free_space_weight, ambiguous_margin=c.loop_ambiguous_margin,
        odo_sigma_m=c.loop_odometry_sigma_m, odo_sigma_rad=c.loop_odometry_sigma_rad,
        loop_every=c.loop_every, loop_min_separation=c.loop_min_separation, loop_radius_m=c.loop_radius_m,
        loop_radius_growth=c.loop_radius_growth, loop_window_m=c.loop_window_m, loop_window_rad=c.loop_window_rad,
        loop_max_candidates=c.loop_max_candidates, loop_min_score=c.loop_min_score,
        loop_min_margin=c.loop_min_margin, loop_sigma_m=c.loop_sigma_m, loop_sigma_rad=c.loop_sigma_rad,
        loop_reject_sigma=c.loop_reject_sigma, final_pass=c.loop_final_pass,
        node_distance_m=c.loop_node_distance_m, node_angle_rad=c.loop_node_angle_rad,
        node_max_change=c.loop_node_max_change, odo_information=c.loop_odometry_information)
