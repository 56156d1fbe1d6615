"""Schema of ``octomap_export``."""

from __future__ import annotations

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel


class DatumConfig(StrictModel):
    latitude_deg: float = Field(ge=-90, le=90, description="WGS-84 latitude of the map frame's origin, degrees")
    longitude_deg: float = Field(ge=-180, le=180, description="WGS-84 longitude of the map frame's origin, degrees")
    altitude_m: float = Field(0.0, description="Ellipsoidal altitude of the origin, metres")
    heading_deg: float = Field(90.0, description="Heading of the map's x axis, degrees clockwise from north "
                                                 "(90: x points east, an ENU frame)")


class OctoMapExportConfig(StrictModel):
    resolution_m: float = Field(0.1, gt=0, le=10, description="Edge of the finest voxel, metres")
    prob_hit: float = Field(0.7, gt=0.5, lt=1, description="OctoMap's probability of a voxel a ray ends in "
                                                          "(OctoMap default 0.7)")
    prob_miss: float = Field(0.4, gt=0, lt=0.5, description="OctoMap's probability of a voxel a ray passes "
                                                           "through (OctoMap default 0.4)")
    clamping_min: float = Field(0.1192, gt=0, lt=0.5, description="Lower clamping of a voxel's probability "
                                                                 "(OctoMap default 0.1192)")
    clamping_max: float = Field(0.971, gt=0.5, lt=1, description="Upper clamping of a voxel's probability "
                                                                "(OctoMap default 0.971)")
    occupancy_threshold: float = Field(0.5, gt=0, lt=1, description="A voxel is occupied at or above this "
                                                                   "probability")
    max_range_m: float | None = Field(30.0, gt=0, description="Rays are cut at this range, metres; a beam with "
                                                              "no return clears free space up to it (null: no cut)")
    scan_decimation: int = Field(1, ge=1, description="Insert every n-th scan (1: all)")
    max_pose_gap_s: float = Field(0.2, gt=0, description="A scan is placed only between poses at most this far "
                                                         "apart in time, seconds")
    world_frame: FrameId = Field("world", description="Frame the map is built in (the poses' frame)")
    map_name: str = Field("map", min_length=1, pattern=r"^[A-Za-z0-9_.-]+$",
                          description="Base name of the files written in the run directory")
    write_bt: bool = Field(True, description="Write <map_name>.bt (OctoMap binary, occupancy only)")
    write_ot: bool = Field(False, description="Write <map_name>.ot (OctoMap full tree with log-odds)")
    point_cloud: list[str] = Field(["ply"], description="Point clouds of the occupied voxel centres: any of "
                                                        "'ply', 'pcd'")
    datum: DatumConfig | None = Field(None, description="The map frame's anchor on the earth, written as "
                                                        "<map_name>.bt.datum.json (null: from GPS when enabled)")
    datum_from_gps: bool = Field(True, description="Without `datum`, anchor the map with GPS: when the transform "
                                                   "tree links `enu_frame` to `world_frame` (the gps source "
                                                   "publishes it), through that transform from the first good "
                                                   "fix (the gps source's datum); otherwise at the first fix less "
                                                   "the pose's offset, taking the world's axes as east-north-up")
    enu_frame: FrameId = Field("enu", description="The gps source's local east-north-up frame")
    enu_datum: DatumConfig | None = Field(None, description="The origin of `enu_frame` when the gps source was "
                                                            "given its datum (heading unused); null: its first "
                                                            "good fix, as the gps source takes it")

    @model_validator(mode="after")
    def _check(self) -> OctoMapExportConfig:
        bad = [p for p in self.point_cloud if p not in ("ply", "pcd")]
        if bad:
            raise ValueError(f"point_cloud: unknown format {bad[0]!r}; expected 'ply' or 'pcd'")
        if self.clamping_min >= self.clamping_max:
            raise ValueError("clamping_min must be below clamping_max")
        return self
