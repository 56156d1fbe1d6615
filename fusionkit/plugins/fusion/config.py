"""Schema of ``fusion_ekf``: estimator settings, IMU noise, and one entry per measurement port."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel

Angle = Literal["roll", "pitch", "yaw"]
Dim = Literal["x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz"]

_PORT_OF_MODEL = {"pose": "pose", "visual_pose": "pose", "position": "pose", "gps": "gps", "velocity": "twist"}
_DIMS_OF_MODEL: dict[str, set[str]] = {
    "pose": {"x", "y", "z", "roll", "pitch", "yaw"},
    "visual_pose": {"x", "y", "z", "roll", "pitch", "yaw"},
    "position": {"x", "y", "z"},
    "gps": {"x", "y", "z"},
    "velocity": {"vx", "vy", "vz"},
}


class SourceConfig(StrictModel):
    """How one measurement port is fused."""

    model: Literal["pose", "visual_pose", "position", "gps", "velocity"] = Field(
        description="pose: a pose of the sensor in the world (motion capture, LIDAR); visual_pose: a tracker's "
                    "pose in its own map frame, in visual units (scaled by the scale state, each map frame_id "
                    "tied to the world by its own state block); position: the position part of pose records "
                    "(world/ENU, m); gps: GpsFix records turned into ENU metres around the first fix; velocity: "
                    "twist records (linear part, m/s)")
    measures: list[Dim] = Field(description="Dimensions fused, by name: x y z roll pitch yaw (poses), x y z "
                                            "(positions), vx vy vz (velocities)")
    sensor_frame: str | None = Field(None, description="Frame of the sensor, looked up in the pipeline's frames "
                                                       "relative to imu_frame; None: the sensor is at the IMU")
    position_std_m: float = Field(0.05, gt=0, description="Position noise, one sigma, m (visual poses: "
                                                          "visual units)")
    rotation_std_rad: float = Field(0.01, gt=0, description="Orientation noise, one sigma, rad")
    velocity_std_m_s: float = Field(0.05, gt=0, description="Velocity noise, one sigma, m/s")
    use_record_covariance: bool = Field(False, description="Use the record's own covariance when it has one "
                                                           "instead of the *_std values")
    velocity_frame: Literal["world", "body"] = Field("body", description="velocity model: whether twists are "
                                                                         "in the world or in the sensor frame")
    skip_status: list[str] = Field(default_factory=lambda: ["lost", "initializing"], description="Pose records "
                                   "whose status is one of these are not fused (a tracker repeats its last pose "
                                   "while lost); counted as <port>_skipped")
    gate_probability: float = Field(0.999, gt=0, le=1, description="Mahalanobis gate: reject an innovation "
                                    "beyond this chi-square quantile (1: no gating); rejections are counted")
    max_consecutive_rejections: int = Field(20, ge=1, description="After this many gated-out measurements in a "
                                            "row the next one is fused ungated (the filter, not the sensor, is "
                                            "then more likely wrong); counted as <port>_gate_overrides")
    timeout_s: float = Field(1.0, gt=0, description="No data for this long, s: warn, count and predict only "
                                                    "until it returns")
    metric_noise: bool = Field(False, description="visual_pose: position_std_m is in metres and is turned into "
                                                  "visual units by the current scale estimate (a map whose scale "
                                                  "shrinks gets a proportionally smaller noise); False: visual "
                                                  "units")
    reanchor_s: float | None = Field(None, gt=0, description="visual_pose: tie the map frame to the world again "
                                     "through the current estimate every this many seconds, s, so that poses are "
                                     "fused relative to the latest anchor (a monocular map's scale drifts; like "
                                     "keyframe-to-keyframe motions); None: tie once at the map's first pose")
    reanchor_rotation_rad: float | None = Field(None, gt=0, description="visual_pose: also tie the map again "
                                                "when the tracker's camera has turned this much since the last "
                                                "anchor, rad (a monocular map's scale changes in turns); None: "
                                                "never")
    scale_turn_std: float | None = Field(None, gt=0, description="visual_pose: relative scale random walk per "
                                         "radian of the tracker's own rotation, 1/sqrt(rad) (0.03: about 3 % per "
                                         "turn of 1 rad), added before each pose is fused; None: none")
    turn_skip_rad_s: float | None = Field(None, gt=0, description="visual_pose: poses while the tracker's "
                                          "camera turns faster than this, rad/s, are not fused (counted as "
                                          "<port>_skipped_turning; a monocular tracker is least accurate there, "
                                          "the IMU carries the pose) and the map is tied again at the next one; "
                                          "None: every pose is fused")
    reanchor_keep_rotation: bool = Field(False, description="visual_pose: a re-tie (reanchor_s, "
                                         "reanchor_rotation_rad, turns) moves only the map frame's origin and "
                                         "keeps its rotation and what the filter knows of it (a tracker's "
                                         "rotation drifts far less than its scale); False: the whole frame is "
                                         "tied again from the current estimate")
    reanchor_after_rejections: int | None = Field(None, ge=1, description="visual_pose: after this many gated-out "
                                                  "poses in a row, tie the map again and let its scale be found "
                                                  "anew (sigma reanchor_scale_std_frac); counted as "
                                                  "<port>_scale_resets; None: never")
    reanchor_scale_std_frac: float = Field(0.5, gt=0, description="visual_pose: scale sigma after such a "
                                           "reset, as a fraction of the scale")

    @model_validator(mode="after")
    def _dims_fit(self) -> SourceConfig:
        bad = [d for d in self.measures if d not in _DIMS_OF_MODEL[self.model]]
        if bad or not self.measures:
            raise ValueError(f"model {self.model!r} measures {sorted(_DIMS_OF_MODEL[self.model])}, "
                             f"got {list(self.measures)}")
        if len(set(self.measures)) != len(self.measures):
            raise ValueError(f"measures lists a dimension twice: {list(self.measures)}")
        return self


class VisualInertialConfig(StrictModel):
    """Visual-inertial alignment of each new visual map (the inertial initialisation of VINS-Mono and
    ORB-SLAM3): from the map's first pose on, its poses and the IMU integrated from there are aligned by
    maximum likelihood (scale, gravity direction, velocities, accelerometer bias; fusion/vi_align.py), and
    the result, with its covariance, replaces the filter's estimate of them."""

    every_s: float = Field(0.5, gt=0, description="Align again after this much more of the map's poses, s")
    min_window_s: float = Field(1.0, gt=0, description="First alignment once the map's poses span this, s")
    max_window_s: float = Field(10.0, gt=0, description="Last alignment once they span this, s (the window "
                                "grows from the map's first pose; after it the filter alone goes on)")
    handover_scale_std_frac: float = Field(0.05, gt=0, description="Hand an alignment to the filter only "
                                           "when its scale sigma is below this fraction of the scale")
    repeat: bool = Field(True, description="Hand every later alignment (up to max_window_s) to the filter "
                                           "too; False: the first one only")
    accel_noise_density: float | None = Field(None, gt=0, description="Accelerometer white noise of the "
                                              "alignment, m/s^2/sqrt(Hz); None: the filter's")
    accel_bias_walk: float | None = Field(None, ge=0, description="Accelerometer-bias random walk of the "
                                          "alignment, m/s^3/sqrt(Hz) (one bias per bias_segment_s); None: the "
                                          "filter's accel_random_walk; 0: one constant bias")
    bias_segment_s: float = Field(1.0, gt=0, description="Length of each bias segment of the alignment, s")
    tilt_std_rad: float = Field(0.05, gt=0, description="Prior sigma of the tilt correction of the "
                                                        "filter's attitude at the map's start, rad")


