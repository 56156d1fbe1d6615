"""Fixtures for the eval tests: trajectories with known answers (``circle``, ``transformed``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.io.trajectory import Trajectory


def make_circle(seconds: float = 20.0, rate_hz: float = 100.0, radius_m: float = 2.0, speed_m_s: float = 1.0,
           z_m: float = 1.5, t0_ns: int = 0) -> Trajectory:
    """Walking a circle at constant speed, heading along the path."""
    t = np.arange(round(seconds * rate_hz) + 1) / rate_hz
    w = speed_m_s / radius_m
    p = np.stack([radius_m * np.cos(w * t), radius_m * np.sin(w * t), np.full_like(t, z_m)], axis=1)
    q = Rotation.from_euler("z", (w * t + np.pi / 2)[:, None]).as_quat()
    return Trajectory(t0_ns + np.round(t * 1e9).astype(np.int64), p, q)


def make_transformed(traj: Trajectory, s: float, R: np.ndarray, t: np.ndarray) -> Trajectory:
    """``p' = s R p + t``, ``R' = R R_body``."""
    p = s * traj.p_m @ R.T + t
    q = (Rotation.from_matrix(R) * Rotation.from_quat(traj.quat_xyzw)).as_quat()
    return Trajectory(traj.t_ns.copy(), p, q)


@pytest.fixture
def circle() -> Callable[..., Trajectory]:
    return make_circle


@pytest.fixture
def transformed() -> Callable[..., Any]:
    return make_transformed
