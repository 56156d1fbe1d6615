"""Build a HUD model from the ``hud_overlay`` schema, and run it over poses and camera frames."""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import numpy as np

from fusionkit.core.frames import R_BODY_OPTICAL, TransformTree, se3
from fusionkit.core.types import CameraFrame, PoseEstimate
from fusionkit.errors import GraphError
from fusionkit.hud.camera import DisplayModel
from fusionkit.hud.lod import build_pyramid
from fusionkit.hud.markers import load_markers
from fusionkit.hud.model import HudModel, HudSettings, HudUpdate
from fusionkit.hud.review import DiffStreamWriter, OverlayWriter, diff_record, draw_overlay
from fusionkit.maps.leaves import extract_leaves
from fusionkit.maps.octomap_io import read_octree
from fusionkit.plugins.hud_overlay.config import DisplayConfig, HudOverlayConfig

__all__ = ["HudSession", "display_model"]

log = logging.getLogger(__name__)

_MAX_PENDING_FRAMES = 8  # camera images waiting for a pose at or after their time
_MAX_FRAME_POSE_GAP_NS = 100_000_000  # an image is drawn only with a pose this close in time


def display_model(c: DisplayConfig) -> DisplayModel:
    w, h = c.width_px, c.height_px
    if c.fx is not None:
        fx = c.fx
    else:
        assert c.hfov_deg is not None
        fx = 0.5 * w / float(np.tan(np.radians(c.hfov_deg) / 2.0))
    return DisplayModel(w, h, fx, c.fy or fx, w / 2.0 if c.cx is None else c.cx, h / 2.0 if c.cy is None else c.cy,
                        tuple(c.dist_coeffs), near_m=c.near_m)


