"""The ``truth_scaled_pose`` source: truth poses scaled and noised, a stand-in for a monocular tracker.

For experiments only (the pipeline must set ``allow_truth`` on the truth stream): the 2016 study fed
its filter motion-capture poses to test the scale estimation without a real tracker.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.plugins.fusion.config import TruthScaledPoseConfig


class TruthScaledPose:
    """``p_out = scale * p_truth + n_p``, ``R_out = R_truth Exp(n_θ)``, in frame ``map_frame``."""

    plugin_name: ClassVar[str] = "truth_scaled_pose"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[TruthScaledPoseConfig]] = TruthScaledPoseConfig
    inputs: ClassVar[dict[str, str]] = {"truth": "pose"}
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: TruthScaledPoseConfig, ctx: NodeContext) -> None:
        self.c = config
        self.ctx = ctx
        self._rng = np.random.default_rng(config.seed)
        self._n = 0

    def process(self, port: str, record: Record) -> None:
        if not isinstance(record, PoseEstimate):
            self.ctx.count("not_a_pose")
            return
        self._n += 1
        if (self._n - 1) % self.c.every:
            return
        c = self.c
        p = c.scale * np.asarray(record.p_m, dtype=float) + self._rng.normal(scale=c.position_noise, size=3) \
            if c.position_noise > 0 else c.scale * np.asarray(record.p_m, dtype=float)
        R = Rotation.from_quat(record.quat_xyzw)
        if c.rotation_noise_rad > 0:
            R = R * Rotation.from_rotvec(self._rng.normal(scale=c.rotation_noise_rad, size=3))
        cov = np.diag([c.position_noise**2] * 3 + [c.rotation_noise_rad**2] * 3)
        self.ctx.emit("pose", PoseEstimate(record.t_ns, p, R.as_quat(), c.map_frame, record.child_frame_id, cov))

    def close(self) -> None:
        pass
