"""Planar dead reckoning from body-frame twists (unicycle model, midpoint integration).

    yaw_k+1 = yaw_k + w_z dt
    p_k+1   = p_k + R(yaw_k + w_z dt / 2) [v_x, v_y] dt

The position variance grows with the configured velocity noise; the yaw variance with the rate noise.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, Record, TwistEstimate


class WheelOdometryConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    speed_noise_m_s: float = Field(0.05, ge=0, description="1-sigma noise of the forward speed, m/s")
    yaw_rate_noise_rad_s: float = Field(0.02, ge=0, description="1-sigma noise of the yaw rate, rad/s")
    max_dt_s: float = Field(0.5, gt=0, description="Longer gaps between twists are not integrated, s")
    height_m: float = Field(0.0, description="Constant z of the reported pose, m")
    world_frame: str = Field("odom", description="Frame the poses are expressed in")
    body_frame: str = Field("base_link", description="Frame whose pose is reported")


class WheelOdometry:
    """``twist`` in, ``pose`` out: the planar pose integrated from body-frame velocities."""

    plugin_name: ClassVar[str] = "wheel_odometry"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[WheelOdometryConfig]] = WheelOdometryConfig
    inputs: ClassVar[dict[str, str]] = {"twist": "twist"}
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: WheelOdometryConfig, ctx: NodeContext) -> None:
        self.c = config
        self.ctx = ctx
        self.x = self.y = self.yaw = 0.0
        self.var_xy = 0.0
        self.var_yaw = 0.0
        self._t: int | None = None

    def process(self, port: str, record: Record) -> None:
        if not isinstance(record, TwistEstimate):
            self.ctx.count("ignored_records")
            return
        v = np.asarray(record.linear_m_s, dtype=float)
        w = float(np.asarray(record.angular_rad_s, dtype=float)[2])
        if not (np.all(np.isfinite(v)) and math.isfinite(w)):
            self.ctx.count("non_finite_twists")
            return
        if self._t is not None:
            dt = (record.t_ns - self._t) / 1e9
            if dt <= 0:
                self.ctx.count("non_increasing_time")
                return
            if dt > self.c.max_dt_s:
                self.ctx.count("gaps")
            else:
                mid = self.yaw + 0.5 * w * dt
                self.x += (math.cos(mid) * v[0] - math.sin(mid) * v[1]) * dt
                self.y += (math.sin(mid) * v[0] + math.cos(mid) * v[1]) * dt
                self.yaw += w * dt
                self.var_xy += (self.c.speed_noise_m_s * dt) ** 2
                self.var_yaw += (self.c.yaw_rate_noise_rad_s * dt) ** 2
        self._t = record.t_ns
        q = np.array([0.0, 0.0, math.sin(self.yaw / 2), math.cos(self.yaw / 2)])
        cov = np.diag([self.var_xy, self.var_xy, 1e-6, 1e-6, 1e-6, self.var_yaw])
        self.ctx.emit("pose", PoseEstimate(record.t_ns, np.array([self.x, self.y, self.c.height_m]), q,
                                           self.c.world_frame, self.c.body_frame, cov))

    def close(self) -> None:
        pass
