"""Measurement models on the navigation state, with analytic Jacobians (checked against central
differences in the tests).  Each chooses its fused dimensions by name.

Dimension names: ``x y z`` (position), ``roll pitch yaw`` (orientation), ``vx vy vz`` (velocity).
Selecting all of ``roll pitch yaw`` fuses the full rotation through its tangent ``log(R̂ᵀ R)``;
a subset fuses the named Euler angles (ZYX, world yaw first) as wrapped differences.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.filters.inertial import skew
from fusionkit.core.state import State, StateLayout, log_so3_fast

__all__ = [
    "POSE_DIMS",
    "VELOCITY_DIMS",
    "PoseMeasurement",
    "PositionMeasurement",
    "VelocityMeasurement",
    "VisualPoseMeasurement",
    "VisualVelocityMeasurement",
    "pose_of",
]

F = NDArray[np.float64]

POSE_DIMS: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
VELOCITY_DIMS: tuple[str, ...] = ("vx", "vy", "vz")

_EYE3 = np.eye(3)


def _wrap(a: F) -> F:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class PositionMeasurement:
    """World position of a point at ``lever_arm_m`` in the IMU frame (a GPS antenna): ``z = p + R l``."""

    def __init__(self, layout: StateLayout, measures: Sequence[str] = ("x", "y", "z"),
                 lever_arm_m: Sequence[float] | F = (0.0, 0.0, 0.0)) -> None:
        self.axes = np.array([("x", "y", "z").index(m) for m in measures])
        self.dim = len(self.axes)
        self.l = np.asarray(lever_arm_m, dtype=float)
        self._ip = layout.slice("p").start
        self._ith = layout.slice("R").start
        self._n = layout.size
        self._all = self.dim == 3 and bool(np.all(self.axes == np.arange(3)))
        self._H0 = np.zeros((3, self._n))
        self._H0[:, self._ip:self._ip + 3] = np.eye(3)
        self._skew_l = skew(self.l)
        self._lever = bool(np.any(self.l != 0.0))

    def predict(self, x: State) -> F:
        v = x.values
        p = v["p"] + v["R"] @ self.l if self._lever else v["p"]
        return np.asarray(p if self._all else p[self.axes])

    def residual(self, z: F, z_hat: F) -> F:
        return np.asarray(z, dtype=float) - z_hat

    def jacobian(self, x: State) -> F:
        H = self._H0.copy()
        if self._lever:
            H[:, self._ith:self._ith + 3] = -x.values["R"] @ self._skew_l
        return H if self._all else H[self.axes]


class VelocityMeasurement:
    """Velocity in the world (``frame="world"``) or in the IMU frame (``"body"``: ``Rᵀ v``, wheel
    odometry, zero-velocity updates)."""

    def __init__(self, layout: StateLayout, measures: Sequence[str] = VELOCITY_DIMS,
                 frame: str = "world") -> None:
        self.axes = np.array([VELOCITY_DIMS.index(m) for m in measures])
        self.dim = len(self.axes)
        self.frame = frame
        self._iv = layout.slice("v").start
        self._ith = layout.slice("R").start
        self._n = layout.size

    def predict(self, x: State) -> F:
        v = x.values["v"]
        if self.frame == "body":
            v = x.values["R"].T @ v
        return np.asarray(v[self.axes])

    def residual(self, z: F, z_hat: F) -> F:
        return np.asarray(z, dtype=float) - z_hat

    def jacobian(self, x: State) -> F:
        H = np.zeros((3, self._n))
        if self.frame == "body":
            Rt = x.values["R"].T
            H[:, self._iv:self._iv + 3] = Rt
            H[:, self._ith:self._ith + 3] = skew(Rt @ x.values["v"])
        else:
            H[:, self._iv:self._iv + 3] = np.eye(3)
        return H[self.axes]


def pose_of(R: F, p: F, T_imu_sensor: F) -> tuple[F, F]:
    """World pose ``(p, R)`` of a sensor rigidly mounted at ``T_imu_sensor`` on an IMU at ``(p, R)``."""
    return p + R @ T_imu_sensor[:3, 3], R @ T_imu_sensor[:3, :3]


class PoseMeasurement:
    """Pose of a sensor mounted at ``T_imu_sensor``, in the world or in a known map frame.

    Without ``map_block``: ``z = (p + R l, R R_is)`` (a motion-capture or LIDAR pose in the world).
    With ``map_block="vmap0"`` (``T_world_vmap = (p_wv, R_wv)``, metric)::

        z_p = R_wvᵀ (p + R l - p_wv)        z_R = R_wvᵀ R R_is

    ``z`` is ``(p, R)``; the innovation is ``(z_p - ẑ_p, log(ẑ_Rᵀ z_R))`` in the chosen dimensions.
    """

    def __init__(self, layout: StateLayout, measures: Sequence[str] = POSE_DIMS,
                 T_imu_sensor: F | None = None, map_block: str | None = None) -> None:
        unknown = [m for m in measures if m not in POSE_DIMS]
        if unknown or not measures:
            raise ValueError(f"pose dimensions must be among {POSE_DIMS}, got {list(measures)}")
        self.measures = tuple(measures)
        self.pos_axes = np.array([POSE_DIMS.index(m) for m in measures if m in ("x", "y", "z")], dtype=int)
        rot = [m for m in ("roll", "pitch", "yaw") if m in measures]
        self.full_rotation = len(rot) == 3
        self.euler_axes = np.array([("yaw", "pitch", "roll").index(m) for m in rot], dtype=int)
        self.dim = len(self.pos_axes) + len(rot)
        T = np.eye(4) if T_imu_sensor is None else np.asarray(T_imu_sensor, dtype=float)
        self.l = T[:3, 3].copy()
        self.R_is = T[:3, :3].copy()
        self.map_block = map_block
        self._n = layout.size
        self._ip = layout.slice("p").start
        self._ith = layout.slice("R").start
        self._im = layout.slice(map_block).start if map_block is not None else None
        self._rows_all = self.dim == 6 and self.full_rotation and list(self.pos_axes) == [0, 1, 2]
        self._lever = bool(np.any(self.l != 0.0))
        self._skew_l = skew(self.l)
        self._R_is_identity = bool(np.array_equal(self.R_is, _EYE3))
        self._H0 = np.zeros((6, self._n))  # the constant part of H: ∂ẑ_R/∂δθ = R_isᵀ
        self._H0[3:6, self._ith:self._ith + 3] = self.R_is.T

    def _sensor(self, x: State) -> tuple[F, F]:
        vals = x.values
        return vals["p"] + vals["R"] @ self.l, vals["R"] @ self.R_is

    def predict(self, x: State) -> tuple[F, F]:
        p_c, R_c = self._sensor(x)
        if self.map_block is None:
            return p_c, R_c
        p_wv, R_wv = x.values[self.map_block]
        return R_wv.T @ (p_c - p_wv), R_wv.T @ R_c

    def residual(self, z: Any, z_hat: Any) -> F:
        p, R = z
        p_hat, R_hat = z_hat
        if self._rows_all:  # floats, one array (the hot path)
            x, y, z_ = (np.asarray(p, dtype=float) - p_hat).tolist()
            a, b, c = log_so3_fast(R_hat.T.dot(R)).tolist()
            return np.array((x, y, z_, a, b, c))
        parts = [np.asarray(p, dtype=float)[self.pos_axes] - p_hat[self.pos_axes]]
        if self.full_rotation:
            parts.append(log_so3_fast(R_hat.T @ R))
        elif len(self.euler_axes):
            e = Rotation.from_matrix(R).as_euler("ZYX")
            e_hat = Rotation.from_matrix(R_hat).as_euler("ZYX")
            parts.append(_wrap(e - e_hat)[self.euler_axes])
        return np.concatenate(parts)

    def _rows(self, H: F) -> F:
        """The fused rows of a full 6-row Jacobian."""
        if self._rows_all:
            return H
        return H[list(self.pos_axes) + ([3, 4, 5] if self.full_rotation else [])]

    def _full_jacobian(self, x: State, q: F | None = None) -> F:
        """All six rows: position ``∂ẑ_p``, then rotation (``q``: ``ẑ_p`` if already computed)."""
        vals = x.values
        R = vals["R"]
        H = np.zeros((6, self._n))
        ip, ith = self._ip, self._ith
        H[3:6, ith:ith + 3] = self.R_is.T
        if self.map_block is None:
            H[0:3, ip:ip + 3] = _EYE3
            H[0:3, ith:ith + 3] = -R @ skew(self.l)
            return H
        p_wv, R_wv = vals[self.map_block]
        if q is None:
            q = R_wv.T @ (vals["p"] + R @ self.l - p_wv)
        R_z = R_wv.T @ R @ self.R_is
        im = self._im
        assert im is not None
        H[0:3, ip:ip + 3] = R_wv.T
        H[0:3, ith:ith + 3] = -R_wv.T @ R @ skew(self.l)
        H[0:3, im:im + 3] = -R_wv.T
        H[0:3, im + 3:im + 6] = skew(q)
        H[3:6, im + 3:im + 6] = -R_z.T
        return H

    def jacobian(self, x: State) -> F | None:
        if len(self.euler_axes) and not self.full_rotation:
            return None  # Euler subsets: central differences
        return self._rows(self._full_jacobian(x))


class VisualPoseMeasurement(PoseMeasurement):
    """A monocular tracker's pose in its own map, in *visual units*: the ``scale`` block ``s`` (visual
    units per metre) and the map frame block ``T_world_vmap`` (metric)::

        z_p = s R_wvᵀ (p + R l - p_wv)        z_R = R_wvᵀ R R_is

    The noise is on the tracker's output itself, so near the map's origin a pose says "the body is
    where the map started" whatever the scale, and far from it the scale is observed.  ``scale_block``
    names the map's own scale block (one per map; default the shared ``scale``).
    """

    def __init__(self, layout: StateLayout, measures: Sequence[str] = POSE_DIMS,
                 T_imu_sensor: F | None = None, map_block: str = "vmap0", scale_block: str = "scale") -> None:
        super().__init__(layout, measures, T_imu_sensor, map_block)
        self.scale_block = scale_block
        self._is = layout.slice(scale_block).start

    def predict(self, x: State) -> tuple[F, F]:
        q, R_z = super().predict(x)
        return float(x.values[self.scale_block][0]) * q, R_z

    def jacobian(self, x: State) -> F | None:
        return self.predict_with_jacobian(x)[1]

    def predict_with_jacobian(self, x: State) -> tuple[tuple[F, F], F | None]:
        """``(h(x), H)`` from one evaluation of the map-frame pose (the EKF's hot path)::

            ∂ẑ_p/∂(δp, δθ, δp_wv, δθ_wv, δs) = (s R_wvᵀ, -s R_wvᵀ R [l]×, -s R_wvᵀ, s [q]×, q)
            ∂ẑ_R/∂(δθ, δθ_wv) = (R_isᵀ, -ẑ_Rᵀ)        with q = R_wvᵀ (p + R l - p_wv)
        """
        if len(self.euler_axes) and not self.full_rotation:
            s = float(x.values[self.scale_block][0])
            q, R_z = PoseMeasurement.predict(self, x)
            return (s * q, R_z), None
        vals = x.values
        s = float(vals[self.scale_block][0])
        R = vals["R"]
        p_wv, R_wv = vals[self.map_block]  # type: ignore[index]
        Rt = R_wv.T
        p_c = R.dot(self.l) + vals["p"] if self._lever else vals["p"]
        R_c = R if self._R_is_identity else R.dot(self.R_is)
        q = Rt.dot(p_c - p_wv)
        R_z = Rt.dot(R_c)
        sRt = Rt * s
        ip, ith, im = self._ip, self._ith, self._im
        assert im is not None
        H = self._H0.copy()
        H[0:3, ip:ip + 3] = sRt
        if self._lever:
            H[0:3, ith:ith + 3] = sRt.dot(R.dot(self._skew_l)) * -1.0
        H[0:3, im:im + 3] = sRt * -1.0
        sq = q * s
        H[0:3, im + 3:im + 6] = skew(sq)
        H[0:3, self._is] = q
        H[3:6, im + 3:im + 6] = R_z.T * -1.0
        return (sq, R_z), self._rows(H)


class VisualVelocityMeasurement:
    """A monocular tracker's velocity in its own map, in *visual units* per second (e.g. fitted to its
    recent positions): ``z = s R_wvᵀ v`` with ``s`` the ``scale`` block and ``R_wv`` the map's rotation.

    Unlike a zero-velocity update it needs no decision on the metric speed: a still tracker says
    ``z ≈ 0`` whatever the scale, and a slow one says how slow in its own units (``scale_block``: the
    map's own scale block).
    """

    def __init__(self, layout: StateLayout, map_block: str = "vmap0", scale_block: str = "scale") -> None:
        self.dim = 3
        self._iv = layout.slice("v").start
        self.scale_block = scale_block
        self._is = layout.slice(scale_block).start
        self._im = layout.slice(map_block).start
        self.map_block = map_block
        self._n = layout.size

    def predict(self, x: State) -> F:
        vals = x.values
        return float(vals[self.scale_block][0]) * (vals[self.map_block][1].T @ vals["v"])

    def residual(self, z: F, z_hat: F) -> F:
        return np.asarray(z, dtype=float) - z_hat

    def jacobian(self, x: State) -> F:
        vals = x.values
        s = float(vals[self.scale_block][0])
        Rt = vals[self.map_block][1].T
        u = Rt @ vals["v"]
        H = np.zeros((3, self._n))
        H[:, self._iv:self._iv + 3] = s * Rt
        H[:, self._is] = u
        H[:, self._im + 3:self._im + 6] = s * skew(u)  # R_wv ⊞ δ = R_wv Exp(δ): (R Exp δ)ᵀ v ≈ Rᵀv + [Rᵀv]× δ
        return H
