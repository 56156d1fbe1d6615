"""fusion_ekf for aided ground vehicles: the IMU's own orientation as a measurement, the start at an AHRS
attitude, an output frame that is not the IMU, lever-arm compensated wheel velocities, and the
gps_track heading of an IMU that is not mounted x forward."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.filters.inertial import exp_so3_fast
from fusionkit.core.frames import TransformTree
from fusionkit.core.node import NodeContext
from fusionkit.core.types import GpsFix, ImuSample, PoseEstimate, Record, TwistEstimate
from fusionkit.errors import ConfigError
from fusionkit.plugins.fusion.aiding import OutputFrame, heading_yaw, velocity_at_imu
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf

G = np.array([0.0, 0.0, 9.81])
# the Husky bag's mount: imu_link rolled +90 deg then yawed -90 deg in base_link, 0.6 m away
T_BASE_IMU = np.eye(4)
T_BASE_IMU[:3, :3] = Rotation.from_euler("ZYX", [-np.pi / 2, 0.0, np.pi / 2]).as_matrix()
T_BASE_IMU[:3, 3] = [0.0, -0.3, 0.52]
T_IMU_BASE: np.ndarray = np.asarray(np.linalg.inv(T_BASE_IMU), dtype=np.float64)


def _node(tree: TransformTree | None = None, **kw: object) -> tuple[FusionEkf, list[tuple[str, Record]], NodeContext]:
    out: list[tuple[str, Record]] = []
    ctx = NodeContext("fusion", lambda port, rec: out.append((port, rec)), tree=tree)
    cfg = FusionConfig.model_validate({"zupt": {"enabled": False}, "max_visual_maps": 0, **kw})
    return FusionEkf("fusion", cfg, ctx), out, ctx


def _husky_tree() -> TransformTree:
    tree = TransformTree()
    tree.set_static("base_link", "imu_link", T_BASE_IMU)
    return tree


def test_velocity_at_imu_is_rigid_body_kinematics() -> None:
    """A body turning about base_link's origin: the IMU 0.6 m away moves, base_link does not."""
    T_imu_base = T_IMU_BASE
    w_base = np.array([0.0, 0.0, 0.5])  # rad/s, turning on the spot
    w_imu = T_imu_base[:3, :3] @ w_base
    v_imu = velocity_at_imu(T_imu_base, np.zeros(3), w_imu)
    # numerically: the IMU's world position over a small turn, R(t) = exp(w t) with base fixed at 0
    dt = 1e-6
    p = [exp_so3_fast(w_base * t) @ T_BASE_IMU[:3, 3] for t in (-dt, dt)]
    v_num_base = (p[1] - p[0]) / (2 * dt)  # in base_link (= world at t=0)
    np.testing.assert_allclose(T_imu_base[:3, :3] @ v_num_base, v_imu, atol=1e-8)
    assert np.linalg.norm(v_imu) == pytest.approx(0.5 * np.hypot(0.3, 0.0), rel=1e-9)


def test_output_frame_pose_and_covariance_by_central_differences() -> None:
    rng = np.random.default_rng(3)
    out = OutputFrame(T_IMU_BASE)
    p, R = rng.normal(size=3), exp_so3_fast(rng.normal(size=3))
    p_o, R_o = out.pose(p, R)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    np.testing.assert_allclose(np.c_[R_o, p_o], (T @ np.linalg.inv(T_BASE_IMU))[:3], atol=1e-12)
    J = np.zeros((6, 6))
    eps = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        (pa, Ra), (pb, Rb) = (out.pose(p + s * d[:3], R @ exp_so3_fast(s * d[3:])) for s in (1, -1))
        J[:3, i] = (pa - pb) / (2 * eps)
        J[3:, i] = Rotation.from_matrix(R_o.T @ Ra).as_rotvec() / eps / 2 - Rotation.from_matrix(
            R_o.T @ Rb).as_rotvec() / eps / 2
    A = rng.normal(size=(6, 6))
    cov = A @ A.T
    np.testing.assert_allclose(out.covariance(R, cov), J @ cov @ J.T, rtol=1e-6, atol=1e-8)