class BeforeTrackConfig(StrictModel):
    """gps_track: publish from the IMU before the GPS track gives the heading, so that the output has no gap
    at the start.  The filter starts on the ``static_samples``-th IMU sample (tilt from their mean specific
    force, yaw 0 with a large sigma, at the origin); GPS sources are not fused until the track gives the
    heading; then position, velocity and attitude are set from the track (the map output jumps there, the
    odom output, which integrates only the predictions, does not)."""

    yaw_std_rad: float = Field(3.0, gt=0, description="Yaw sigma until the heading is known, rad (3: unknown)")
    position_std_m: float = Field(10.0, gt=0, description="Position sigma until then, m (the ENU origin is "
                                                          "the first fix)")
    velocity_std_m_s: float = Field(1.0, gt=0, description="Velocity sigma at the start, m/s (it may be moving)")


class InitConfig(StrictModel):
    mode: Literal["static", "gps_track", "imu_orientation"] = Field(
        "static", description="static: stand still for static_samples IMU samples (tilt from gravity, gyro bias "
                              "from the mean rate, yaw 0); gps_track: take position, velocity and heading from "
                              "the first two fixes of a gps/position source (moving vehicles; the direction of "
                              "travel in the body is that of the latest body-frame velocity record, else the x "
                              "axis of output_frame, else the IMU's); imu_orientation: start at the first IMU "
                              "sample that carries an "
                              "orientation (an AHRS/INS attitude), R_world_imu from it, the output frame at the "
                              "world origin, velocity 0 with velocity_std_m_s, gyro bias 0 (may be moving)")
    static_samples: int = Field(200, ge=1, description="IMU samples averaged for the static start (and for "
                                                       "the tilt of a gps_track before_track start)")
    yaw_rad: float = Field(0.0, ge=-3.15, le=3.15, description="static: the world's yaw of the start, rad (0: "
                           "the start's heading is the world's x axis; a map session moves the output into "
                           "its own world whatever this is)")
    position_std_m: float = Field(0.01, gt=0, description="Initial position sigma, m")
    velocity_std_m_s: float = Field(0.01, gt=0, description="Initial velocity sigma, m/s")
    tilt_std_rad: float = Field(0.02, gt=0, description="Initial roll/pitch sigma, rad")
    yaw_std_rad: float = Field(0.01, gt=0, description="Initial yaw sigma, rad (static: the world's yaw is "
                                                       "defined by the start, keep it small)")
    accel_bias_std_m_s2: float = Field(0.1, gt=0, description="Initial accelerometer-bias sigma, m/s^2")
    gyro_bias_std_rad_s: float = Field(0.005, gt=0, description="Initial gyro-bias sigma, rad/s")
    scale: float = Field(1.0, gt=0, description="Initial visual scale, visual units per metre")
    scale_std: float = Field(1.0, gt=0, description="Initial visual-scale sigma, visual units per metre")
    visual_still_window_s: float = Field(1.0, gt=0, description="Visual maps: if the tracker's velocity fitted "
                                         "over this window, s, is below 3 sigma of its noise, the body is taken "
                                         "as still (a zero-velocity update, whatever the scale)")
    visual_still_model: Literal["zupt", "velocity"] = Field("zupt", description="How a still tracker (see "
                                                            "visual_still_window_s) is fused: zupt: a zero-velocity "
                                                            "update with zupt.velocity_std_m_s, m/s; velocity: the "
                                                            "fitted tracker velocity itself, visual units/s with its "
                                                            "fitted sigma, through the scale and the map's rotation "
                                                            "(no metric speed is assumed, so a slow start taken for "
                                                            "stillness does not pin the velocity to 0)")
    scale_baseline_m: float | None = Field(None, gt=0, description="Visual maps that start while moving (a "
                                           "tracker initialises on parallax): wait until the body has moved "
                                           "this far since the map's first pose, m, take the first scale as "
                                           "tracker displacement / inertial displacement, and tie the map then; "
                                           "None: tie at the first pose with init.scale")
    scale_baseline_std_frac: float = Field(0.2, gt=0, description="Sigma of that first scale, as a fraction")
    visual_inertial: VisualInertialConfig | None = Field(None, description="Visual maps: a visual-inertial "
                                                          "alignment from each new map's first pose on, handed "
                                                          "to the filter as its scale, velocity, attitude, "
                                                          "accelerometer bias and map tie; None: the filter "
                                                          "alone finds them")
    gps_source: str | None = Field(None, description="gps_track: the source (input port) whose fixes start it")
    min_track_m: float = Field(2.0, gt=0, description="gps_track: distance between the two fixes, m")
    before_track: BeforeTrackConfig | None = Field(None, description="gps_track: publish from the IMU (large "
                                                   "heading sigma) until the track gives the heading; None: no "
                                                   "output until then")


