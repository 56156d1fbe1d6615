"""Schema of ``gps``."""

from __future__ import annotations

from pydantic import Field, model_validator

from fusionkit.core.config import FrameId, StrictModel


class GpsConfig(StrictModel):
    datum_latitude_deg: float | None = Field(None, ge=-90, le=90, description="Datum of the local ENU frame, "
                                                                             "WGS-84 latitude, degrees; "
                                                                             "unset: the first good fix")
    datum_longitude_deg: float | None = Field(None, ge=-180, le=180, description="Datum longitude, degrees")
    datum_altitude_m: float | None = Field(None, description="Datum ellipsoidal altitude, m")
    min_status: int = Field(0, ge=-1, le=2, description="Fixes with a lower status are ignored (ROS NavSatStatus: "
                                                        "-1 no fix, 0 fix, 1 SBAS, 2 GBAS)")
    default_sigma_horizontal_m: float = Field(5.0, gt=0, description="Standard deviation east/north for fixes "
                                                                     "that carry no covariance, m")
    default_sigma_vertical_m: float = Field(10.0, gt=0, description="Standard deviation up for such fixes, m")
    gate_probability: float = Field(0.999, gt=0, lt=1, description="Mahalanobis gate: a fix farther than this "
                                                                   "chi-square (3 dof) quantile from the track "
                                                                   "is an outlier (dimensionless)")
    accel_sigma_m_s2: float = Field(3.0, gt=0, description="The gate's constant-velocity model: white "
                                                           "acceleration standard deviation, m/s^2")
    max_consecutive_rejections: int = Field(5, ge=1, description="After this many outliers in a row the track "
                                                                 "restarts at the next fix (the receiver "
                                                                 "really moved, or the track was wrong)")
    fix_timeout_s: float = Field(10.0, gt=0, description="Without a good fix for this long the fix is lost "
                                                         "(counted) and the track restarts at the next one, s")
    align_min_travel_m: float = Field(20.0, gt=0, description="With odometry on the 'odom' port: estimate "
                                                              "T_enu_odom once both tracks span this, m")
    enu_frame: FrameId = Field("enu", description="Frame of the output positions (x east, y north, z up)")
    antenna_frame: str = Field("gps", description="Child frame id of the output positions (the antenna)")

    @model_validator(mode="after")
    def _datum(self) -> GpsConfig:
        given = [self.datum_latitude_deg, self.datum_longitude_deg, self.datum_altitude_m]
        if any(v is not None for v in given) and not all(v is not None for v in given):
            raise ValueError("give all of datum_latitude_deg, datum_longitude_deg and datum_altitude_m, or none "
                             "(then the first good fix is the datum)")
        return self
