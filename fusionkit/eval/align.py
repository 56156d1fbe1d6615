"""Trajectory alignment: Umeyama SE(3)/Sim(3), position-and-yaw (4-DoF), first pose, none.

Every function returns a :class:`~fusionkit.core.frames.Sim3` ``S_ref_est`` that maps the estimate's
world into the reference's world: ``p_ref ≈ S.apply(p_est)``.  Positions are (N, 3) arrays of
associated pairs (row ``i`` of both arrays is the same instant).

Umeyama, S. "Least-squares estimation of transformation parameters between two point patterns",
IEEE PAMI 13(4), 1991 (equations 34-43 are cited where used).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import Sim3
from fusionkit.errors import InputError

__all__ = ["ALIGNMENTS", "AlignMode", "align", "align_first_pose", "align_posyaw", "umeyama"]

Mat = NDArray[np.float64]
AlignMode = Literal["none", "se3", "sim3", "posyaw", "first"]
#: The alignment modes, as the CLI spells them.
ALIGNMENTS: tuple[str, ...] = ("none", "se3", "sim3", "posyaw", "first")


def umeyama(p_est: Mat, p_ref: Mat, *, with_scale: bool) -> Sim3:
    """The similarity (or rigid motion) minimising ``sum |p_ref - (s R p_est + t)|^2``.

    Works in any dimension ``m`` (columns of the inputs); the returned Sim3 is 3-D only when m = 3.
    A point set whose spread has rank below ``m - 1`` has no unique rotation: InputError.
    """
    x = np.asarray(p_est, dtype=float)
    y = np.asarray(p_ref, dtype=float)
    n, m = x.shape
    mu_x = x.mean(axis=0)  # eq. 34
    mu_y = y.mean(axis=0)  # eq. 35
    xc = x - mu_x
    yc = y - mu_y
    var_x = float(np.sum(xc * xc)) / n  # eq. 36
    cov = yc.T @ xc / n  # eq. 38: Sigma_xy = 1/n sum (y - mu_y)(x - mu_x)^T
    U, d, Vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(float).eps) < m - 1:
        raise InputError(f"alignment is degenerate: the {n} associated positions lie on a "
                         f"{np.count_nonzero(d > np.finfo(float).eps)}-dimensional set; "
                         "need motion in at least two directions (try --align first or none)")
    S = np.eye(m)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:  # eq. 43: keep a proper rotation
        S[m - 1, m - 1] = -1.0
    R = U @ S @ Vt  # eq. 40
    s = float(np.trace(np.diag(d) @ S) / var_x) if with_scale else 1.0  # eq. 42
    t = mu_y - s * R @ mu_x  # eq. 41
    return Sim3(s, R, t)


def align_posyaw(p_est: Mat, p_ref: Mat) -> Sim3:
    """Rotation about the vertical (z) axis plus a 3-D translation (the 4 observable DoF of a VIO).

    Least squares: the yaw is the 2-D Umeyama rotation of the centred x-y positions, the translation
    the difference of the centroids after rotating.
    """
    x = np.asarray(p_est, dtype=float)
    y = np.asarray(p_ref, dtype=float)
    mu_x = x.mean(axis=0)
    mu_y = y.mean(axis=0)
    xc = x[:, :2] - mu_x[:2]
    yc = y[:, :2] - mu_y[:2]
    # maximise sum y_i . R(psi) x_i: tan(psi) = sum(x cross y) / sum(x dot y)
    num = float(np.sum(xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]))
    den = float(np.sum(xc[:, 0] * yc[:, 0] + xc[:, 1] * yc[:, 1]))
    if abs(num) + abs(den) <= np.finfo(float).eps * max(1.0, float(np.sum(xc * xc))):
        raise InputError(f"position-and-yaw alignment is degenerate: the {len(x)} associated positions "
                         "do not move horizontally (try --align first or none)")
    psi = np.arctan2(num, den)
    c, s_ = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    return Sim3(1.0, R, mu_y - R @ mu_x)


def align_first_pose(T_ref0: Mat, T_est0: Mat) -> Sim3:
    """The rigid motion that puts the estimate's first pose onto the reference's first pose."""
    T = np.asarray(T_ref0, dtype=float) @ np.linalg.inv(np.asarray(T_est0, dtype=float))
    return Sim3(1.0, T[:3, :3], T[:3, 3])


def align(mode: str, p_est: Mat, p_ref: Mat, R_est: Mat, R_ref: Mat, *, first_n: int | None = None) -> Sim3:
    """Dispatch on ``mode`` (one of :data:`ALIGNMENTS`); fit on the first ``first_n`` pairs if given."""
    k = len(p_est) if first_n is None else min(int(first_n), len(p_est))
    if mode == "none":
        return Sim3.identity()
    if mode == "first":
        T_ref0 = np.eye(4)
        T_est0 = np.eye(4)
        T_ref0[:3, :3], T_ref0[:3, 3] = R_ref[0], p_ref[0]
        T_est0[:3, :3], T_est0[:3, 3] = R_est[0], p_est[0]
        return align_first_pose(T_ref0, T_est0)
    need = 2 if mode == "posyaw" else 3
    if k < need:
        raise InputError(f"{mode} alignment needs at least {need} associated poses, got {k}")
    if mode in ("se3", "sim3"):
        return umeyama(p_est[:k], p_ref[:k], with_scale=mode == "sim3")
    if mode == "posyaw":
        return align_posyaw(p_est[:k], p_ref[:k])
    raise InputError(f"unknown alignment {mode!r}; expected one of {', '.join(ALIGNMENTS)}")
