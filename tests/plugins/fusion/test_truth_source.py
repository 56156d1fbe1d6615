"""truth_scaled_pose: positions scaled, noise as configured, decimation, frame."""

from __future__ import annotations

import numpy as np

from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.plugins.fusion.config import TruthScaledPoseConfig
from fusionkit.plugins.fusion.truth_source import TruthScaledPose
from fusionkit.testing import check_node_contract


def test_contract() -> None:
    check_node_contract(TruthScaledPose)


def test_scaled_noised_decimated() -> None:
    out: list[tuple[str, Record]] = []
    node = TruthScaledPose("t", TruthScaledPoseConfig(scale=0.5, position_noise=0.01, rotation_noise_rad=0.0,
                                                      every=2), NodeContext("t", lambda p, r: out.append((p, r))))
    for k in range(2000):
        node.process("truth", PoseEstimate(k, np.array([2.0, -4.0, 6.0]), np.array([0, 0, 0, 1.0])))
    poses = [r for _, r in out if isinstance(r, PoseEstimate)]
    assert len(poses) == 1000 and all(p.frame_id == "vmap_truth" for p in poses)
    P = np.array([p.p_m for p in poses])
    np.testing.assert_allclose(P.mean(axis=0), [1.0, -2.0, 3.0], atol=2e-3)
    np.testing.assert_allclose(P.std(axis=0), 0.01, rtol=0.1)
    np.testing.assert_allclose(poses[0].quat_xyzw, [0, 0, 0, 1.0])
