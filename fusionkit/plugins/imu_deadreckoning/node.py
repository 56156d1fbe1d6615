"""The ``imu_deadreckoning`` node: IMU samples in, poses out."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record, ResetCommand, VelocitySync
from fusionkit.plugins.imu_deadreckoning.config import DeadReckoningConfig
from fusionkit.plugins.imu_deadreckoning.model import StillnessDetector, StrapdownState, tilt_from_gravity


class ImuDeadReckoning:
    """Calibrates biases while still at the start, then integrates; zero-velocity updates when still."""

    plugin_name: ClassVar[str] = "imu_deadreckoning"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[DeadReckoningConfig]] = DeadReckoningConfig
    inputs: ClassVar[dict[str, str]] = {"imu": "imu", "control": "control"}
    optional_inputs: ClassVar[tuple[str, ...]] = ("control",)
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: DeadReckoningConfig, ctx: NodeContext) -> None:
        self.name = name
        self.c = config
        self.ctx = ctx
        self._calib: list[tuple[np.ndarray, np.ndarray]] = []
        self._state: StrapdownState | None = None
        self._bg = np.zeros(3)
        self._ba = np.zeros(3)
        self._t_prev: int | None = None
        self._n = 0
        self._still = StillnessDetector(config.still_window, config.still_accel_std_m_s2, config.still_gyro_rad_s)

    def process(self, port: str, record: Record) -> None:
        if port == "control":
            self._control(record)
            return
        assert isinstance(record, ImuSample)
        w, f = record.gyro_rad_s, record.accel_m_s2
        if self._state is None:
            self._calib.append((w, f))
            if len(self._calib) >= self.c.init_static_samples:
                self._initialize()
            self._t_prev = record.t_ns
            return
        dt = (record.t_ns - (self._t_prev or record.t_ns)) / 1e9
        self._t_prev = record.t_ns
        if dt <= 0:
            self.ctx.count("repeated_samples")
            return
        wc, fc = w - self._bg, f - self._ba
        rate = 1.0 / dt
        s = self._state
        s.step(wc, fc, dt, self.c.accel_noise_density**2 * rate, self.c.gyro_noise_density**2 * rate)
        if self.c.zupt and self._still.update(wc, fc):
            s.v[:] = 0.0
            s.var_v = min(s.var_v, 1e-6)
            self.ctx.count("zupt_samples")
        self._n += 1
        if self._n % self.c.output_decimation == 0:
            self._emit(record.t_ns)

    def _initialize(self) -> None:
        w = np.mean([c[0] for c in self._calib], axis=0)
        f = np.mean([c[1] for c in self._calib], axis=0)
        R0 = tilt_from_gravity(f)
        self._bg = w
        self._ba = f - R0.T @ np.array([0.0, 0.0, self.c.gravity_m_s2])
        self._state = StrapdownState(R0, self.c.gravity_m_s2)
        self._calib.clear()

    def _control(self, record: Record) -> None:
        if self._state is None:
            return
        if isinstance(record, ResetCommand):
            self._state.p[:] = 0.0
            self._state.v[:] = 0.0
            self.ctx.count("resets")
        elif isinstance(record, VelocitySync):
            self._state.v[:] = record.velocity_m_s
            self.ctx.count("velocity_syncs")

    def _emit(self, t_ns: int) -> None:
        s = self._state
        assert s is not None
        cov = np.diag([s.var_p] * 3 + [s.var_th] * 3)
        q = Rotation.from_matrix(s.R).as_quat()
        self.ctx.emit("pose", PoseEstimate(t_ns, s.p.copy(), q, self.c.world_frame, self.c.body_frame, cov))

    def close(self) -> None:
        pass