class HudSession:
    """One HUD over a stream of poses: updates at most ``max_rate_hz``, review files in ``output_dir``."""

    def __init__(self, config: HudOverlayConfig, tree: TransformTree, output_dir: Path | None,
                 counters: dict[str, int] | None = None) -> None:
        self.c = config
        self.tree = tree
        self.counters = counters if counters is not None else {}
        pyramid = None
        if config.map is not None:
            leaves = extract_leaves(read_octree(config.map))
            if not len(leaves) or not leaves.occupied.any():
                log.warning("%s: the map has no occupied voxels; the HUD shows markers only", config.map)
                self._count("map_empty")
            else:
                pyramid = build_pyramid(leaves, num_levels=config.lod_levels)
        settings = HudSettings(config.budget, config.map_range_m, config.marker_range_m, config.lod_pixels,
                               config.voxel_priority, config.modify_tolerance_px)
        self.hud = HudModel(display_model(config.display), settings, pyramid=pyramid, tree=tree,
                            world_frame=config.world_frame)
        self._pyramid = pyramid
        self._map_placed = config.map_frame == config.world_frame
        if not self._map_placed:
            self.hud.pyramid = None  # shown once the tree places map_frame in the world
        markers = list(config.markers)
        if config.markers_file is not None:
            markers += load_markers(config.markers_file)
        self.hud.set_markers(markers)
        self._T_cache: dict[str, np.ndarray] = {}
        self._last_t: int | None = None
        self.last: HudUpdate | None = None
        self._last_pose: PoseEstimate | None = None
        self._older_pose: PoseEstimate | None = None
        self._frames: deque[CameraFrame] = deque()
        self.diffs = (DiffStreamWriter(output_dir / config.diffs_file)
                      if output_dir is not None and config.diffs_file else None)
        self.overlay: OverlayWriter | None = None
        if output_dir is not None and config.overlay != "none":
            target = output_dir / (config.overlay_name + (".mp4" if config.overlay == "mp4" else ""))
            self.overlay = OverlayWriter(target, config.overlay, config.overlay_fps)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def T_child_display(self, child: str) -> np.ndarray | None:
        """The display's pose in the pose's child frame (the head), from the transform tree."""
        if child in self._T_cache:
            return self._T_cache[child]
        if self.c.display_frame is None:
            T = se3(R_BODY_OPTICAL, np.zeros(3))
        else:
            try:
                T = self.tree.lookup(child, self.c.display_frame)
            except GraphError as exc:
                self._count("poses_no_display_transform")
                log.warning("hud_overlay: no transform from %r to the display frame %r (%s); poses skipped", child,
                            self.c.display_frame, exc)
                return None
        self._T_cache[child] = T
        return T

    def on_pose(self, pose: PoseEstimate, *, force: bool = False) -> HudUpdate | None:
        """Update the HUD for this pose (unless it comes sooner than ``max_rate_hz`` allows)."""
        if pose.frame_id != self.c.world_frame:
            self._count("poses_other_frame")
            return None
        if not force and (self._last_pose is None or pose.t_ns > self._last_pose.t_ns):
            self._older_pose, self._last_pose = self._last_pose, pose
            if self.overlay is not None:  # images up to now are drawn first, so updates stay in time order
                self._draw_pending()
        if not force and self._last_t is not None and (pose.t_ns - self._last_t) < 1e9 / self.c.max_rate_hz:
            return None
        T = self.T_child_display(pose.child_frame_id)
        if T is None:
            return None
        if not self._map_placed and self._pyramid is not None:
            self._place_map(pose.t_ns)
        up = self.hud.update(pose.matrix() @ T, pose.t_ns)
        self._last_t = pose.t_ns
        self.last = up
        self._count("updates")
        if self.diffs is not None:
            self.diffs.write(diff_record(self.hud, up))
        return up

    def _place_map(self, t_ns: int) -> None:
        """Put the map where the tree says ``map_frame`` is (static: once; moving: at every update)."""
        try:
            try:
                T = self.tree.lookup(self.c.world_frame, self.c.map_frame)
                self._map_placed = True
            except GraphError:
                T = self.tree.lookup(self.c.world_frame, self.c.map_frame, t_ns)
        except GraphError as exc:
            self.hud.pyramid = None
            self._count("updates_without_map_transform")
            if "map_no_transform" not in self.counters:
                self.counters["map_no_transform"] = 1
                log.warning("hud_overlay: map_frame %r is not placed in %r (%s); map hidden until it is",
                            self.c.map_frame, self.c.world_frame, exc)
            return
        self.hud.T_world_map = T
        self.hud.pyramid = self._pyramid

    def on_camera(self, frame: CameraFrame) -> None:
        """Queue a camera image; it is drawn once a pose at or after its time has arrived."""
        if self.overlay is None:
            return
        self._frames.append(frame)
        if len(self._frames) > _MAX_PENDING_FRAMES:
            self._frames.popleft()
            self._count("frames_without_pose")
        self._draw_pending()

    def _draw_pending(self, *, final: bool = False) -> None:
        """Draw every queued image whose time the poses have reached, at the pose nearest to it."""
        assert self.overlay is not None
        newer, older = self._last_pose, self._older_pose
        while self._frames and newer is not None and (final or self._frames[0].t_ns <= newer.t_ns):
            frame = self._frames.popleft()
            cands = [p for p in (older, newer) if p is not None]
            pose = min(cands, key=lambda p: abs(p.t_ns - frame.t_ns))
            if abs(pose.t_ns - frame.t_ns) > _MAX_FRAME_POSE_GAP_NS:
                self._count("frames_without_pose")
                continue
            up = self.last if self.last is not None and self.last.t_ns == pose.t_ns else self.on_pose(pose, force=True)
            if up is None:
                continue
            self.overlay.write(frame.t_ns, draw_overlay(frame.image, self.hud, up))
            self._count("overlay_frames")

    def close(self) -> None:
        if self.overlay is not None:
            self._draw_pending(final=True)
            if self._frames:
                self._count("frames_without_pose", len(self._frames))
                self._frames.clear()
        for k, v in self.hud.counters.items():
            self.counters[k] = self.counters.get(k, 0) + v
        self.hud.counters.clear()
        if self.diffs is not None:
            self.diffs.close()
        if self.overlay is not None:
            self.overlay.close()
