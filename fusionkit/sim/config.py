"""The simulator's strict schema: scenario, motion, and every sensor with its rate, noise and errors."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationError

from fusionkit.core.config import StrictModel
from fusionkit.errors import ConfigError

__all__ = ["CameraSim", "GpsSim", "ImuSim", "InsSim", "LidarSim", "MocapSim", "SimConfig", "sim_config"]

Scenario = Literal["room", "trail"]
Pattern = Literal["static", "linear", "rotation", "square_cw", "square_ccw", "circle_in", "circle_out",
                  "erratic", "head_turns", "jumping", "trail"]
Vec3 = tuple[float, float, float]


class CameraSim(StrictModel):
    enabled: bool = Field(True, description="Render camera frames")
    rate_hz: float = Field(20.0, gt=0, le=200, description="Frame rate, Hz (the study: 20-60)")
    width: int = Field(752, ge=16, le=4096, description="Image width, pixels")
    height: int = Field(480, ge=16, le=4096, description="Image height, pixels")
    model: Literal["radtan", "fisheye"] = Field("radtan", description="Pinhole with radial-tangential "
                                                "distortion (EuRoC cam0) or equidistant fisheye")
    exposure_s: float = Field(0.008, ge=0, le=0.1, description="Exposure time (motion blur), s")
    blur_samples: int = Field(4, ge=1, le=32, description="Warped copies averaged for motion blur (1: none)")
    noise_sigma: float = Field(2.0, ge=0, le=50, description="Pixel noise, grey levels (1 sigma)")
    gain_variation: float = Field(0.0, ge=0, le=0.9, description="Auto-exposure swing, fraction of the "
                                  "mean brightness (0: constant exposure)")
    gain_period_s: float = Field(7.0, gt=0, description="Period of the exposure swing, s")
    glare: float = Field(0.0, ge=0, le=1, description="Glare halo around the ceiling light, fraction of white")
    supersample: int = Field(1, ge=1, le=4, description="Rays per pixel side: k x k rays over each pixel, "
                             "averaged (area sampling, no aliased edges; k^2 times the render time)")
    translation_m: Vec3 = Field((0.09, 0.0, 0.05), description="Camera centre in the body (IMU) frame, m")
    pitch_down_deg: float = Field(8.0, ge=-90, le=90, description="Camera tilt below the body's forward axis, deg")


class ImuSim(StrictModel):
    rate_hz: float = Field(200.0, gt=0, le=2000, description="IMU rate, Hz (the study: 200-500)")
    gyro_noise_density: float = Field(1.6968e-4, ge=0, description="Gyro white noise, rad/s/sqrt(Hz)")
    accel_noise_density: float = Field(2.0e-3, ge=0, description="Accelerometer white noise, m/s^2/sqrt(Hz)")
    gyro_random_walk: float = Field(1.9393e-5, ge=0, description="Gyro bias random walk, rad/s^2/sqrt(Hz)")
    accel_random_walk: float = Field(3.0e-3, ge=0, description="Accelerometer bias random walk, m/s^3/sqrt(Hz)")
    gyro_turn_on_bias: float = Field(0.005, ge=0, description="Gyro turn-on bias, rad/s (1 sigma per axis)")
    accel_turn_on_bias: float = Field(0.05, ge=0, description="Accelerometer turn-on bias, m/s^2 (1 sigma)")
    gyro_scale_error: float = Field(0.002, ge=0, le=0.5, description="Gyro scale-factor error (1 sigma), fraction")
    accel_scale_error: float = Field(0.002, ge=0, le=0.5, description="Accel scale-factor error (1 sigma), fraction")
    gyro_limit_rad_s: float | None = Field(8.5, gt=0, description="Gyro saturation, rad/s (None: unlimited)")
    accel_limit_m_s2: float | None = Field(176.0, gt=0, description="Accelerometer saturation, m/s^2 (18 g)")

    def noise_free(self) -> ImuSim:
        """The ideal IMU: no noise, bias, scale error or saturation."""
        return self.model_copy(update={k: 0.0 for k in (
            "gyro_noise_density", "accel_noise_density", "gyro_random_walk", "accel_random_walk",
            "gyro_turn_on_bias", "accel_turn_on_bias", "gyro_scale_error", "accel_scale_error")}
            | {"gyro_limit_rad_s": None, "accel_limit_m_s2": None})


class InsSim(StrictModel):
    enabled: bool = Field(True, description="Simulate the INS attitude output")
    rate_hz: float = Field(53.0, gt=0, le=1000, description="INS output rate, Hz (the study: 53)")
    attitude_noise_rad: float = Field(0.002, ge=0, description="White attitude noise, rad (1 sigma)")
    yaw_drift_rad_s: float = Field(5e-4, ge=0, description="Heading random walk, rad/sqrt(s)")
    gyro_noise_rad_s: float = Field(0.003, ge=0, description="Rate noise, rad/s (1 sigma)")
    accel_noise_m_s2: float = Field(0.02, ge=0, description="Specific-force noise, m/s^2 (1 sigma)")


class MocapSim(StrictModel):
    enabled: bool = Field(True, description="Simulate motion-capture truth (room only)")
    rate_hz: float = Field(100.0, gt=0, le=1000, description="Mocap rate, Hz")
    jitter_m: float = Field(0.0005, ge=0, description="Position jitter, m (1 sigma)")
    jitter_rad: float = Field(0.001, ge=0, description="Attitude jitter, rad (1 sigma)")
    marker_m: Vec3 = Field((0.0, 0.0, 0.12), description="Marker-body origin in the body frame, m")
    origin_m: Vec3 = Field((0.3, -0.2, 0.0), description="Mocap origin in the (z-up) world, m")


class LidarSim(StrictModel):
    enabled: bool = Field(True, description="Simulate the 2D LIDAR (Hokuyo UTM-30LX)")
    rate_hz: float = Field(40.0, gt=0, le=200, description="Scan rate, Hz")
    beams: int = Field(1081, ge=2, le=10000, description="Beams per scan (UTM-30LX: 1081 = 0.25 deg over 270)")
    fov_deg: float = Field(270.0, gt=0, le=360, description="Field of view, deg")
    range_min_m: float = Field(0.1, ge=0, description="Minimum range, m")
    range_max_m: float = Field(30.0, gt=0, description="Maximum range, m")
    range_noise_m: float = Field(0.01, ge=0, description="Range noise, m (1 sigma)")
    tilt_deg: float = Field(0.0, ge=-90, le=90, description="Scan plane pitched down by this angle, deg")
    translation_m: Vec3 = Field((0.02, 0.0, 0.16), description="Scanner centre in the body frame, m")


class GpsSim(StrictModel):
    enabled: bool | None = Field(None, description="Simulate GPS fixes (None: outdoors only)")
    rate_hz: float = Field(5.0, gt=0, le=50, description="Fix rate, Hz (1-10 typical)")
    sigma_m: float = Field(2.0, ge=0, description="Horizontal error, m (1 sigma)")
    vertical_factor: float = Field(1.5, ge=0, description="Vertical error / horizontal error")
    dropout_rate_hz: float = Field(0.02, ge=0, description="Outages per second")
    dropout_mean_s: float = Field(5.0, ge=0, description="Mean outage length, s")
    origin_lla: Vec3 = Field((42.4590, -71.2670, 60.0),
                             description="World origin: latitude deg, longitude deg, ellipsoidal altitude m")
    antenna_m: Vec3 = Field((-0.05, 0.0, 0.22), description="Antenna in the body frame, m")


class SimConfig(StrictModel):
    """What to simulate.  Times in the recording start at ``start_time_ns``."""

    scenario: Scenario = Field("room", description="room (8 x 8 x 3 m mocap room) or trail (forest, GPS)")
    pattern: Pattern = Field("circle_in", description="Motion pattern (Table 5 of the study)")
    mode: Literal["walk", "cart"] = Field("walk", description="Worn while walking, or on a cart")
    seconds: float = Field(30.0, gt=0, le=3600, description="Length, s")
    still_s: float = Field(3.0, ge=0, description="Standing still at the start, s")
    seed: int = Field(0, ge=0, description="Random seed (motion, texture, sensor errors)")
    truth_rate_hz: float = Field(200.0, gt=0, le=2000, description="Ground-truth rate, Hz")
    start_time_ns: int = Field(1_600_000_000_000_000_000, ge=0, description="Time of the first sample, ns")
    furniture: bool = Field(True, description="Room: furniture boxes along the walls")
    camera: CameraSim = Field(default_factory=CameraSim)
    imu: ImuSim = Field(default_factory=ImuSim)
    ins: InsSim = Field(default_factory=InsSim)
    mocap: MocapSim = Field(default_factory=MocapSim)
    lidar: LidarSim = Field(default_factory=LidarSim)
    gps: GpsSim = Field(default_factory=GpsSim)


def sim_config(**values: object) -> SimConfig:
    """A validated :class:`SimConfig`; a bad value is a one-line :class:`ConfigError`.

    Nested sections may be given as dicts or dotted keys: ``sim_config(**{"imu.rate_hz": 400})``.
    """
    nested: dict[str, object] = {}
    for key, val in values.items():
        if "." in key:
            sec, _, sub = key.partition(".")
            d = nested.setdefault(sec, {})
            if not isinstance(d, dict):
                raise ConfigError(f"simulate: {key}: {sec!r} is not a section")
            d[sub] = val
        else:
            cur = nested.get(key)
            if isinstance(cur, dict) and isinstance(val, dict):
                cur.update(val)
            else:
                nested[key] = val
    try:
        return SimConfig.model_validate(nested)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc)) from None


def _one_line(exc: ValidationError) -> str:
    e = exc.errors()[0]
    key = ".".join(str(p) for p in e["loc"])
    val = e.get("input")
    if e["type"] == "literal_error":
        expected = e.get("ctx", {}).get("expected", "")
        return f"simulate: {key}: unknown value {val!r}; expected {expected}"
    if e["type"] == "extra_forbidden":
        return f"simulate: {key}: unknown setting"
    return f"simulate: {key}: {e['msg'].lower()}, got {val!r}"
