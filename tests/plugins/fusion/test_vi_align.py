"""The visual-inertial alignment (fusion/vi_align.py) on an exact synthetic trajectory: IMU samples made from
an analytic motion, poses in a rotated, offset, scaled map seen from a camera with a lever arm."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.fusion.vi_align import VisualInertialWindow

G = 9.81
S_TRUE = 0.37
BA = np.array([0.03, -0.02, 0.05])
L = np.array([0.05, 0.02, -0.01])
R_IS = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix()
R_WV = Rotation.from_rotvec([0.3, 0.1, -1.0]).as_matrix()
C_OFF = np.array([0.5, -0.2, 0.1])


def _p(t: float) -> np.ndarray:
    return np.array([np.sin(t), np.cos(0.7 * t) - 1.0, 0.3 * np.sin(1.3 * t)])


def _R(t: float) -> np.ndarray:
    return np.asarray(Rotation.from_rotvec([0.1 * np.sin(t), 0.2 * np.cos(t) - 0.2, 0.5 * t]).as_matrix())


def _streams(seconds: float, noise: float, seed: int = 0) -> tuple[list[tuple[int, np.ndarray, np.ndarray]],
                                                                    list[tuple[int, np.ndarray, np.ndarray]]]:
    """200 Hz IMU (each sample the mean rate and specific force over its hold interval) and 20 Hz poses."""
    rng = np.random.default_rng(seed)
    dt, h = 0.005, 1e-4
    imu, poses = [], []
    for i, t in enumerate(np.arange(0.0, seconds, dt)):
        tm = t + dt / 2
        Ra = _R(tm)
        w = Rotation.from_matrix(Ra.T @ _R(tm + h)).as_rotvec() / h
        acc = (_p(tm + h) - 2 * _p(tm) + _p(tm - h)) / h**2
        f = Ra.T @ (acc + np.array([0.0, 0.0, G])) + BA
        t_ns = round(t * 1e9)
        imu.append((t_ns, w, f))
        if i % 10 == 0:
            R = _R(t)
            z = R_WV.T @ (S_TRUE * (_p(t) + R @ L) + C_OFF) + rng.normal(scale=noise, size=3)
            poses.append((t_ns, z, R_WV.T @ R @ R_IS))
    return imu, poses


def _T_imu_cam() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_IS, L
    return T


def test_alignment_recovers_scale_bias_and_velocity() -> None:
    imu, poses = _streams(6.0, noise=0.001)
    v0 = (_p(1e-4) - _p(-1e-4)) / 2e-4
    win = VisualInertialWindow(_R(0.0), _p(0.0), v0, np.zeros(3), _T_imu_cam(), G, 0.002, 0.001, False,
                               0.1, 0.05, 0.01)
    k = 0
    for t_ns, w, f in imu:
        while k < len(poses) and poses[k][0] <= t_ns:
            win.pose(*poses[k])
            k += 1
        win.imu(t_ns, w, f)
    a = win.align()
    assert a is not None
    t = a.t_ns * 1e-9
    assert abs(a.scale / S_TRUE - 1.0) < 3 * a.scale_std / a.scale + 1e-3, (a.scale, a.scale_std)
    assert a.scale_std / a.scale < 0.01  # 1 mm noise on a 1 m walk: well under 1 %
    assert np.linalg.norm(a.ba - BA) < 0.01, a.ba
    assert np.linalg.norm(a.v - (_p(t + 1e-4) - _p(t - 1e-4)) / 2e-4) < 0.02
    assert a.tilt_rad < 0.005
    assert np.allclose(a.R_wv, R_WV, atol=1e-3)


def test_alignment_wants_ten_poses() -> None:
    win = VisualInertialWindow(np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), np.eye(4), G, 0.002, 0.001,
                               False, 0.1, 0.05, 0.01)
    win.pose(0, np.zeros(3), np.eye(3))
    assert win.align() is None


def test_node_hands_the_alignment_to_the_filter() -> None:
    """fusion_ekf with init.visual_inertial: the filter starts moving, at an unknown velocity, with a
    wrong scale guess (1.0 +- 1.0), and takes the alignment's scale, bias and covariance."""
    imu, poses = _streams(5.0, noise=0.002)
    cfg = FusionConfig.model_validate({
        "max_visual_maps": 1, "zupt": {"enabled": False}, "imu_frame": "imu",
        "init": {"mode": "imu_orientation", "scale": 1.0, "scale_std": 1.0, "velocity_std_m_s": 1.0,
                 "visual_inertial": {"max_window_s": 3.0, "handover_scale_std_frac": 0.05}},
        "sources": {"pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z", "roll", "pitch", "yaw"],
                                 "position_std_m": 0.002, "rotation_std_rad": 0.01}},
    })
    ctx = NodeContext("fusion", lambda port, rec: None)
    ctx.tree.set_static("imu", "cam", _T_imu_cam())
    cfg = cfg.model_copy(update={"sources": {"pose_vis": cfg.sources["pose_vis"].model_copy(
        update={"sensor_frame": "cam"})}})
    node = FusionEkf("fusion", cfg, ctx)
    k = 0
    for t_ns, w, f in imu:
        while k < len(poses) and poses[k][0] <= t_ns:
            t, z, Rvc = poses[k]
            node.process("pose_vis", PoseEstimate(t, z, Rotation.from_matrix(Rvc).as_quat(), "vmap", "cam"))
            k += 1
        # the first sample carries the true attitude (the start: moving, so no static start)
        q = Rotation.from_matrix(_R(t_ns * 1e-9)).as_quat() if t_ns == 0 else None
        node.process("imu", ImuSample(t_ns, w, f, orientation_quat_xyzw=q))
    assert ctx.counters["visual_inertial_handovers"] >= 1
    assert node.engine is not None
    s = float(node.engine.flt.x["scale"][0])
    assert abs(s / S_TRUE - 1.0) < 0.01, s
    assert np.linalg.norm(node.engine.flt.x["ba"] - BA) < 0.02


@pytest.mark.parametrize(("init", "maps", "match"), [
    ({"visual_inertial": {}}, 0, "max_visual_maps must be at least 1"),
    ({"visual_inertial": {"min_window_s": 3.0, "max_window_s": 2.0}}, 1, "min_window_s 3.0 is above"),
    ({"mode": "static", "before_track": {}}, 1, "before_track needs init.mode 'gps_track'"),
])
def test_settings_that_conflict_are_refused(init: dict[str, object], maps: int, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        FusionConfig.model_validate({"max_visual_maps": maps, "init": init})