def test_heading_yaw_points_the_body_direction() -> None:
    R_tilt = Rotation.from_euler("ZYX", [0.0, 0.05, np.pi / 2]).as_matrix()  # IMU on its side
    u = np.array([0.0, 0.0, -1.0])  # forward is -z of this IMU
    R = heading_yaw(R_tilt, u, 2.0)
    w = R @ u
    assert np.arctan2(w[1], w[0]) == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_allclose(R[2], R_tilt[2], atol=1e-12)  # the tilt is kept


def _imu(t_ns: int, R_world_imu: np.ndarray, gyro: np.ndarray, orient: bool = True) -> ImuSample:
    q = Rotation.from_matrix(R_world_imu).as_quat() if orient else None
    return ImuSample(t_ns, gyro, R_world_imu.T @ G, "imu_link", q)


def test_imu_orientation_start_and_measurement_hold_a_biased_gyro() -> None:
    """Standing still with an AHRS attitude of yaw 1 rad and a gyro biased by 0.02 rad/s in yaw: the
    orientation measurement keeps the yaw and finds the bias; without it the yaw drifts by the bias."""
    R_wb = Rotation.from_euler("ZYX", [1.0, 0.0, 0.0]).as_matrix()
    R_wi = R_wb @ T_BASE_IMU[:3, :3]
    gyro = T_BASE_IMU[:3, :3].T @ np.array([0.0, 0.0, 0.02])  # a yaw-rate bias, in the IMU frame
    yaws = {}
    for fused in (True, False):
        params: dict = {"imu_frame": "imu_link", "output_frame": "base_link",
                        "init": {"mode": "imu_orientation", "gyro_bias_std_rad_s": 0.05}}
        if fused:
            params["imu_orientation"] = {"measures": ["roll", "pitch", "yaw"], "rotation_std_rad": 0.01}
        node, out, ctx = _node(_husky_tree(), **params)
        for k in range(1000):  # 10 s at 100 Hz
            node.process("imu", _imu(k * 10_000_000, R_wi, gyro))
        node.close()
        first = next(r for p, r in out if p == "map")
        last = [r for p, r in out if p == "map"][-1]
        assert isinstance(first, PoseEstimate) and isinstance(last, PoseEstimate)
        assert np.linalg.norm(first.p_m) < 1e-3  # base_link starts at the origin, not the IMU
        yaws[fused] = Rotation.from_quat(last.quat_xyzw).as_euler("ZYX")[0]
        if fused:
            assert ctx.counters["imu_orientation_accepted"] >= 990
            assert node.engine is not None
            np.testing.assert_allclose(node.engine.flt.x["bg"], gyro, atol=2e-3)
    assert yaws[True] == pytest.approx(1.0, abs=0.01)
    assert yaws[False] == pytest.approx(1.0 + 0.2, abs=0.01)  # 10 s x 0.02 rad/s


def test_wheel_velocity_of_base_link_turning_on_the_spot_keeps_it_in_place() -> None:
    """Turning on the spot at 0.5 rad/s: base_link's wheel velocity is zero while the IMU 0.3 m off
    its axis moves; with lever-arm compensation base_link stays at the origin."""
    w_b = np.array([0.0, 0.0, 0.5])
    params = {"imu_frame": "imu_link", "output_frame": "base_link", "accel_noise_density": 0.05,
              "init": {"mode": "imu_orientation", "velocity_std_m_s": 0.2},
              "imu_orientation": {"rotation_std_rad": 0.01},
              "sources": {"twist_wheels": {"model": "velocity", "measures": ["vx", "vy", "vz"],
                                           "velocity_frame": "body", "sensor_frame": "base_link",
                                           "velocity_std_m_s": 0.02, "gate_probability": 1}}}
    node, out, _ = _node(_husky_tree(), **params)
    R_ib = T_BASE_IMU[:3, :3]
    gyro = R_ib.T @ w_b
    l = T_BASE_IMU[:3, 3]
    for k in range(1000):  # 10 s, 100 Hz IMU, 20 Hz wheels
        t = k * 0.01
        R_wb = exp_so3_fast(w_b * t)
        a_w = R_wb @ np.cross(w_b, np.cross(w_b, l))  # centripetal acceleration of the IMU, world
        R_wi = R_wb @ R_ib
        node.process("imu", ImuSample(k * 10_000_000, gyro, R_wi.T @ (a_w + G), "imu_link",
                                      Rotation.from_matrix(R_wi).as_quat()))
        if k % 5 == 0:
            node.process("twist_wheels", TwistEstimate(k * 10_000_000, np.zeros(3), w_b))
    node.close()
    ps = np.array([r.p_m for p, r in out if p == "map" and isinstance(r, PoseEstimate)])
    assert np.max(np.linalg.norm(ps, axis=1)) < 0.03, np.max(np.linalg.norm(ps, axis=1))


