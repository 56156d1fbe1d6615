"""Schema of ``orb_tracker``: camera calibration apart from the estimator's settings."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel


class CameraConfig(StrictModel):
    """Intrinsics of the tracked camera (as a Kalibr / EuRoC calibration states them)."""

    model: Literal["pinhole", "fisheye"] = Field(
        "pinhole", description="Projection model: 'pinhole' with radial-tangential distortion (k1 k2 p1 p2 [k3]), "
                               "or 'fisheye' = Kannala-Brandt equidistant (k1 k2 k3 k4)")
    intrinsics: list[float] | None = Field(
        None, min_length=4, max_length=4,
        description="fx, fy, cx, cy in pixels; None = the camera of the frames from the recording's "
                    "calibration (EuRoC sensor.yaml, KITTI calib.txt, ...), and where it has none the "
                    "tracker warns and reports 'lost'")
    distortion: list[float] = Field(
        default_factory=list, max_length=5,
        description="Distortion coefficients, dimensionless: radtan k1 k2 p1 p2 [k3], fisheye k1 k2 k3 k4; "
                    "empty = none (rectified images)")

    @model_validator(mode="after")
    def _check(self) -> CameraConfig:
        if self.model == "fisheye" and len(self.distortion) not in (0, 4):
            raise ValueError(f"fisheye distortion needs 4 coefficients (k1 k2 k3 k4), got {len(self.distortion)}")
        if self.model == "pinhole" and len(self.distortion) not in (0, 4, 5):
            raise ValueError(f"radtan distortion needs 4 or 5 coefficients (k1 k2 p1 p2 [k3]), "
                             f"got {len(self.distortion)}")
        if self.intrinsics is not None and (self.intrinsics[0] <= 0 or self.intrinsics[1] <= 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.intrinsics[0]}, fy={self.intrinsics[1]}")
        return self


class OrbTrackerConfig(StrictModel):
    camera: CameraConfig = Field(default_factory=CameraConfig, description="Camera calibration (pixels)")
    # --- features
    n_features: int = Field(1000, ge=50, le=20000, description="ORB keypoints kept per frame (count)")
    scale_factor: float = Field(1.2, gt=1.0, le=2.0, description="Pyramid scale ratio between levels (>1)")
    n_levels: int = Field(8, ge=1, le=16, description="Pyramid levels (count)")
    fast_threshold: int = Field(20, ge=1, le=100, description="FAST corner threshold, grey levels (0-255)")
    min_fast_threshold: int = Field(7, ge=1, le=100, description="FAST threshold of a second pass on frames "
                                                                 "where the first found under half the "
                                                                 "features, grey levels")
    grid_cols: int = Field(16, ge=1, le=100, description="Bucketing grid columns: features spread over the image")
    grid_rows: int = Field(8, ge=1, le=100, description="Bucketing grid rows")
    # --- initialization
    init_min_matches: int = Field(100, ge=8, description="Matches to the reference frame needed to try "
                                                         "initializing; fewer replaces the reference (count)")
    init_min_points: int = Field(80, ge=8, description="Triangulated points needed to accept an initialization")
    init_min_parallax_deg: float = Field(1.0, gt=0, description="Median parallax needed to accept, degrees")
    init_max_frames: int = Field(30, ge=2, description="Frames one reference is kept before it is replaced")
    init_baseline_m: float | None = Field(
        None, gt=0, description="Scale hook: the metric distance between the first two keyframes' cameras (from "
                                "IMU dead reckoning or truth), metres; the map is scaled to it.  None = the "
                                "first keyframe's median scene depth is 1 map unit")
    # --- tracking
    min_tracked: int = Field(30, ge=6, description="Inlier map-point matches below which tracking is lost")
    search_radius_px: float = Field(15.0, gt=0, description="Search window around the motion-model "
                                                            "projection at octave 0, pixels")
    local_radius_px: float = Field(4.0, gt=0, description="Search window when tracking the local map, pixels "
                                                          "at octave 0 (grows with the octave)")
    local_keyframes: int = Field(10, ge=1, description="Covisible keyframes whose points form the local map")
    # --- keyframes
    keyframe_ratio: float = Field(0.9, gt=0, le=1, description="New keyframe when tracked points fall below this "
                                                               "fraction of the reference keyframe's")
    keyframe_max_frames: int = Field(10, ge=1, description="New keyframe at the latest after this many frames")
    keyframe_min_frames: int = Field(0, ge=0, description="No new keyframe before this many frames")
    # --- back end
    mapping: Literal["thread", "inline", "pipelined"] = Field(
        "thread", description="'thread': local mapping and bundle adjustment in a background thread (never "
                              "blocks tracking); 'inline': run it right after each keyframe (deterministic); "
                              "'pipelined': a background thread whose results reach the map at fixed points "
                              "(a keyframe's new points from the next frame, its BA, keyframe culling and loop "
                              "closing at the next keyframe): deterministic, and tracking overlaps the BA")
    mapping_max_lag_keyframes: int = Field(
        0, ge=0, le=10, description="Thread mode: keyframes the back end may fall behind by (count).  0 = a new "
                                    "keyframe waits until the previous one is mapped (tracking of the frames "
                                    "between keyframes still overlaps with mapping); >0 = tracking never waits "
                                    "and skips keyframes while that many are queued (real-time, less accurate "
                                    "when the machine is slower than the camera)")
    mapping_complete_turn_rad_s: float | None = Field(
        None, ge=0, description="Pipelined mapping: a keyframe taken while the camera turns at least this fast "
                                "(rad/s, over the last tracked step) is mapped completely, its BA, keyframe "
                                "culling and loop closing too, before the next frame is tracked (as inline: in a "
                                "fast turn the next frames need the refined points); 0: every keyframe (inline's "
                                "results, in the thread); None: never")
    ba_window: int = Field(12, ge=2, description="Keyframes optimized by local bundle adjustment")
    ba_iterations: int = Field(15, ge=1, description="Function evaluations budget of local BA, scaled by parameters")
    triangulation_neighbours: int = Field(12, ge=1, description="Covisible keyframes searched for new map points")
    triangulation_min_parallax_deg: float = Field(
        1.14593, gt=0, le=30, description="Least angle between the two viewing rays of a new map point, degrees "
                                        "(1.14593: cos 0.9998, as ORB-SLAM)")
    triangulation_widest_first: bool = Field(
        False, description="Search the neighbours with the widest baseline first, so a keypoint is "
                           "triangulated from the best-conditioned pair (else: most covisible first)")
    fast_turn_rad_s: float | None = Field(
        None, gt=0, description="Keyframes taken while the camera turns faster than this (motion model) "
                                "create no new map points and are not used to triangulate others' "
                                "points, rad/s; None = no limit")
    fast_turn_new_points: bool = Field(
        False, description="With `fast_turn_rad_s`: keyframes in a fast turn still create points, but only "
                           "with partners taken outside fast turns")
    fast_turn_keyframe_frames: int = Field(
        1, ge=1, le=20, description="With `fast_turn_rad_s`: in a fast turn a new keyframe comes at the earliest "
                                    "this many frames after the last one, unless tracking runs thin (frames)")
    fast_turn_min_parallax_deg: float | None = Field(
        None, gt=0, le=30, description="With `fast_turn_rad_s`: a keyframe taken in a fast turn may still be "
                                       "the partner that triangulates a point with a new keyframe when the rays "
                                       "meet at this angle or more, degrees; None = never")
    turn_speed_rad_s: float | None = Field(
        None, gt=0, description="Carry the map scale through turns faster than this by the walking speed "
                                "(orb_tracker/turn_scale.py): after such a turn, what it created is scaled so "
                                "that the speed matches the speed before it, rad/s; None = off")
    turn_speed_settle_frames: int = Field(
        4, ge=2, le=40, description="With `turn_speed_rad_s`: straight frames after the turn over which its "
                                    "speed is measured (frames)")
    turn_speed_tolerance: float = Field(
        1.15, gt=1, le=10, description="With `turn_speed_rad_s`: speed ratio (after / before, or its inverse) "
                                       "above which the turn is rescaled (ratio)")
    keyframe_culling: bool = Field(False, description="Take out keyframes whose map points are at least "
                                                      "`keyframe_culling_ratio` seen by 3 other keyframes at a "
                                                      "similar scale (ORB-SLAM's rule).  Off by default: with it "
                                                      "the loop corrections of the simulated room walks came out "
                                                      "worse (benchmarks/bench_orb_loop.py)")
    keyframe_culling_ratio: float = Field(0.9, gt=0, le=1, description="Redundant-point fraction that culls a "
                                                                     "keyframe (fraction)")
    # --- place recognition and loop closing
    vocabulary: str | None = Field(None, description="ORB vocabulary file (.npz written by "
                                                     "fusionkit.plugins.orb_tracker.train_vocabulary); None = the "
                                                     "vocabulary shipped with the package")
    loop_closing: bool = Field(True, description="Detect loops on new keyframes (bag of words), verify them "
                                                 "(Sim3 RANSAC) and correct the map (Sim3 pose graph), in the "
                                                 "back end")
    loop_min_consistency: int = Field(3, ge=0, le=20, description="Consecutive keyframes that must see the "
                                                                  "same candidate place before it is tried "
                                                                  "(count)")
    loop_min_matches: int = Field(40, ge=10, description="Map point matches a Sim3-verified loop needs, "
                                                         "counted by projection of the loop's neighbourhood")
    loop_global_ba_iterations: int = Field(
        0, ge=0, le=100, description="Levenberg-Marquardt iterations of a global bundle adjustment (every "
                                      "keyframe and point) after each loop correction, as ORB-SLAM runs one: "
                                      "in its own thread with `mapping: thread` (tracking and local mapping "
                                      "go on; merged with what they made meanwhile), at once with `inline` "
                                      "and `pipelined` (repeatable); 0 = none, the default: its memory "
                                      "(about 1.6 kB an observation while it solves) is too much for "
                                      "long walks (count)")
    loop_covisibility_weights: bool = Field(False, description="Weight each pose-graph edge by the map points "
                                                              "its keyframes share (/100), so a loop "
                                                              "correction bends the graph where the map is "
                                                              "weakly held (fast turns); false = all edges 1")
    # --- map storage
    mode: Literal["slam", "localization"] = Field(
        "slam", description="'slam': build the map; 'localization': track and relocalize against the map "
                            "of `map_load` without inserting keyframes or changing the map")
    map_load: str | None = Field(None, description="Map file (.npz, see orb_tracker/map_io.py) to start "
                                                   "from; None = start with an empty map")
    map_save: str | None = Field(None, description="Write the map to this .npz file when the node closes; "
                                                   "None = not saved")
    # --- recovery
    recently_lost_frames: int = Field(10, ge=0, description="For this many frames after a loss the motion "
                                                            "model, carried over the lost frames, is tried "
                                                            "first (wide search of the local map), frames")
    relocalize: bool = Field(True, description="Relocalize against the map (PnP RANSAC) after a tracking loss")
    reset_after_lost_frames: int = Field(30, ge=1, description="Lost frames after which, with a map of at most "
                                                               "`reset_max_keyframes`, the map is dropped and "
                                                               "initialization starts again")
    reset_max_keyframes: int = Field(5, ge=2, description="Maps up to this many keyframes are reset when lost")
    # --- priors
    prior_weight: Literal["rotation", "full", "ignore"] = Field(
        "full", description="How an external prior (pose or twist input) shapes the motion model: 'full' "
                            "uses its rotation and its translation scaled into map units, 'rotation' only "
                            "its rotation, 'ignore' disables it")
    control_prior: bool = Field(True, description="Use PosePrior records on the `control` input (e.g. the "
                                                  "fusion graph's camera pose in this map, map units) as the "
                                                  "motion model's prior, before `prior` / `prior_twist`; "
                                                  "priors in another map's frame are ignored")
    prior_rotation_std_rad: float | None = Field(
        None, gt=0, description="Sigma of a control prior's frame-to-frame rotation, rad: with it the prior is "
                                "also a weighted term of the pose optimization (not only the motion model's "
                                "seed), and its newest pose is extrapolated to the frame time (it may "
                                "lag a sample); None = seed only, as it comes")
    prior_translation_std_frac: float | None = Field(
        None, gt=0, description="Sigma of a control prior's frame-to-frame translation, as a fraction of its "
                                "length (map units at the sender's scale); None = no translation term")
    prior_min_turn_rad_s: float = Field(
        0.0, ge=0, description="The weighted prior terms apply only while the prior turns the camera faster "
                               "than this, rad/s (monocular translation is weak in fast turns); 0 = always")
    prior_keyframe_motion: bool = Field(
        True, description="With `prior_rotation_std_rad`: a keyframe whose every frame since the previous "
                          "keyframe had a weighted prior keeps the chained prior motion as a relative-pose "
                          "term of the local bundle adjustment")
    T_body_cam: list[list[float]] | None = Field(
        None, description="4x4 extrinsic: camera optical frame in the prior's body frame (metres); "
                          "None = the prior is given in the camera frame itself")
    # --- output
    world_frame: FrameId = Field("map", description="Frame the poses are expressed in (the first keyframe's "
                                                    "camera, in the map's arbitrary scale)")
    camera_frame: FrameId = Field("cam0", description="Frame whose pose is reported")

    @model_validator(mode="after")
    def _check_mode(self) -> OrbTrackerConfig:
        if self.mode == "localization" and self.map_load is None:
            raise ValueError("mode 'localization' needs a map: set map_load to a map file")
        return self