class MapRescaleConfig(StrictModel):
    """Whole-map scale corrections sent to the tracker (a ``MapRescale`` record on the ``tracker_prior``
    control output): once the filter's scale of the tracker's current map has settled away from 1 map
    unit per metre, the tracker is told to multiply its map by ``1 / scale`` (so that its map becomes
    metric) and the filter's scale block, the map's origin and its recent positions are multiplied
    alike (the covariance with them).  Only for a tracker that applies the record (orb_tracker does, on
    its ``control`` input): the filter takes the tracker's later poses as being in the new units."""

    settled_std_frac: float = Field(0.02, gt=0, description="Correct only when the scale's sigma is below "
                                    "this fraction of the scale")
    deadband_frac: float = Field(0.05, gt=0, description="... and the scale is more than this fraction away "
                                 "from 1 (hysteresis: after a correction it is 1, so the next one waits for "
                                 "that much drift again)")
    min_interval_s: float = Field(5.0, ge=0, description="At most one correction of a map in this long, s")
    min_poses: int = Field(20, ge=0, description="Poses of the map fused before its first correction")


class ImuOrientationConfig(StrictModel):
    """The IMU samples' own orientation (an AHRS or INS attitude, ``R_world_imu``) fused as a measurement
    of the state's orientation, as robot_localization fuses an IMU's orientation."""

    measures: list[Angle] = Field(min_length=1,
        default_factory=lambda: list[Angle](["roll", "pitch", "yaw"]),
        description="Fused angles, by name (all three: the full rotation; a subset: ZYX Euler angles, e.g. "
                    "[roll, pitch] where the AHRS yaw is magnetic or broken)")
    rotation_std_rad: float = Field(0.035, gt=0, description="Noise of each angle, one sigma, rad")
    every: int = Field(1, ge=1, description="Fuse the orientation of one IMU sample in this many")
    gate_probability: float = Field(0.999, gt=0, le=1, description="Mahalanobis gate, chi-square quantile "
                                                                    "(1: no gating); rejections are counted")
    max_consecutive_rejections: int = Field(20, ge=1, description="After this many gated-out orientations in a "
                                            "row the next one is fused ungated (counted as "
                                            "imu_orientation_gate_overrides)")


