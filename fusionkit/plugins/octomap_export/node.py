"""The ``octomap_export`` node: scans and poses in, map files out at the end of the run."""

from __future__ import annotations

import math
from collections import deque
from typing import ClassVar

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation, Slerp

from fusionkit.core.frames import se3
from fusionkit.core.node import NodeContext
from fusionkit.core.types import GpsFix, LaserScan, PoseEstimate, Record
from fusionkit.errors import GraphError
from fusionkit.maps.builder import OctoMapBuilder, scan_points
from fusionkit.maps.datum import EnuDatum, write_datum
from fusionkit.maps.octomap_io import OccupancyParams, occupied_centers, write_octree
from fusionkit.maps.pointcloud import write_point_cloud
from fusionkit.maps.records import PointCloud
from fusionkit.plugins.octomap_export.config import OctoMapExportConfig


class OctoMapExport:
    """Builds the OcTree as scans and clouds arrive (each placed by the poses around it, unless already in
    the world frame); writes the files on close."""

    plugin_name: ClassVar[str] = "octomap_export"
    kind: ClassVar[str] = "sink"
    Config: ClassVar[type[OctoMapExportConfig]] = OctoMapExportConfig
    inputs: ClassVar[dict[str, str]] = {"pose": "pose", "laser": "laser", "points": "points", "gps": "gps"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("laser", "points", "gps")
    outputs: ClassVar[dict[str, str]] = {}

    def __init__(self, name: str, config: OctoMapExportConfig, ctx: NodeContext) -> None:
        self.c = config
        self.ctx = ctx
        self.builder = OctoMapBuilder(
            OccupancyParams(config.resolution_m, config.prob_hit, config.prob_miss, config.clamping_min,
                            config.clamping_max, config.occupancy_threshold),
            max_range_m=config.max_range_m)
        self._prev: PoseEstimate | None = None
        self._older: PoseEstimate | None = None
        self._pending: deque[LaserScan | PointCloud] = deque()
        self._n_scans = 0
        self._datum: EnuDatum | None = None
        if config.datum is not None:
            d = config.datum
            self._datum = EnuDatum(d.latitude_deg, d.longitude_deg, d.altitude_m, d.heading_deg, config.world_frame)
        self._first_fix: GpsFix | None = None
        self._warned: set[str] = set()
        self.written: list[str] = []

    def _warn(self, key: str, msg: str, *args: object) -> None:
        self.ctx.count(key)
        if key not in self._warned:
            self._warned.add(key)
            self.ctx.log.warning(msg, *args)

    def process(self, port: str, record: Record) -> None:
        if port == "pose" and isinstance(record, PoseEstimate):
            self._pose(record)
        elif port == "laser" and isinstance(record, LaserScan):
            self._n_scans += 1
            if (self._n_scans - 1) % self.c.scan_decimation == 0:
                self._pending.append(record)
                self._flush()
        elif port == "points" and isinstance(record, PointCloud):
            if record.frame_id == self.c.world_frame:  # already in the map's frame: no pose needed
                self._insert_in_world(record, np.eye(4))
            else:  # a sensor on the body: placed by the poses around it, like a scan
                self._pending.append(record)
                self._flush()
        elif port == "gps" and isinstance(record, GpsFix):
            self._gps(record)
        else:
            self._warn("records_ignored", "%s: ignoring a %s record on port %r", self.ctx.name,
                       type(record).__name__, port)

    def _pose(self, pose: PoseEstimate) -> None:
        if pose.frame_id != self.c.world_frame:
            self._warn("poses_other_frame", "%s: poses in frame %r, not %r: skipped", self.ctx.name, pose.frame_id,
                       self.c.world_frame)
            return
        if self._prev is not None and pose.t_ns < self._prev.t_ns:
            self.ctx.count("poses_out_of_order")
            return
        self._older, self._prev = self._prev, pose
        self._flush()

    def _flush(self) -> None:
        """Insert every pending scan or cloud that lies between the last two poses."""
        newer, older = self._prev, self._older
        if newer is None:
            return
        while self._pending and self._pending[0].t_ns <= newer.t_ns:
            rec = self._pending.popleft()
            exact = next((p for p in (newer, older) if p is not None and p.t_ns == rec.t_ns), None)
            if exact is not None:  # a pose taken with the record: no interpolation needed
                self._insert(rec, exact.matrix(), exact.child_frame_id)
                continue
            if older is None or rec.t_ns < older.t_ns:
                self.ctx.count("records_without_pose")
                continue
            if (newer.t_ns - older.t_ns) / 1e9 > self.c.max_pose_gap_s:
                self.ctx.count("records_in_pose_gap")
                continue
            self._insert(rec, _interpolate(older, newer, rec.t_ns), newer.child_frame_id)

    def _insert(self, rec: LaserScan | PointCloud, T_world_body: np.ndarray, body: str) -> None:
        try:
            T_body_sensor = self.ctx.tree.lookup(body, rec.frame_id)
        except GraphError:
            key = "scans_unknown_frame" if isinstance(rec, LaserScan) else "clouds_unknown_frame"
            self._warn(key, "%s: no transform from %r to the sensor frame %r; its records are skipped",
                       self.ctx.name, body, rec.frame_id)
            return
        self._insert_in_world(rec, T_world_body @ T_body_sensor)

    def _insert_in_world(self, rec: LaserScan | PointCloud, T: np.ndarray) -> None:
        """Insert a scan or cloud whose frame sits at ``T`` (``T_world_sensor``)."""
        R, t = T[:3, :3], T[:3, 3]
        if isinstance(rec, LaserScan):
            n = self.builder.insert_rays(scan_points(rec, max_range_m=self.c.max_range_m) @ R.T + t, t)
            self.ctx.count("scans_inserted")
            self.ctx.count("rays_inserted", n)
            return
        P = np.asarray(rec.points_m, dtype=float).reshape(-1, 3) @ R.T + t
        if rec.origin_m is None:
            n = self.builder.insert_points(P)
        else:
            n = self.builder.insert_rays(P, R @ np.asarray(rec.origin_m, dtype=float) + t)
        self.ctx.count("clouds_inserted")
        self.ctx.count("cloud_points_inserted", n)

    def _gps(self, fix: GpsFix) -> None:
        if self.c.datum is not None or not self.c.datum_from_gps or fix.status < 0:
            return
        if self._first_fix is None:
            self._first_fix = fix
        if self._datum is not None:
            return
        p = self._prev.p_m if self._prev is not None and abs(self._prev.t_ns - fix.t_ns) < 5e8 else None
        if p is None:
            self.ctx.count("gps_without_pose")
            return
        # the origin is the fix less the wearer's offset from it (world axes taken as east-north-up)
        lat, lon, alt = pymap3d.enu2geodetic(-p[0], -p[1], -p[2], fix.latitude_deg, fix.longitude_deg,
                                             fix.altitude_m)
        self._datum = EnuDatum(float(lat), float(lon), float(alt), 90.0, self.c.world_frame)

    def _datum_from_tree(self) -> EnuDatum | None:
        """The map frame on the earth through the gps source's ``T_enu_world`` and its datum (first fix)."""
        fix = self._first_fix
        ed = self.c.enu_datum
        origin = (ed.latitude_deg, ed.longitude_deg, ed.altitude_m) if ed is not None else (
            (fix.latitude_deg, fix.longitude_deg, fix.altitude_m) if fix is not None else None)
        if origin is None or not self.ctx.tree.has_frame(self.c.enu_frame):
            return None
        try:
            T = self.ctx.tree.lookup(self.c.enu_frame, self.c.world_frame)
        except GraphError:
            return None
        lat, lon, alt = pymap3d.enu2geodetic(T[0, 3], T[1, 3], T[2, 3], *origin)
        heading = math.degrees(math.atan2(T[0, 0], T[1, 0]))  # the map's x axis, clockwise from north
        return EnuDatum(float(lat), float(lon), float(alt), heading % 360.0, self.c.world_frame)

    def close(self) -> None:
        if self._pending:
            self.ctx.count("records_without_pose", len(self._pending))
        self._pending.clear()
        out = self.ctx.output_dir
        if out is None:
            self.ctx.log.info("%s: in-memory run, no map files written", self.ctx.name)
            return
        if self.c.datum is None and self.c.datum_from_gps:
            self._datum = self._datum_from_tree() or self._datum
        tree = self.builder.tree()
        base = out / self.c.map_name
        if self.c.write_bt:
            self.written.append(str(write_octree(tree, base.with_suffix(".bt"))))
            if self._datum is not None:
                self.written.append(str(write_datum(base.with_suffix(".bt"), self._datum)))
        if self.c.write_ot:
            self.written.append(str(write_octree(tree, base.with_suffix(".ot"))))
        pts = occupied_centers(tree)
        for fmt in self.c.point_cloud:
            self.written.append(str(write_point_cloud(base.with_suffix(f".{fmt}"), pts)))
        self.ctx.counters["occupied_leaves"] = len(pts)


def _interpolate(a: PoseEstimate, b: PoseEstimate, t_ns: int) -> np.ndarray:
    """``T_world_body`` at ``t_ns`` between two poses (linear position, slerp rotation)."""
    if b.t_ns == a.t_ns:
        return b.matrix()
    s = (t_ns - a.t_ns) / (b.t_ns - a.t_ns)
    p = (1 - s) * a.p_m + s * b.p_m
    R = Slerp([0.0, 1.0], Rotation.from_quat(np.stack([a.quat_xyzw, b.quat_xyzw])))([s]).as_matrix()[0]
    return se3(R, p)
