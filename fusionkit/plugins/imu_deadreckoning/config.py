"""Schema of ``imu_deadreckoning``."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fusionkit.core.config import FrameId, StrictModel


class DeadReckoningConfig(StrictModel):
    attitude_source: Literal["filter", "ins"] = Field(
        "filter", description="Where R_world_imu comes from: 'filter' (gyro integration corrected by the "
                              "accelerometer's gravity direction) or 'ins' (each sample's orientation_quat_xyzw, "
                              "the recording's own INS attitude; samples without one hold the last)")
    ins_attitude_sigma_rad: float = Field(0.01, gt=0, description="With attitude_source 'ins': the INS "
                                                                  "attitude's standard deviation, rad (its "
                                                                  "covariance in the poses)")
    init_static_samples: int = Field(100, ge=1, description="Samples averaged at the start, standing still, "
                                                             "to calibrate the DC biases and the initial tilt")
    init_timeout_s: float = Field(5.0, gt=0, description="If no still window of init_static_samples is found "
                                                         "within this time, s, calibrate on the last window "
                                                         "anyway (warned, counted as init_not_static)")
    gravity_m_s2: float = Field(9.81, gt=0, description="Local gravity magnitude, m/s^2")
    tilt_time_constant_s: float | None = Field(
        None, gt=0, description="Complementary filter: time constant of the roll/pitch correction towards the "
                                "accelerometer's gravity direction while moving, s; None: gyro only while "
                                "moving (right for a walker's short horizons: turns bias the accelerometer; "
                                "a MAV's accelerations average out, 10 s suits EuRoC)")
    still_tilt_time_constant_s: float = Field(0.5, gt=0, description="The same time constant while still, s")
    tilt_accel_gate_m_s2: float = Field(1.0, gt=0, description="Skip the tilt correction of a batch whose mean "
                                                               "specific-force norm differs from gravity by more, "
                                                               "m/s^2")
    zupt: bool = Field(True, description="Zero-velocity updates while the stationarity detector says still")
    still_window: int = Field(60, ge=2, description="Samples in the stationarity detector's window; also "
                                                             "its look-ahead (latency)")
    still_accel_std_m_s2: float = Field(0.05, gt=0, description="Still if the window's world-frame acceleration "
                                                                "std (RMS over the axes) is below, "
                                                                "m/s^2 (keep it above the white noise, "
                                                                "density * sqrt(rate): 0.03 for an ADIS16448 "
                                                                "at 200 Hz)")
    still_gyro_rad_s: float = Field(1.5, gt=0, description="Still (zero velocity) if the window's mean "
                                                           "bias-corrected gyro norm is also below, rad/s: a "
                                                           "head turning in place does not move")
    rebias_gyro_rad_s: float = Field(0.05, gt=0, description="Biases are re-estimated (and the start is "
                                                             "calibrated) only on still windows whose mean "
                                                             "rate is below this, rad/s")
    zupt_sigma_m_s: float = Field(0.01, gt=0, description="Standard deviation of a zero-velocity update, m/s")
    rebias_while_still: bool = Field(True, description="Re-estimate the gyro bias and the accelerometer bias "
                                                       "along gravity whenever still")
    rebias_margin: int = Field(100, ge=0, description="Samples a still window must stay still after a sample "
                                                      "for that sample to re-estimate the biases (the gentle "
                                                      "start of a motion is left out)")
    bias_time_constant_s: float = Field(3.0, gt=0, description="Time constant of that re-estimation, s of "
                                                               "stillness")
    gyro_noise_density: float = Field(1.7e-4, ge=0, description="Gyro white noise, rad/s/sqrt(Hz)")
    accel_noise_density: float = Field(2.0e-3, ge=0, description="Accelerometer white noise, m/s^2/sqrt(Hz)")
    gyro_random_walk: float = Field(1.9393e-5, ge=0, description="Gyro bias random walk, rad/s^2/sqrt(Hz)")
    accel_random_walk: float = Field(3.0e-3, ge=0, description="Accelerometer bias random walk, m/s^3/sqrt(Hz)")
    accel_bias_sigma_m_s2: float = Field(0.0, ge=0, description="Turn-on accelerometer bias uncertainty left after "
                                                                "calibration (its horizontal part looks like "
                                                                "tilt), m/s^2, 1 sigma per axis; covariance only")
    gyro_range_rad_s: float = Field(34.9, gt=0, description="Gyro full-scale range per axis, rad/s "
                                                            "(34.9 = 2000 deg/s); readings at it are saturated")
    accel_range_m_s2: float = Field(156.9, gt=0, description="Accelerometer full-scale range per axis, m/s^2 "
                                                             "(156.9 = 16 g)")
    saturation_fraction: float = Field(0.995, gt=0, le=1, description="A reading counts as saturated at or "
                                                                      "above this fraction of its range")
    max_gap_s: float = Field(0.1, gt=0, description="A larger time step between samples is counted as a gap "
                                                    "(and warned about); it is integrated across, s")
    batch_samples: int = Field(50, ge=1, description="Samples integrated together (vectorised); poses of a "
                                                     "batch are emitted when it is full, so this is the "
                                                     "latency in samples")
    history_s: float = Field(5.0, ge=0, description="How far back a reset or velocity sync may be stamped, s")
    output_decimation: int = Field(10, ge=1, description="Emit a pose every this many IMU samples")
    world_frame: FrameId = Field("world", description="Frame the poses are expressed in (z up)")
    body_frame: FrameId = Field("base_link", description="Frame whose pose is reported (the IMU frame)")
