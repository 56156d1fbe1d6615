"""Differential tests of the estimators: UKF == KF == EKF on a linear model, EKF ~ UKF on the
(mildly nonlinear) inertial model, analytic Jacobians against central differences, gating."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusionkit.core.filters import ErrorStateEKF, ErrorStateUKF, chi2_gate, make_filter
from fusionkit.core.filters.base import numeric_measurement_jacobian, numeric_process_jacobian
from fusionkit.core.filters.inertial import ImuInput, ImuNoise, ImuProcessModel
from fusionkit.core.filters.measurements import (
    PoseMeasurement,
    PositionMeasurement,
    VelocityMeasurement,
    VisualPoseMeasurement,
    VisualVelocityMeasurement,
)
from fusionkit.core.frames import exp_so3
from fusionkit.core.state import Block, State, StateLayout, imu_state_layout
from fusionkit.sim.motion import helmet_walk

DT = 0.1
F_CV = np.array([[1, 0, DT, 0], [0, 1, 0, DT], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)
Q_CV = np.diag([1e-3, 1e-3, 1e-2, 2e-2])
H_CV = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])


class LinearModel:
    """x⁺ = F x on one 4-vector block; z = H x."""

    def propagate(self, x: State, u: object, dt: float) -> State:
        out = x.copy()
        out["s"] = F_CV @ x["s"]
        return out

    def jacobian(self, x: State, u: object, dt: float) -> np.ndarray:
        return F_CV

    def noise(self, x: State, u: object, dt: float) -> np.ndarray:
        return Q_CV


class LinearMeasurement:
    dim = 2

    def predict(self, x: State) -> np.ndarray:
        return H_CV @ x["s"]

    def residual(self, z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        return z - z_hat

    def jacobian(self, x: State) -> np.ndarray | None:
        return H_CV


class LinearMeasurementNoJacobian(LinearMeasurement):
    def jacobian(self, x: State) -> np.ndarray | None:
        return None


@pytest.mark.parametrize("kind", ["ekf", "iekf", "ukf"])
def test_equals_kalman_filter_on_a_linear_model(kind: str) -> None:
    rng = np.random.default_rng(0)
    lay = StateLayout([Block("s", "vector", 4)])
    x0 = np.array([1.0, -2.0, 0.5, 0.1])
    P0 = np.diag([1.0, 2.0, 0.5, 0.5])
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x0.copy(), P0.copy(), F_CV, Q_CV, H_CV, np.diag([0.3, 0.2])
    flt = make_filter("ekf" if kind == "iekf" else kind, State(lay, {"s": x0}), P0)
    if kind == "iekf":
        assert isinstance(flt, ErrorStateEKF)
        flt.iterations = 4  # iterating a linear model changes nothing
    model = LinearModel()
    meas = LinearMeasurementNoJacobian() if kind == "ukf" else LinearMeasurement()
    for _ in range(30):
        z = rng.normal(size=2) * 3
        kf.predict()
        kf.update(z)
        flt.predict(model, None, DT)
        res = flt.update(meas, z, np.diag([0.3, 0.2]))
        assert res.accepted
    np.testing.assert_allclose(flt.x["s"], kf.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(flt.P, kf.P, rtol=1e-9, atol=1e-12)


def _random_state(rng: np.random.Generator) -> State:
    x = State(imu_state_layout())
    x["p"] = rng.normal(size=3)
    x["v"] = rng.normal(size=3)
    x["R"] = exp_so3(rng.normal(size=3))
    x["ba"] = 0.1 * rng.normal(size=3)
    x["bg"] = 0.01 * rng.normal(size=3)
    x["scale"] = [0.37]
    x["vmap0"] = (rng.normal(size=3), exp_so3(rng.normal(size=3)))
    return x


def test_imu_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(3)
    x = _random_state(rng)
    model = ImuProcessModel(x.layout, ImuNoise())
    for dt in (0.005, 0.05):
        u = ImuInput(rng.normal(size=3), rng.normal(size=3) + np.array([0.0, 0.0, 9.81]))
        np.testing.assert_allclose(model.jacobian(x, u, dt), numeric_process_jacobian(model, x, u, dt),
                                   atol=1e-7)


def test_measurement_jacobians_match_central_differences() -> None:
    rng = np.random.default_rng(4)
    x = _random_state(rng)
    lay = x.layout
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.1, -1.2, 0.4])
    T[:3, 3] = [0.05, -0.02, 0.1]
    models = [
        PositionMeasurement(lay, ("x", "y", "z"), lever_arm_m=(0.3, 0.1, -0.2)),
        PositionMeasurement(lay, ("x", "z")),
        VelocityMeasurement(lay, frame="world"),
        VelocityMeasurement(lay, ("vx", "vy"), frame="body"),
        PoseMeasurement(lay, T_imu_sensor=T),
        PoseMeasurement(lay, T_imu_sensor=T, map_block="vmap0"),
        VisualPoseMeasurement(lay, T_imu_sensor=T),
        VisualPoseMeasurement(lay, ("x", "y", "z"), T_imu_sensor=T),
        VisualVelocityMeasurement(lay),
    ]
    for m in models:
        H = m.jacobian(x)
        assert H is not None and H.shape == (m.dim, lay.size)
        np.testing.assert_allclose(H, numeric_measurement_jacobian(m, x), atol=1e-7, err_msg=type(m).__name__)
        both = getattr(m, "predict_with_jacobian", None)
        if both is not None:  # the EKF's one-pass path gives the same h(x) and H
            z_hat, H2 = both(x)
            np.testing.assert_allclose(H2, H, atol=1e-12)
            np.testing.assert_allclose(m.residual(z_hat, m.predict(x)), 0.0, atol=1e-12)


def test_euler_subset_residual_wraps_yaw() -> None:
    lay = imu_state_layout()
    m = PoseMeasurement(lay, ("x", "y", "yaw"))
    z = (np.zeros(3), exp_so3([0.0, 0.0, np.pi - 0.01]))
    z_hat = (np.zeros(3), exp_so3([0.0, 0.0, -np.pi + 0.01]))
    np.testing.assert_allclose(m.residual(z, z_hat), [0.0, 0.0, -0.02], atol=1e-9)
    assert m.jacobian(State(lay)) is None  # central differences for Euler subsets


def _simulate(kind: str, seconds: float = 6.0) -> tuple[State, np.ndarray, np.ndarray]:
    """IMU-driven filter on a helmet walk with noisy position fixes at 10 Hz; returns the end state."""
    motion = helmet_walk(seconds, still_s=1.0)
    rng = np.random.default_rng(7)
    lay = imu_state_layout(n_visual_maps=0)
    t = np.arange(0.0, seconds, 0.005)
    gyro, acc = motion.gyro(t), motion.specific_force(t)
    x = State(lay, {"p": motion.position(0.0).reshape(3), "R": motion.rotation(0.0).as_matrix().reshape(3, 3),
                    "scale": [1.0]})
    x["R"] = x["R"] @ exp_so3([0.02, -0.01, 0.03])
    P = np.diag([1e-4] * 3 + [1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-4] * 3 + [1e-6])
    flt = make_filter(kind, x, P)
    model = ImuProcessModel(lay, ImuNoise())
    pos = PositionMeasurement(lay)
    bias_a = np.array([0.05, -0.03, 0.02])
    for i in range(len(t) - 1):
        flt.predict(model, ImuInput(gyro[i], acc[i] + bias_a), 0.005)
        if (i + 1) % 20 == 0:
            z = motion.position(t[i + 1]).reshape(3) + rng.normal(scale=0.01, size=3)
            flt.update(pos, z, np.eye(3) * 1e-4)
    return flt.x, flt.P, motion.position(t[-1]).reshape(3)


def test_ekf_and_ukf_agree_on_the_inertial_model() -> None:
    xe, Pe, p_true = _simulate("ekf")
    xu, Pu, _ = _simulate("ukf")
    assert np.linalg.norm(xe["p"] - p_true) < 0.03
    assert np.linalg.norm(xe["p"] - xu["p"]) < 2e-3
    assert np.linalg.norm(xe["v"] - xu["v"]) < 5e-3
    np.testing.assert_allclose(np.sqrt(np.diag(Pe)), np.sqrt(np.diag(Pu)), rtol=0.1)


@pytest.mark.parametrize("cls", [ErrorStateEKF, ErrorStateUKF])
def test_gate_rejects_an_outlier_and_leaves_the_filter_alone(cls: type) -> None:
    lay = imu_state_layout(n_visual_maps=0)
    flt = cls(State(lay), np.eye(lay.size) * 0.01)
    pos = PositionMeasurement(lay)
    gate = chi2_gate(3, 0.999)
    P0 = flt.P.copy()
    res = flt.update(pos, np.array([5.0, 0.0, 0.0]), np.eye(3) * 0.01, gate=gate)
    assert not res.accepted and res.mahalanobis2 > gate
    np.testing.assert_array_equal(flt.x["p"], np.zeros(3))
    np.testing.assert_array_equal(flt.P, P0)
    res = flt.update(pos, np.array([0.1, 0.0, 0.0]), np.eye(3) * 0.01, gate=gate)
    assert res.accepted
    assert flt.x["p"][0] == pytest.approx(0.05, rel=1e-6)


def test_joseph_update_keeps_covariance_symmetric_positive() -> None:
    rng = np.random.default_rng(5)
    x = _random_state(rng)
    flt = ErrorStateEKF(x, np.eye(x.layout.size) * 0.1)
    model = ImuProcessModel(x.layout, ImuNoise())
    m = PoseMeasurement(x.layout, map_block="vmap0")
    for _ in range(200):
        flt.predict(model, ImuInput(rng.normal(size=3), rng.normal(size=3) + np.array([0.0, 0.0, 9.81])), 0.005)
        z = m.predict(flt.x)
        flt.update(m, (z[0] + rng.normal(scale=0.01, size=3), z[1]), np.eye(6) * 1e-6)
    np.testing.assert_allclose(flt.P, flt.P.T, atol=1e-12)
    assert np.linalg.eigvalsh(flt.P).min() > 0


def test_bad_covariance_shape() -> None:
    with pytest.raises(ValueError, match=r"P has shape \(3, 3\), expected \(22, 22\)"):
        ErrorStateEKF(State(imu_state_layout()), np.eye(3))


def test_saturated_gyro_sample_adds_rotation_noise() -> None:
    lay = imu_state_layout(n_visual_maps=0)
    model = ImuProcessModel(lay, ImuNoise(saturated_rate_std=5.0))
    u = ImuInput(np.array([8.5, 0.0, 0.0]), np.array([0.0, 0.0, 9.81]))
    u_sat = ImuInput(u.gyro_rad_s, u.accel_m_s2, gyro_saturated=True)
    x = State(lay)
    q, q_sat = model.noise(x, u, 0.005), model.noise(x, u_sat, 0.005)
    ith = lay.slice("R")
    np.testing.assert_allclose(np.diag(q_sat[ith, ith]) - np.diag(q[ith, ith]), (5.0 * 0.005) ** 2)
    np.testing.assert_array_equal(np.delete(np.delete(q_sat - q, np.arange(6, 9), 0), np.arange(6, 9), 1), 0.0)
    assert model.noise(x, u, 0.005) is q  # the cached matrix was not changed in place


class _DenseImuModel:
    """The IMU model through the generic path only (full F from ``jacobian``)."""

    def __init__(self, model: ImuProcessModel) -> None:
        self.m = model

    def propagate(self, x: State, u: ImuInput, dt: float) -> State:
        return self.m.propagate(x, u, dt)

    def jacobian(self, x: State, u: ImuInput, dt: float) -> np.ndarray:
        return self.m.jacobian(x, u, dt)

    def noise(self, x: State, u: ImuInput, dt: float) -> np.ndarray:
        return self.m.noise(x, u, dt)


def _shuffled_layout() -> StateLayout:
    """The IMU blocks apart and out of order (a plugin's layout): the row-block path must not assume 0:15."""
    return StateLayout([Block("scale", "vector", 1), Block("R", "so3"), Block("bg"), Block("p"),
                        Block("vmap0", "pose"), Block("ba"), Block("v")])


@pytest.mark.parametrize("shuffled", [False, True])
def test_row_block_predict_equals_the_dense_product(shuffled: bool) -> None:
    rng = np.random.default_rng(11)
    x = _random_state(rng)
    if shuffled:
        x = State(_shuffled_layout(), x.values)
    n = x.layout.size
    A = rng.normal(size=(n, n)) * 0.1
    P0 = A @ A.T + np.eye(n) * 1e-3
    model = ImuProcessModel(x.layout, ImuNoise(scale_random_walk=1e-3, map_random_walk=1e-4))
    fast, dense = ErrorStateEKF(x, P0), ErrorStateEKF(x, P0)
    for _ in range(50):
        u = ImuInput(rng.normal(size=3), rng.normal(size=3) + np.array([0.0, 0.0, 9.81]))
        fast.predict(model, u, 0.005)
        dense.predict(_DenseImuModel(model), u, 0.005)
    np.testing.assert_allclose(fast.P, dense.P, rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(fast.P, fast.P.T)
    for name in ("p", "v", "ba"):
        np.testing.assert_allclose(fast.x[name], dense.x[name], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fast.x["R"], dense.x["R"], atol=1e-14)
    if shuffled:  # the analytic F on this layout, too
        u = ImuInput(rng.normal(size=3), rng.normal(size=3))
        np.testing.assert_allclose(model.jacobian(x, u, 0.01), numeric_process_jacobian(model, x, u, 0.01),
                                   atol=1e-7)


def test_update_equals_the_textbook_joseph_form() -> None:
    rng = np.random.default_rng(12)
    x = _random_state(rng)
    n = x.layout.size
    A = rng.normal(size=(n, n)) * 0.1
    P0 = A @ A.T + np.eye(n) * 1e-3
    T = np.eye(4)
    T[:3, :3] = exp_so3([0.3, -0.2, 0.1])
    T[:3, 3] = [0.05, -0.02, 0.1]
    m = VisualPoseMeasurement(x.layout, T_imu_sensor=T)
    z_hat = m.predict(x)
    z = (z_hat[0] + rng.normal(scale=0.01, size=3), z_hat[1] @ exp_so3(rng.normal(scale=0.01, size=3)))
    Rm = np.diag(rng.uniform(1e-5, 1e-3, size=6))
    flt = ErrorStateEKF(x, P0)
    res = flt.update(m, z, Rm)
    H = m.jacobian(x)
    assert H is not None
    y = m.residual(z, z_hat)
    S = H @ P0 @ H.T + Rm
    K = P0 @ H.T @ np.linalg.inv(S)
    IKH = np.eye(n) - K @ H
    assert res.accepted and res.mahalanobis2 == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)
    np.testing.assert_allclose(flt.P, IKH @ P0 @ IKH.T + K @ Rm @ K.T, rtol=1e-8, atol=1e-12)
    expected = x.boxplus(K @ y)
    np.testing.assert_allclose(flt.x["p"], expected["p"], atol=1e-12)
    np.testing.assert_allclose(flt.x["scale"], expected["scale"], atol=1e-12)


def test_update_with_an_innovation_covariance_not_positive_definite_is_rejected() -> None:
    lay = imu_state_layout(n_visual_maps=0)
    flt = ErrorStateEKF(State(lay), np.eye(lay.size) * 0.01)
    P0 = flt.P.copy()
    res = flt.update(PositionMeasurement(lay), np.array([0.1, 0.0, 0.0]), -np.eye(3))  # S = -0.99 I
    assert not res.accepted and res.mahalanobis2 == float("inf")
    np.testing.assert_array_equal(flt.P, P0)
    np.testing.assert_array_equal(flt.x["p"], np.zeros(3))


def test_chi2_gate_is_the_chi_square_quantile() -> None:
    from scipy.stats import chi2

    for dim in (1, 2, 3, 6, 9):
        for prob in (0.5, 0.95, 0.99, 0.999, 0.9999):
            assert chi2_gate(dim, prob) == pytest.approx(float(chi2.ppf(prob, dim)), rel=1e-12)
    assert chi2_gate(2, 0.95) == pytest.approx(5.991, abs=1e-3)