class ZuptConfig(StrictModel):
    enabled: bool = Field(True, description="Zero-velocity updates while the IMU says the body is still")
    window: int = Field(40, ge=2, description="IMU samples in the stillness detector's window")
    accel_std_m_s2: float = Field(0.05, gt=0, description="Still if the accel-norm std over the window is below, "
                                                          "m/s^2")
    gyro_rad_s: float = Field(0.02, gt=0, description="Still if the mean gyro norm over the window is below, rad/s")
    velocity_std_m_s: float = Field(0.01, gt=0, description="Noise of the zero-velocity measurement, m/s")
    every: int = Field(10, ge=1, description="Apply one zero-velocity update every this many still samples")


class FusionConfig(StrictModel):
    """Settings of the ``fusion_ekf`` estimator (calibration comes from the pipeline's frames)."""

    filter: Literal["ekf", "ukf"] = Field("ekf", description="ekf: error-state EKF (Joseph update); ukf: "
                                                             "error-state UKF on filterpy's sigma points")
    gravity_m_s2: float = Field(9.81, gt=0, description="Local gravity magnitude, m/s^2")
    accel_noise_density: float = Field(2.0e-3, gt=0, description="Accelerometer white noise, m/s^2/sqrt(Hz)")
    gyro_noise_density: float = Field(1.7e-4, gt=0, description="Gyro white noise, rad/s/sqrt(Hz)")
    accel_random_walk: float = Field(3.0e-3, gt=0, description="Accelerometer bias random walk, m/s^3/sqrt(Hz)")
    gyro_random_walk: float = Field(1.9e-5, gt=0, description="Gyro bias random walk, rad/s^2/sqrt(Hz)")
    gyro_limit_rad_s: float | None = Field(None, gt=0, description="Gyro full scale, rad/s: a sample with a "
                                           "component at 99 % of it is saturated; its rotation then gets "
                                           "saturated_rate_std of process noise (counted); None: never")
    saturated_rate_std_rad_s: float = Field(5.0, gt=0, description="Rate error assumed while saturated, rad/s")
    interpolated_imu_tolerance: float | None = Field(None, gt=0, description="Flag IMU samples that lie on a "
                                                     "straight line with the two before (second difference below "
                                                     "this, rad/s and m/s^2): a recording's interpolated gap, not "
                                                     "a measurement; they get the degraded_* process noise "
                                                     "(counted); None: never")
    degraded_rate_std_rad_s: float = Field(0.2, gt=0, description="Rate error assumed for a flagged sample, rad/s")
    degraded_accel_std_m_s2: float = Field(2.0, gt=0, description="Acceleration error assumed for a flagged "
                                                                   "sample, m/s^2")
    imu_average_samples: int = Field(1, ge=1, le=50, description="Causal moving average over this many IMU "
                                     "samples before the filter sees them (vibration; delays the signal by "
                                     "(n-1)/2 samples); 1: off")
    scale_random_walk: float = Field(1e-4, ge=0, description="Visual-scale drift, (visual units per metre)/sqrt(s)")
    max_visual_maps: int = Field(2, ge=0, le=16, description="Visual map frames the state holds (a tracker's "
                                                             "new map after a loss takes the next one)")
    per_map_scale: bool = Field(False, description="Give each visual map its own scale block (scale for "
                                "vmap0, scale<i> for vmap<i>): a tracker's new map after a loss has a unit of "
                                "its own, found anew (init.scale / init.scale_std, or its baseline) while the "
                                "old map keeps its scale; False: every map shares one scale")
    merge_returning_maps: Literal["retie", "correct", "off"] = Field(
        "retie", description="When a visual source's poses return to an older map after a newer one (a tracker "
                             "relocalized in a map it had before), the newer map is expressed by the older "
                             "one (its later poses are fused in the older map, its session tie follows the "
                             "older map's) and its block is freed; counted as visual_maps_merged.  retie: the "
                             "older map is tied again at the current estimate (the output does not jump; drift "
                             "since the older map was left stays); correct: the returning pose is fused against "
                             "the older map's tie, ungated (the map output takes the correction like a loop "
                             "closure, the odom output does not jump); off: no merge, the older tie is used as "
                             "it was")
    map_rescale: MapRescaleConfig | None = Field(None, description="Send the tracker whole-map scale "
                                                 "corrections so that its map becomes metric; None: never")
    init: InitConfig = Field(default_factory=InitConfig, description="How the filter starts")
    zupt: ZuptConfig = Field(default_factory=ZuptConfig, description="Zero-velocity updates")
    imu_orientation: ImuOrientationConfig | None = Field(None, description="Fuse the IMU samples' own "
                                                         "orientation as a measurement; None: never")
    output_frame: FrameId | None = Field(None, description="Frame whose pose the odom and map outputs carry "
                                         "(e.g. base_link), looked up in the pipeline's frames relative to "
                                         "imu_frame; None: the IMU's pose")
    sources: dict[str, SourceConfig] = Field(default_factory=dict, description="Input port (pose_*, gps_*, "
                                             "twist_*) -> how it is fused")
    map_session_in: str | None = Field(None, description="A map session (map_session.json of an earlier run): "
                                       "a tracker map it knows (same frame_id) is taken with its stored tie "
                                       "and scale, and the output moves into that run's world")
    map_session_out: bool = Field(True, description="Write the visual maps' ties and scales to "
                                                    "DIR/map_session.json at the end of a run with a run directory")
    max_lag_s: float = Field(0.5, ge=0, description="Measurements up to this much older than the newest IMU "
                                                    "sample are applied at their own time (buffer and replay), s")
    output_decimation: int = Field(10, ge=1, description="Emit odom and map poses every this many IMU samples")
    tracker_prior_every: int | None = Field(None, ge=1, description="Emit on `tracker_prior` (a control output, "
                                            "may feed back to the tracker) the tracker camera's predicted pose "
                                            "in its latest map, in map units (PosePrior), every this many IMU "
                                            "samples; None: never")
    imu_frame: FrameId = Field("imu", description="Frame of the IMU (the state's body)")
    map_frame: FrameId = Field("map", description="Frame of the map output (takes GPS and absolute poses; "
                                                  "may jump)")
    odom_frame: FrameId = Field("odom", description="Frame of the odom output (continuous, never jumps)")
    body_frame: FrameId = Field("base_link", description="child_frame_id of the outputs (the IMU's pose, or "
                                                        "output_frame's)")

    @model_validator(mode="after")
    def _ports_fit(self) -> FusionConfig:
        for port, src in self.sources.items():
            prefix = _PORT_OF_MODEL[src.model]
            if not port.startswith(prefix):
                raise ValueError(f"source {port!r}: model {src.model!r} reads {prefix!r} records, so its port "
                                 f"name must start with {prefix!r}")
        if self.init.before_track is not None and self.init.mode != "gps_track":
            raise ValueError(f"init.before_track needs init.mode 'gps_track', got {self.init.mode!r}")
        vi = self.init.visual_inertial
        if vi is not None and self.max_visual_maps == 0:
            raise ValueError("init.visual_inertial aligns visual maps: max_visual_maps must be at least 1, got 0")
        if vi is not None and vi.min_window_s > vi.max_window_s:
            raise ValueError(f"init.visual_inertial: min_window_s {vi.min_window_s} is above max_window_s "
                             f"{vi.max_window_s}")
        if self.init.mode == "gps_track":
            g = self.init.gps_source
            if g is None or g not in self.sources or self.sources[g].model not in ("gps", "position"):
                raise ValueError("init.mode 'gps_track' needs init.gps_source naming a gps or position source, "
                                 f"got {g!r}")
        return self


class TruthScaledPoseConfig(StrictModel):
    """Settings of ``truth_scaled_pose``: turn truth poses into a stand-in for a monocular tracker."""

    scale: float = Field(0.37, gt=0, description="Visual units per metre: positions are multiplied by it "
                                                 "(the 2016 study's experiment; EuRoC V1_01 test: 0.37)")
    position_noise: float = Field(0.01, ge=0, description="White noise added to the scaled positions, one "
                                                          "sigma, visual units")
    rotation_noise_rad: float = Field(0.01, ge=0, description="White rotation noise, one sigma per axis, rad")
    every: int = Field(1, ge=1, description="Keep one truth pose in this many (truth at 200 Hz -> 20 Hz: 10)")
    seed: int = Field(0, description="Seed of the noise generator (runs are repeatable)")
    map_frame: str = Field("vmap_truth", description="frame_id of the output poses: the stand-in tracker's map")
