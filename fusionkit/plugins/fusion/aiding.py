"""Helpers of ``fusion_ekf`` for aided vehicles (an AHRS attitude, wheel odometry, an output frame that is
not the IMU).  Plain functions and small classes on arrays, no records and no I/O.

Conventions: the state's body is the IMU, ``R = R_world_imu``, rotations perturbed on the right
(``R exp(δθ)``); ``T_imu_x`` maps points of frame x into the IMU frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.filters.inertial import skew
from fusionkit.core.state import State, StateLayout, log_so3_fast

F = NDArray[np.float64]

__all__ = ["OutputFrame", "TiltMeasurement", "heading_yaw", "start_from_orientation", "velocity_at_imu"]


def start_from_orientation(quat_xyzw: F, T_imu_out: F) -> tuple[F, F]:
    """``(p, R_world_imu)`` of a start at an AHRS attitude with the output frame at the world origin."""
    R = np.asarray(Rotation.from_quat(quat_xyzw).as_matrix())
    return -R @ T_imu_out[:3, 3], R


def velocity_at_imu(T_imu_sensor: F, v_sensor: F, w_imu: F) -> F:
    """The IMU's velocity in the IMU frame from a sensor's own velocity (in the sensor frame) on the same
    rigid body turning at ``w_imu`` (IMU frame, rad/s): ``v_i = R_is v_s + w × (p_i - p_s) = R_is v_s - w × l``
    with ``l`` the sensor's position in the IMU frame (wheel odometry of a base_link away from the IMU)."""
    return np.asarray(T_imu_sensor[:3, :3] @ v_sensor - np.cross(w_imu, T_imu_sensor[:3, 3]))


def heading_yaw(R_tilt: F, u_imu: F, heading_rad: float) -> F:
    """``Rz(ψ) R_tilt`` whose image of the body direction ``u_imu`` (IMU frame) points at ``heading_rad``
    (ENU yaw) in the horizontal plane: the start of a vehicle whose IMU is not mounted x forward."""
    w = R_tilt @ u_imu
    psi = heading_rad - float(np.arctan2(w[1], w[0]))
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_tilt


class OutputFrame:
    """The pose of a frame rigidly mounted on the IMU (``T_imu_out``) from the IMU's pose, with its 6x6
    covariance (position, then rotation error on the right of the output frame's rotation)."""

    def __init__(self, T_imu_out: F) -> None:
        self.l = np.asarray(T_imu_out[:3, 3], dtype=float)
        self.R_io = np.asarray(T_imu_out[:3, :3], dtype=float)

    def pose(self, p: F, R: F) -> tuple[F, F]:
        return p + R @ self.l, R @ self.R_io

    def covariance(self, R: F, cov: F) -> F:
        # δp_out = δp - R [l]x δθ ;  δθ_out = R_ioᵀ δθ
        J = np.zeros((6, 6))
        J[:3, :3] = np.eye(3)
        J[:3, 3:] = -R @ skew(self.l)
        J[3:, 3:] = self.R_io.T
        return np.asarray(J @ cov @ J.T)


class TiltMeasurement:
    """Roll and pitch of an attitude measurement ``z = R_world_imu`` (3x3) as its tilt: the rotation error
    about the world's x and y axes, blind to yaw (an AHRS whose heading is not to be trusted)::

        y = [e_x e_y]ᵀ R̂ log(R̂ᵀ z)        H = [e_x e_y]ᵀ R   (on the R block; R exp(δθ) perturbation)
    """

    dim = 2

    def __init__(self, layout: StateLayout) -> None:
        self._ith = layout.slice("R").start
        self._n = layout.size

    def predict(self, x: State) -> F:
        return np.asarray(x.values["R"])

    def residual(self, z: F, z_hat: F) -> F:
        return np.asarray((z_hat @ log_so3_fast(z_hat.T @ np.asarray(z)))[:2])

    def jacobian(self, x: State) -> F:
        H = np.zeros((2, self._n))
        H[:, self._ith:self._ith + 3] = x.values["R"][:2]
        return H