@pytest.mark.parametrize("wheels", [True, False])
def test_gps_track_heading_uses_the_body_velocity_direction(wheels: bool) -> None:
    """An IMU on its side (the Husky mount: forward, base_link x, is the IMU's -z) driving north:
    the start's yaw puts the body's direction of travel (the wheels' velocity, or without wheels the
    output frame's x axis) on the track, not the IMU's x axis."""
    R_ib = T_BASE_IMU[:3, :3]
    R_wb = Rotation.from_euler("ZYX", [np.pi / 2, 0.0, 0.0]).as_matrix()  # heading north
    R_wi = R_wb @ R_ib
    params = {"imu_frame": "imu_link", "output_frame": "base_link",
              "init": {"mode": "gps_track", "gps_source": "gps_a", "min_track_m": 2.0},
              "sources": {"gps_a": {"model": "gps", "measures": ["x", "y", "z"], "position_std_m": 0.5},
                          "twist_wheels": {"model": "velocity", "measures": ["vx", "vy", "vz"],
                                           "sensor_frame": "base_link"}}}
    node, _, ctx = _node(_husky_tree(), **params)
    lat0, lon0 = 42.0, -71.0
    for k in range(300):  # 1 m/s north for 3 s
        t = k * 10_000_000
        node.process("imu", ImuSample(t, np.zeros(3), R_wi.T @ G, "imu_link"))
        if k % 10 == 0:
            if wheels:
                node.process("twist_wheels", TwistEstimate(t, np.array([1.0, 0.0, 0.0]), np.zeros(3)))
            node.process("gps_a", GpsFix(t, lat0 + (k * 0.01) / 111_000.0, lon0, 10.0))
    assert node.engine is not None
    R0 = node.engine.flt.x["R"]
    fwd = R0 @ R_ib.T @ np.array([1.0, 0.0, 0.0])  # base_link x in the world
    assert np.degrees(np.arctan2(fwd[1], fwd[0])) == pytest.approx(90.0, abs=2.0)
    assert (ctx.counters.get("measurements_before_start", 0) > 0) == wheels  # wheels before the start


def test_output_frame_must_be_in_the_tree() -> None:
    with pytest.raises(ConfigError, match=r"output_frame"):
        _node(TransformTree(), imu_frame="imu_link", output_frame="base_link")


def test_tilt_measurement_jacobian_and_blind_to_yaw() -> None:
    from fusionkit.core.filters.base import numeric_measurement_jacobian
    from fusionkit.core.state import State, imu_state_layout
    from fusionkit.plugins.fusion.aiding import TiltMeasurement

    lay = imu_state_layout(0)
    x = State(lay, {"R": exp_so3_fast(np.array([0.3, -1.2, 2.0]))})
    m = TiltMeasurement(lay)
    np.testing.assert_allclose(m.jacobian(x), numeric_measurement_jacobian(m, x), atol=1e-8)
    Rz = exp_so3_fast(np.array([0.0, 0.0, 0.7]))
    np.testing.assert_allclose(m.residual(Rz @ x["R"], m.predict(x)), 0.0, atol=1e-12)  # a yaw-only change
    Rx = exp_so3_fast(np.array([0.05, 0.0, 0.0]))  # a 0.05 rad roll about the world x axis
    np.testing.assert_allclose(m.residual(Rx @ x["R"], m.predict(x)), [0.05, 0.0], atol=1e-12)
