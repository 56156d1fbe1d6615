"""Schema of ``imu_deadreckoning``."""

from __future__ import annotations

from pydantic import Field

from fusionkit.core.config import FrameId, StrictModel


class DeadReckoningConfig(StrictModel):
    init_static_samples: int = Field(100, ge=1, description="Samples averaged at the start, standing still, "
                                                             "to calibrate the DC biases and the initial tilt")
    gravity_m_s2: float = Field(9.81, gt=0, description="Local gravity magnitude, m/s^2")
    attitude_gain: float = Field(0.02, ge=0, le=1, description="Complementary-filter weight of the accelerometer's "
                                                               "gravity direction while still, per sample (0: gyro only)")
    zupt: bool = Field(True, description="Zero-velocity updates while the stationarity detector says still")
    still_window: int = Field(40, ge=2, description="Samples in the stationarity detector's window")
    still_accel_std_m_s2: float = Field(0.08, gt=0, description="Still if the window's accel-norm std is below, m/s^2")
    still_gyro_rad_s: float = Field(0.05, gt=0, description="Still if the window's mean gyro norm is below, rad/s")
    gyro_noise_density: float = Field(1.7e-4, ge=0, description="Gyro white noise, rad/s/sqrt(Hz)")
    accel_noise_density: float = Field(2.0e-3, ge=0, description="Accelerometer white noise, m/s^2/sqrt(Hz)")
    output_decimation: int = Field(10, ge=1, description="Emit a pose every this many IMU samples")
    world_frame: FrameId = Field("world", description="Frame the poses are expressed in")
    body_frame: FrameId = Field("base_link", description="Frame whose pose is reported")
