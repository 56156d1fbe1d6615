"""Schema of the ``synthetic`` reader."""

from __future__ import annotations

from typing import Any

from pydantic import Field

from fusionkit.core.config import StrictModel


class SyntheticConfig(StrictModel):
    seconds: float = Field(30.0, gt=0, le=3600, description="Length of the walk, s")
    still_s: float = Field(3.0, ge=0, description="Standing still at the start, s")
    seed: int = Field(0, ge=0, description="Random seed (motion phases and sensor noise)")
    imu_rate_hz: float = Field(200.0, gt=0, le=2000, description="IMU rate, Hz")
    truth_rate_hz: float = Field(100.0, gt=0, le=1000, description="Ground-truth pose rate, Hz")
    gyro_noise_density: float = Field(1.7e-4, ge=0, description="Gyro white noise, rad/s/sqrt(Hz)")
    accel_noise_density: float = Field(2.0e-3, ge=0, description="Accelerometer white noise, m/s^2/sqrt(Hz)")
    gyro_bias_rad_s: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="Constant gyro bias, rad/s")
    accel_bias_m_s2: tuple[float, float, float] = Field((0.0, 0.0, 0.0),
                                                        description="Constant accelerometer bias, m/s^2")
    sim: dict[str, Any] = Field(default_factory=dict,
                                description="synthetic:room / synthetic:trail only: simulator settings "
                                            "(fusionkit.sim.SimConfig keys, dotted for sections, e.g. "
                                            "{pattern: square_cw, imu.rate_hz: 400}); seconds, still_s and "
                                            "seed above apply too. The imu_*/gyro_*/accel_* keys above are "
                                            "for synthetic:walk only")
