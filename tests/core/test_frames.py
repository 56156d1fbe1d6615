"""The transform convention, SE3/SO3/Sim3 invariants, the tree, and the study's two conversions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import (
    R_BODY_OPTICAL,
    R_ZUP_YUP,
    Sim3,
    TransformTree,
    body_pose_from_camera_extrinsic,
    exp_so3,
    inv_se3,
    log_so3,
    pq_from_se3,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    se3,
    se3_from_pq,
    zup_from_yup_pose,
)
from fusionkit.errors import GraphError

rng = np.random.default_rng(42)


def random_T() -> np.ndarray:
    return se3(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.normal(0, 2, 3))


def test_inverse_is_inverse() -> None:
    for _ in range(20):
        T = random_T()
        np.testing.assert_allclose(T @ inv_se3(T), np.eye(4), atol=1e-12)


def test_exp_log_roundtrip() -> None:
    for _ in range(50):
        w = rng.normal(0, 1, 3)
        w *= min(1.0, 3.0 / np.linalg.norm(w))
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-10)
        R = exp_so3(w)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(exp_so3([1e-10, 0, 0]), np.eye(3), atol=1e-9)


def test_quaternion_orders() -> None:
    q_xyzw = Rotation.random(random_state=1).as_quat()
    q_wxyz = quat_xyzw_to_wxyz(q_xyzw)
    assert q_wxyz[0] == q_xyzw[3]
    np.testing.assert_array_equal(quat_wxyz_to_xyzw(q_wxyz), q_xyzw)
    p, q = pq_from_se3(se3_from_pq([1, 2, 3], q_xyzw))
    np.testing.assert_array_equal(p, [1, 2, 3])
    assert q[3] >= 0
    np.testing.assert_allclose(np.abs(q @ q_xyzw), 1.0, atol=1e-12)


def test_T_a_b_maps_points_from_b_into_a() -> None:
    # frame b sits 1 m along x of a, rotated 90 deg about z: b's x axis is a's y axis
    T_a_b = se3(exp_so3([0, 0, np.pi / 2]), [1.0, 0, 0])
    p_b = np.array([1.0, 0, 0, 1])
    np.testing.assert_allclose(T_a_b @ p_b, [1.0, 1.0, 0, 1], atol=1e-12)


def test_optical_frame_axes() -> None:
    # the optical z (forward) is the body's x (forward); optical x (right) is body -y; optical y (down) is -z
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [0, 1, 0], [0, 0, -1])
    assert np.linalg.det(R_BODY_OPTICAL) == pytest.approx(1.0)


def test_mocap_y_up_world_becomes_z_up() -> None:
    # a body 2 m above the floor in a y-up mocap world, and a person walking 1 m along mocap x
    T_y = se3(np.eye(3), [1.0, 2.0, 0.0])
    T_z = zup_from_yup_pose(T_y)
    np.testing.assert_allclose(T_z[:3, 3], [1.0, 0.0, 2.0])
    # gravity: down in y-up is -y; in z-up it must be -z
    np.testing.assert_allclose(R_ZUP_YUP @ [0, -1, 0], [0, 0, -1])
    # mocap heights from y-up become z in the fused world, rotations stay proper
    T_y2 = se3(exp_so3([0, 0.3, 0]), [0.5, 1.6, -0.4])  # yaw about the y-up axis
    T_z2 = zup_from_yup_pose(T_y2)
    assert T_z2[2, 3] == pytest.approx(1.6)
    assert np.linalg.det(T_z2[:3, :3]) == pytest.approx(1.0)
    # a rigid body defined y-up too: re-axing it, a turn about mocap's up axis (y) is a yaw about z
    T_z3 = zup_from_yup_pose(T_y2, R_body_fix=R_ZUP_YUP.T)
    np.testing.assert_allclose(log_so3(T_z3[:3, :3]), [0, 0, 0.3], atol=1e-12)
    np.testing.assert_allclose(T_z3[:3, 3], T_z2[:3, 3])


def test_camera_extrinsic_becomes_body_pose() -> None:
    T_world_body = random_T()
    T_body_cam = se3(R_BODY_OPTICAL, [0.1, 0.0, 0.05])
    T_cam_world = inv_se3(T_world_body @ T_body_cam)  # what a tracker like ORB-SLAM reports (Tcw)
    np.testing.assert_allclose(body_pose_from_camera_extrinsic(T_cam_world, T_body_cam), T_world_body,
                               atol=1e-12)
    # the classic mistake, using Tcw as if it were the pose, is far off
    assert np.abs(inv_se3(T_cam_world) - T_world_body).max() > 1e-3


def test_sim3_compose_inverse_apply() -> None:
    a = Sim3(2.0, exp_so3([0.1, 0.2, 0.3]), np.array([1.0, -1.0, 0.5]))
    b = Sim3(0.5, exp_so3([-0.3, 0.0, 0.2]), np.array([0.0, 2.0, 1.0]))
    pts = rng.normal(0, 1, (5, 3))
    np.testing.assert_allclose((a @ b).apply(pts), a.apply(b.apply(pts)), atol=1e-12)
    np.testing.assert_allclose((a @ a.inverse()).matrix(), np.eye(4), atol=1e-12)
    M = a.matrix()
    np.testing.assert_allclose((M @ np.c_[pts, np.ones(5)].T).T[:, :3], a.apply(pts), atol=1e-12)


def test_tree_static_chain_and_inverse_direction() -> None:
    tree = TransformTree()
    T_base_imu = random_T()
    T_imu_cam = random_T()
    T_base_laser = random_T()
    tree.set_static("base_link", "imu", T_base_imu)
    tree.set_static("imu", "cam0", T_imu_cam)
    tree.set_static("base_link", "laser", T_base_laser)
    np.testing.assert_allclose(tree.lookup("base_link", "cam0"), T_base_imu @ T_imu_cam, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("cam0", "laser"),
                               inv_se3(T_base_imu @ T_imu_cam) @ T_base_laser, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("laser", "laser"), np.eye(4))
    with pytest.raises(GraphError, match="not connected"):
        tree.lookup("cam0", "gps")


def test_tree_time_varying_interpolates_and_never_extrapolates() -> None:
    tree = TransformTree()
    tree.set_static("base_link", "cam0", se3(R_BODY_OPTICAL, [0.1, 0, 0]))
    q0 = Rotation.from_euler("z", 0).as_quat()
    q1 = Rotation.from_euler("z", 90, degrees=True).as_quat()
    tree.add_pose("world", "base_link", 0, [0, 0, 0], q0)
    tree.add_pose("world", "base_link", 1_000_000_000, [2, 0, 0], q1)
    T = tree.lookup("world", "base_link", 500_000_000)
    np.testing.assert_allclose(T[:3, 3], [1, 0, 0])
    np.testing.assert_allclose(log_so3(T[:3, :3]), [0, 0, np.pi / 4], atol=1e-12)
    T_wc = tree.lookup("world", "cam0", 500_000_000)
    np.testing.assert_allclose(T_wc, T @ tree.lookup("base_link", "cam0"), atol=1e-12)
    with pytest.raises(GraphError, match="no extrapolation"):
        tree.lookup("world", "base_link", 2_000_000_000)
    with pytest.raises(GraphError, match="older"):
        tree.add_pose("world", "base_link", 10, [0, 0, 0], q0)


def test_tree_rejects_two_parents_and_loops() -> None:
    tree = TransformTree()
    tree.set_static("a", "b", np.eye(4))
    with pytest.raises(GraphError, match="already has parent"):
        tree.set_static("c", "b", np.eye(4))
    tree.set_static("b", "c", np.eye(4))
    with pytest.raises(GraphError, match="loop"):
        tree.set_static("c", "a", np.eye(4))
