"""Outlier gating of position fixes: a constant-velocity Kalman filter (filterpy) and a Mahalanobis test.

State ``x = (p_enu, v_enu)``; between fixes ``F = [[I, dt I], [0, I]]`` with white-acceleration
process noise of density ``accel_sigma``.  A fix ``z`` with covariance ``R`` is accepted when
``d2 = y^T S^-1 y`` (``y = z - H x``, ``S = H P H^T + R``) is below the chi-square quantile of
``probability`` with 3 degrees of freedom.

filterpy is imported when the first track starts, not with this module: ``filterpy.kalman`` loads
``scipy.stats`` (about a second of CPU), which loading the plugins (``make_registry``) should not pay.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import block_diag

from fusionkit.core.filters.base import chi2_gate

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

F = NDArray[np.float64]

__all__ = ["PositionGate"]


class PositionGate:
    """Accepts or rejects each fix against the track so far (no I/O)."""

    def __init__(self, probability: float, accel_sigma_m_s2: float) -> None:
        self.threshold = chi2_gate(3, probability)
        self.accel_sigma = accel_sigma_m_s2
        self.kf: KalmanFilter | None = None
        self.t_ns: int | None = None

    def reset(self, t_ns: int, z: F, R: F) -> None:
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([z, np.zeros(3)])
        kf.P = block_diag(R, np.eye(3) * 25.0)  # unknown velocity: 5 m/s standard deviation
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf = kf
        self.t_ns = t_ns

    def check(self, t_ns: int, z: F, R: F) -> tuple[bool, float]:
        """``(accepted, d2)``; an accepted fix updates the track.  The first fix starts it."""
        if self.kf is None or self.t_ns is None:
            self.reset(t_ns, z, R)
            return True, 0.0
        from filterpy.common import Q_discrete_white_noise

        kf = self.kf
        dt = max(0.0, (t_ns - self.t_ns) * 1e-9)
        kf.F = np.eye(6)
        kf.F[:3, 3:] = np.eye(3) * dt
        q = Q_discrete_white_noise(dim=2, dt=max(dt, 1e-6), var=self.accel_sigma**2)
        # interleave the per-axis (p, v) blocks into the (p_xyz, v_xyz) layout
        Q = np.zeros((6, 6))
        for i in range(3):
            Q[np.ix_([i, i + 3], [i, i + 3])] = q
        kf.Q = Q
        kf.predict()
        y = z - kf.H @ kf.x
        S = kf.H @ kf.P @ kf.H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self.threshold:
            # the prediction stays: the next fix is compared with the track carried forward
            self.t_ns = t_ns
            return False, d2
        kf.update(z, R=R)
        self.t_ns = t_ns
        return True, d2
