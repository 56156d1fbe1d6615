"""Schema of ``hud_overlay`` (also the file ``fusionkit hud --config`` reads)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel
from fusionkit.hud.markers import Marker


class DisplayConfig(StrictModel):
    width_px: int = Field(1280, gt=0, description="Display (or camera image) width, pixels")
    height_px: int = Field(720, gt=0, description="Display height, pixels")
    hfov_deg: float | None = Field(60.0, gt=0, lt=180, description="Horizontal field of view, degrees; used "
                                                                   "when fx/fy are not given (square pixels)")
    fx: float | None = Field(None, gt=0, description="Focal length along x, pixels (overrides hfov_deg)")
    fy: float | None = Field(None, gt=0, description="Focal length along y, pixels (default: fx)")
    cx: float | None = Field(None, description="Principal point x, pixels (default: image centre)")
    cy: float | None = Field(None, description="Principal point y, pixels (default: image centre)")
    dist_coeffs: list[float] = Field(default_factory=list, description="OpenCV radial-tangential distortion "
                                                                       "(k1, k2, p1, p2[, k3]), unitless; [] for none")
    near_m: float = Field(0.1, gt=0, description="Nothing closer than this is drawn, metres")

    @model_validator(mode="after")
    def _check(self) -> DisplayConfig:
        if self.fx is None and self.hfov_deg is None:
            raise ValueError("give fx (pixels) or hfov_deg (degrees)")
        if len(self.dist_coeffs) not in (0, 4, 5):
            raise ValueError(f"dist_coeffs: expected 0, 4 or 5 values, got {len(self.dist_coeffs)}")
        return self


class HudOverlayConfig(StrictModel):
    map: str | None = Field(None, description="OctoMap file (.bt or .ot) to show, as world content; null: none")
    map_frame: FrameId = Field("world", description="Frame the map is expressed in")
    markers_file: str | None = Field(None, description="YAML/JSON marker list (targets, paths, robots); null: none")
    markers: list[Marker] = Field(default_factory=list, description="Markers given inline (same fields as the file)")
    display: DisplayConfig = Field(default_factory=DisplayConfig, description="The display or camera model")
    display_frame: FrameId | None = Field(None, description="The display's optical frame in the transform tree "
                                                            "(its pose on the head); null: at the head's origin, "
                                                            "looking along the head's x axis")
    world_frame: FrameId = Field("world", description="Frame everything is kept in; poses must be in it")
    budget: int = Field(2000, ge=1, description="Most items (voxels and markers) drawn per update")
    map_range_m: float = Field(200.0, gt=0, description="Map voxels beyond this distance are not drawn, metres")
    marker_range_m: float = Field(1.0e5, gt=0, description="Markers beyond this distance are not drawn, metres")
    lod_pixels: float = Field(2.0, gt=0, description="Level of detail: an octree node is refined into its "
                                                     "children while it projects larger than this, pixels, so "
                                                     "far regions are drawn with coarser voxels")
    lod_levels: int = Field(6, ge=1, le=16, description="Octree depths used for level of detail (finest first)")
    voxel_priority: int = Field(0, description="Budget priority of map voxels (markers carry their own)")
    modify_tolerance_px: float = Field(0.5, ge=0, description="An item is 'modified' when it moves or grows by "
                                                              "more than this on screen, pixels")
    max_rate_hz: float = Field(30.0, gt=0, description="Most HUD updates per second of recording time")
    diffs_file: str | None = Field("hud_diffs.jsonl", description="JSON-lines stream of per-update differences "
                                                                  "in the run directory; null: none")
    overlay: Literal["none", "png", "mp4"] = Field("none", description="Overlay frames drawn over the camera "
                                                                      "images: a PNG sequence or an MP4")
    overlay_name: str = Field("hud_overlay", pattern=r"^[A-Za-z0-9_.-]+$",
                              description="Folder (png) or file stem (mp4) of the overlay in the run directory")
    overlay_fps: float = Field(20.0, gt=0, description="Frame rate written into the MP4, frames per second")
