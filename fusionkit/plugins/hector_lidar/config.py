"""Schema of ``hector_lidar``."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import FrameId, StrictModel


class HectorConfig(StrictModel):
    # -- map -------------------------------------------------------------------------------------------
    resolution_m: float = Field(0.05, gt=0.005, le=1.0, description="Cell size of the finest map level, metres")
    levels: int = Field(3, ge=1, le=6, description="Map levels; each coarser one has twice the cell size")
    initial_size_m: float = Field(40.0, gt=1, description="Side of the square map at the start, metres (it "
                                  "grows as needed)")
    p_occupied: float = Field(0.9, gt=0.5, lt=1, description="Probability a hit cell is occupied (its log-odds "
                              "is added per update)")
    p_free: float = Field(0.4, gt=0, lt=0.5, description="Probability a cell a beam passed is occupied")
    logodds_clamp: float = Field(8.0, gt=0, description="Log-odds stay within +- this (keeps the map adaptable)")
    map_update_distance_m: float = Field(0.4, ge=0, description="Update the map when the pose moved this far "
                                         "since the last update, metres")
    map_update_angle_rad: float = Field(0.9, ge=0, description="... or turned this much, radians")
    # -- scan preprocessing ----------------------------------------------------------------------------
    min_range_m: float = Field(0.1, ge=0, description="Beams shorter than this are ignored, metres")
    max_range_m: float = Field(30.0, gt=0, description="Beams longer than this are ignored, metres")
    min_points: int = Field(20, ge=3, description="A scan with fewer usable points is skipped (counted)")
    beams: int | None = Field(None, ge=1, description="Declared beam count; a scan with fewer ranges is "
                              "skipped (counted).  None: the first scan's count")
    # -- matching --------------------------------------------------------------------------------------
    match_field: Literal["occupancy", "likelihood"] = Field(
        "occupancy", description="What Gauss-Newton matches on: the occupancy probability (Hector) or a likelihood "
                                 "field exp(-d^2 / 2 sigma^2) of the distance d to the nearest occupied cell (wider "
                                 "basin, for sparse scans)")
    likelihood_sigma_cells: float = Field(1.5, gt=0, description="Width of the likelihood field, cells of each "
                                          "level")
    gn_iterations: int = Field(6, ge=1, le=50, description="Gauss-Newton iterations per map level")
    coarse_stride: int = Field(2, ge=1, le=4, description="Level l uses every coarse_stride**l-th point")
    search: Literal["always", "on_poor_match", "never"] = Field(
        "on_poor_match", description="Correlative search seeding Gauss-Newton: always; only when Gauss-Newton "
                                     "from the prediction matches worse than poor_match_score; never")
    poor_match_score: float = Field(0.6, ge=0, le=1, description="Mean occupancy at the end points below which "
                                    "a match counts as poor (0..1)")
    search_window_m: float = Field(1.2, ge=0, description="Correlative search: +- translation around the "
                                   "prediction, metres")
    search_window_rad: float = Field(1.4, ge=0, le=3.2, description="Correlative search: +- rotation, radians")
    search_step_rad: float = Field(0.02, gt=0, description="Correlative search: rotation step, radians")
    search_level: int = Field(2, ge=0, description="Map level the correlative search runs on (0 finest; "
                              "clipped to the coarsest)")
    search_blur_cells: float = Field(1.0, ge=0, description="Gaussian blur of the hit map the search scores, "
                                     "cells of its level")
    search_candidates: int = Field(4, ge=1, le=20, description="Correlative search: Gauss-Newton runs from this "
                                   "many distinct best poses; the best final match wins")
    search_motion_penalty: float = Field(0.02, ge=0, description="Search score lost per metre and radian away "
                                         "from the prediction (score is 0..1)")
    motion_model: Literal["constant_velocity", "static", "mean_forward"] = Field(
        "constant_velocity", description="Prediction without a prior: repeat the last scan-to-scan motion; stay "
                                         "put; or move on by the mean translation of the last motion_window "
                                         "scans without turning")
    motion_window: int = Field(5, ge=1, le=100, description="Scans averaged by motion_model mean_forward")
    prior_timeout_s: float = Field(0.5, gt=0, description="A prior pose older than this at scan time is not used, s")
    # -- loop closure: a graph back end (offline result; the streamed poses stay the front end's) -------
    loop_closure: bool = Field(False, description="Run a pose-graph SLAM beside the Hector front end: every scan "
                               "matched against a local submap of the last loop_submap_scans scans (the search_* "
                               "window, search_motion_penalty and motion_window apply), loops closed by "
                               "correlative matching against older scans, the graph optimised after each "
                               "loop and at the end; writes trajectory_optimized.tum into the run directory and "
                               "builds the map from the optimised poses")
    loop_node_distance_m: float = Field(0.3, ge=0, description="A scan becomes a graph node once the Hector "
                                        "front end moved this far since the last node (else it follows the "
                                        "node by Hector's motion: a motion filter for dense logs), metres; 0: "
                                        "every scan is a node")
    loop_node_angle_rad: float = Field(0.2, ge=0, description="... or turned this much, radians")
    loop_node_max_change: float = Field(0.1, ge=0, le=1, description="... or its ranges, bearing by bearing, "
                                        "differ from the node's scan (moved by the front end's motion) by more "
                                        "than 0.15 m or 2 % on more than this fraction of bearings (the front "
                                        "end slipped along a corridor), 0..1; 1: the front end's motion alone")
    loop_submap_scans: int = Field(10, ge=1, le=200, description="Scans in the graph front end's local submap")
    loop_free_space_weight: float = Field(0.0, ge=0, description="Graph front end: score (0..1) lost per unit "
                                          "fraction of submap points the scan sees through (free-space "
                                          "violations)")
    loop_ambiguous_margin: float = Field(0.06, ge=0, le=1, description="A scan-to-submap match with a distinct "
                                         "rival this close in score keeps the rival as an alternative edge "
                                         "measurement (max-mixture), 0..1")
    loop_every: int = Field(2, ge=1, description="Try a loop closure every this many scans")
    loop_min_separation: int = Field(30, ge=1, description="Only scans at least this many scans older are "
                                     "loop candidates")
    loop_radius_m: float = Field(4.0, gt=0, description="Loop candidates lie within this distance of the "
                                 "estimate, metres")
    loop_radius_growth: float = Field(0.05, ge=0, description="Radius and search window grow by this many "
                                      "metres per metre driven since the last closure (m/m)")
    loop_window_m: float = Field(2.0, gt=0, description="Loop search: +- translation, metres")
    loop_window_rad: float = Field(0.5, gt=0, le=3.2, description="Loop search: +- rotation, radians")
    loop_max_candidates: int = Field(3, ge=1, le=20, description="Older visits (runs of consecutive scans) "
                                     "tried per loop attempt, nearest first")
    loop_min_score: float = Field(0.55, ge=0, le=1, description="Mean likelihood-field value at the end points a "
                                  "loop match needs (0..1)")
    loop_min_margin: float = Field(0.05, ge=0, le=1, description="A distinct alternative pose scoring within "
                                   "this of the best rejects the loop as aliased (0..1)")
    loop_reject_sigma: float = Field(4.0, gt=0, description="After an optimisation, loop edges with a whitened "
                                     "residual above this are removed as inconsistent (standard deviations)")
    loop_final_pass: bool = Field(True, description="At the end, also match every loop_every-th scan against "
                                  "later visits of its place (corrects early steps no online loop could see)")
    loop_result: Literal["checked", "graph"] = Field(
        "checked", description="What trajectory_optimized.tum (and the map) is: checked = the loop-closed graph "
                               "only where its map contradicts itself less than the streamed poses' map does "
                               "(end points in space that visits further along the path saw free, "
                               "fusionkit.plugins.hector_lidar.consistency), else the streamed poses; graph = "
                               "always the graph.  The graph's own poses also go to trajectory_graph.tum")
    loop_check_block_m: float = Field(10.0, gt=0, description="Consistency check: path length per block; end "
                                      "points are checked against blocks that are not the same or next "
                                      "one, metres")
    loop_check_tolerance_m: float = Field(0.2, ge=0, description="Consistency check: an end point this close to "
                                          "a cell the other blocks hit does not conflict, metres")
    loop_odometry_sigma_m: float = Field(0.05, gt=0, description="Graph: std of a scan-to-submap match's "
                                         "translation, metres (along its best-constrained direction with "
                                         "loop_odometry_information hessian)")
    loop_odometry_information: Literal["isotropic", "hessian"] = Field(
        "hessian", description="Graph: a scan-to-submap step's translation information: isotropic "
                               "(loop_odometry_sigma_m both ways) or shaped by the match's J^T J (hessian: a "
                               "corridor match is weak along the corridor, by 1/sqrt(conditioning), at most 10x "
                               "the sigma), so loops can correct a slip along it")
    loop_odometry_sigma_rad: float = Field(0.02, gt=0, description="Graph: std of its rotation, radians")
    loop_sigma_m: float = Field(0.05, gt=0, description="Graph: std of a loop match's translation, metres")
    loop_sigma_rad: float = Field(0.02, gt=0, description="Graph: std of a loop match's rotation, radians")
    # -- attitude compensation -------------------------------------------------------------------------
    attitude: Literal["auto", "imu", "off"] = Field(
        "auto", description="Level the scans with the IMU's roll and pitch: imu (required), auto (when an imu "
                            "stream is wired), off")
    tilt_gain: float = Field(0.02, ge=0, le=1, description="Tilt filter weight of measured gravity per IMU "
                             "sample, when the IMU gives no orientation (0..1)")
    sensor_height_m: float = Field(1.7, gt=0, description="Height of the scanner above the ground, metres")
    ground_margin_m: float = Field(0.2, ge=0, description="Points lower than sensor_height - ground_margin "
                                   "below the scanner hit the ground and are dropped, metres")
    max_point_height_m: float | None = Field(None, gt=0, description="Levelled points higher than this above "
                                             "the scanner hit a ceiling and are dropped, metres (None: keep)")
    imu_timeout_s: float = Field(0.2, gt=0, description="An IMU attitude older than this at scan time is not "
                                 "used (the scan is used unlevelled, counted), s")
    # -- output ----------------------------------------------------------------------------------------
    covariance_floor: tuple[float, float, float] = Field(
        (1e-4, 1e-4, 1e-4), description="Added to the Hessian covariance diagonal: m^2, m^2, rad^2")
    unobserved_variance: float = Field(1e4, gt=0, description="Variance reported for z (m^2), roll and pitch "
                                       "(rad^2), which a 2D matcher does not observe")
    write_map: bool = Field(True, description="At the end, write MAP_NAME.pgm/.yaml/.png into the run directory")
    map_name: str = Field("map", pattern=r"^[A-Za-z0-9_.-]+$", description="Base name of the map files")
    map_frame: FrameId = Field("map", description="Frame the poses are expressed in")
    body_frame: FrameId = Field("base_link", description="Frame whose pose is reported")
    laser_frame: str = Field("laser", description="Frame of the scans (T_body_laser from the transform "
                                 "tree; identity if unknown)")
    imu_frame: str = Field("imu", description="Frame of the IMU (T_body_imu from the tree; identity if "
                               "unknown)")
