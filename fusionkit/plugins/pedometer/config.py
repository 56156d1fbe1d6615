"""Schemas of ``pedometer`` and ``steps_csv``."""

from __future__ import annotations

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel


class PedometerConfig(StrictModel):
    rate_hz: float = Field(100.0, gt=0, description="The accelerometer magnitude is resampled to this uniform "
                                                    "rate before filtering, Hz")
    band_low_hz: float = Field(0.5, gt=0, description="Band-pass lower edge (removes gravity and drift), Hz")
    band_high_hz: float = Field(3.0, gt=0, description="Band-pass upper edge (walking rhythm kept below), Hz")
    filter_order: int = Field(2, ge=1, le=8, description="Butterworth band-pass order")
    threshold_factor: float = Field(0.6, gt=0, description="A peak counts when above this times the filtered "
                                                           "signal's running RMS (dimensionless)")
    min_peak_m_s2: float = Field(0.3, ge=0, description="A peak counts only above this absolute level, m/s^2")
    rms_time_constant_s: float = Field(2.0, gt=0, description="Time constant of the running RMS, s")
    min_step_interval_s: float = Field(0.3, gt=0, description="Of two peaks closer than this only the higher is "
                                                              "a step; also the delay before a step is emitted, s")
    weinberg_k: float = Field(0.42, gt=0, description="Weinberg stride constant K in L = K (a_max - a_min)^(1/4), "
                                                      "m / (m/s^2)^(1/4); calibrate from a walked distance")
    stride_sigma_fraction: float = Field(0.1, gt=0, description="Stride standard deviation as a fraction of the "
                                                                "stride (along-track), dimensionless")
    heading_offset_rad: float = Field(0.0, description="Added to the attitude's yaw to get the walking direction "
                                                       "(device mounted askew), rad")
    heading_sigma_rad: float = Field(0.1, gt=0, description="Heading standard deviation when a pose gives the "
                                                            "heading, rad (without a pose the heading is unknown "
                                                            "and the cross-track deviation equals the stride)")
    max_gap_s: float = Field(0.5, gt=0, description="A longer pause between samples restarts the filter "
                                                    "(counted as gaps), s")
    batch_samples: int = Field(64, ge=1, description="Samples filtered together (vectorised); the latency in "
                                                     "samples")
    world_frame: FrameId = Field("world", description="Frame of the step displacements (z up, yaw about z)")

    @model_validator(mode="after")
    def _band(self) -> PedometerConfig:
        if not self.band_low_hz < self.band_high_hz < 0.5 * self.rate_hz:
            raise ValueError(f"need band_low_hz < band_high_hz < rate_hz / 2, got {self.band_low_hz}, "
                             f"{self.band_high_hz}, {self.rate_hz}")
        return self


class StepsCsvConfig(StrictModel):
    path: str = Field("steps.csv", min_length=1, description="CSV file written, one row per step (t_ns, count, "
                                                             "stride_m); a relative path is inside the run's "
                                                             "output directory")
