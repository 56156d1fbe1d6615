"""Transforms, once and for all.

Convention
----------
* ``T_a_b`` is a 4x4 homogeneous matrix that maps points expressed in frame ``b`` into frame ``a``:
  ``p_a = T_a_b @ p_b``.  Equivalently it is the pose of frame ``b`` in frame ``a``.  Composition
  chains names: ``T_a_c = T_a_b @ T_b_c``; ``inv(T_a_b) = T_b_a``.
* ``R_a_b`` is the rotation part; ``p_a_b`` is the origin of ``b`` expressed in ``a``.
* Quaternions are always named with their order: ``quat_xyzw`` (ROS, scipy, TUM files) or ``quat_wxyz``
  (EuRoC csv, Eigen's constructor).  They are unit quaternions; ``q`` and ``-q`` are the same rotation.
* ``Sim3`` holds ``(s, R, t)`` acting as ``p_a = s * R @ p_b + t``.

Named frames
------------
* REP-103 body: ``base_link`` has x forward, y left, z up.
* REP-105: ``map`` (global, may jump), ``odom`` (continuous, never jumps), ``base_link``.
* Camera optical frames (``*_optical``): x right, y down, z forward.  :data:`R_BODY_OPTICAL` rotates
  optical coordinates into REP-103 body coordinates.
* ``world`` is a z-up, gravity-aligned frame.  Motion-capture systems are often y-up:
  :data:`R_ZUP_YUP` converts a y-up world into a z-up one.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from fusionkit.errors import GraphError

__all__ = [
    "NAMED_FRAMES",
    "R_BODY_OPTICAL",
    "R_ZUP_YUP",
    "Sim3",
    "TransformTree",
    "body_pose_from_camera_extrinsic",
    "exp_so3",
    "hat",
    "inv_se3",
    "log_so3",
    "pq_from_se3",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "se3",
    "se3_from_pq",
    "zup_from_yup_pose",
]

Mat = NDArray[np.float64]

#: Frames every pipeline knows without declaring them (REP-103 / REP-105 and the fusion world).
NAMED_FRAMES: frozenset[str] = frozenset({"world", "map", "odom", "base_link", "earth", "enu"})

#: Rotation from a camera optical frame (x right, y down, z forward) to a REP-103 body frame
#: (x forward, y left, z up): ``p_body = R_BODY_OPTICAL @ p_optical``.
R_BODY_OPTICAL: Mat = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

#: Rotation from a y-up world (x, y up, z towards the viewer) into a z-up world:
#: ``p_zup = R_ZUP_YUP @ p_yup`` gives (x, -z, y).
R_ZUP_YUP: Mat = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def hat(w: ArrayLike) -> Mat:
    """The skew-symmetric matrix with ``hat(w) @ v == cross(w, v)``."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(w: ArrayLike) -> Mat:
    """Rodrigues: the rotation matrix of the rotation vector ``w`` (radians)."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    K = hat(w)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def log_so3(R: ArrayLike) -> Mat:
    """The rotation vector (radians) of a rotation matrix; inverse of :func:`exp_so3`."""
    return np.asarray(Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec())


def se3(R: ArrayLike, p: ArrayLike) -> Mat:
    """Assemble ``T`` from a rotation matrix and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def inv_se3(T: ArrayLike) -> Mat:
    """Inverse of a rigid transform without a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def se3_from_pq(p: ArrayLike, quat_xyzw: ArrayLike) -> Mat:
    """``T`` from a position and a quaternion in x, y, z, w order."""
    return se3(Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix(), p)


def pq_from_se3(T: ArrayLike) -> tuple[Mat, Mat]:
    """Position and ``quat_xyzw`` (w >= 0) of ``T``."""
    T = np.asarray(T, dtype=float)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return T[:3, 3].copy(), np.asarray(q)


def quat_wxyz_to_xyzw(q_wxyz: ArrayLike) -> Mat:
    """Reorder a quaternion from w, x, y, z to x, y, z, w (works on (..., 4) arrays)."""
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_xyzw_to_wxyz(q_xyzw: ArrayLike) -> Mat:
    """Reorder a quaternion from x, y, z, w to w, x, y, z (works on (..., 4) arrays)."""
    q = np.asarray(q_xyzw, dtype=float)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def zup_from_yup_pose(T_yworld_body: ArrayLike, R_body_fix: ArrayLike | None = None) -> Mat:
    """A pose reported in a y-up mocap world, re-expressed in a z-up world.

    ``T_zworld_body = T_zup_yup @ T_yworld_body @ T_fix`` where ``R_body_fix`` (optional) also re-axes
    the rigid body itself when the mocap's body frame was defined y-up too.
    """
    T_zup_yup = se3(R_ZUP_YUP, np.zeros(3))
    out = T_zup_yup @ np.asarray(T_yworld_body, dtype=float)
    if R_body_fix is not None:
        out = out @ se3(R_body_fix, np.zeros(3))
    return out


def body_pose_from_camera_extrinsic(T_cam_world: ArrayLike, T_body_cam: ArrayLike) -> Mat:
    """The body's pose in the world from a tracker that reports the world in the camera.

    Many visual trackers (ORB-SLAM's ``Tcw``) output ``T_cam_world``; the pose a user wants is
    ``T_world_body = inv(T_cam_world) @ inv(T_body_cam)``.
    """
    return inv_se3(T_cam_world) @ inv_se3(T_body_cam)


@dataclass(frozen=True)
class Sim3:
    """A similarity transform ``p_a = s * R @ p_b + t`` (``T_a_b`` with a scale)."""

    s: float
    R: Mat
    t: Mat

    @staticmethod
    def identity() -> Sim3:
        return Sim3(1.0, np.eye(3), np.zeros(3))

    def matrix(self) -> Mat:
        """The 4x4 matrix ``[[sR, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def __matmul__(self, other: Sim3) -> Sim3:
        return Sim3(self.s * other.s, self.R @ other.R, self.s * self.R @ other.t + self.t)

    def inverse(self) -> Sim3:
        Rt = self.R.T
        return Sim3(1.0 / self.s, Rt, -(Rt @ self.t) / self.s)

    def apply(self, points: ArrayLike) -> Mat:
        """Map points (N, 3) or (3,) from ``b`` into ``a``."""
        P = np.asarray(points, dtype=float)
        return self.s * P @ self.R.T + self.t

    def apply_pose(self, T_b_x: ArrayLike) -> Mat:
        """Map a rigid pose in ``b`` into ``a`` (rotation unscaled, translation scaled)."""
        T = np.asarray(T_b_x, dtype=float)
        return se3(self.R @ T[:3, :3], self.s * self.R @ T[:3, 3] + self.t)


@dataclass
class _Dynamic:
    t_ns: list[int] = field(default_factory=list)
    p: list[Mat] = field(default_factory=list)
    q_xyzw: list[Mat] = field(default_factory=list)


class TransformTree:
    """Static extrinsics and time-varying poses between named frames, with interpolated lookup.

    Each edge is stored as ``T_parent_child``.  :meth:`lookup` finds the path between any two frames
    (walking edges in either direction) and composes it at the requested time; time-varying edges are
    interpolated (linear position, slerp orientation) and never extrapolated.
    """

    def __init__(self) -> None:
        self._static: dict[tuple[str, str], Mat] = {}
        self._dynamic: dict[tuple[str, str], _Dynamic] = {}
        self._parent: dict[str, str] = {}

    # -- building -------------------------------------------------------------------------------
    def _link(self, parent: str, child: str) -> None:
        if parent == child:
            raise GraphError(f"frame {child!r} cannot be its own parent")
        known = self._parent.get(child)
        if known is not None and known != parent:
            raise GraphError(f"frame {child!r} already has parent {known!r}; cannot also attach it to {parent!r}")
        self._parent[child] = parent
        if self._path_up(parent).count(child):
            raise GraphError(f"attaching {child!r} under {parent!r} would close a loop in the transform tree")

    def set_static(self, parent: str, child: str, T_parent_child: ArrayLike) -> None:
        """Add a fixed transform (an extrinsic calibration)."""
        self._link(parent, child)
        self._static[(parent, child)] = np.asarray(T_parent_child, dtype=float)

    def add_pose(self, parent: str, child: str, t_ns: int, p: ArrayLike, quat_xyzw: ArrayLike) -> None:
        """Append a time-varying pose of ``child`` in ``parent`` (times must not go backwards)."""
        key = (parent, child)
        dyn = self._dynamic.get(key)
        if dyn is None:
            self._link(parent, child)
            dyn = self._dynamic[key] = _Dynamic()
        if dyn.t_ns and t_ns < dyn.t_ns[-1]:
            raise GraphError(f"pose {parent!r}->{child!r} at t_ns={t_ns} is older than the last one ({dyn.t_ns[-1]})")
        dyn.t_ns.append(int(t_ns))
        dyn.p.append(np.asarray(p, dtype=float))
        dyn.q_xyzw.append(np.asarray(quat_xyzw, dtype=float))

    @property
    def frames(self) -> set[str]:
        """Every frame the tree mentions."""
        return set(self._parent) | set(self._parent.values())

    def has_frame(self, name: str) -> bool:
        return name in self.frames

    # -- lookup ---------------------------------------------------------------------------------
    def _path_up(self, frame: str) -> list[str]:
        path = [frame]
        seen = {frame}
        while path[-1] in self._parent:
            nxt = self._parent[path[-1]]
            if nxt in seen:
                break
            path.append(nxt)
            seen.add(nxt)
        return path

    def _edge(self, parent: str, child: str, t_ns: int | None) -> Mat:
        if (parent, child) in self._static:
            return self._static[(parent, child)]
        dyn = self._dynamic[(parent, child)]
        if t_ns is None:
            raise GraphError(f"{parent!r}->{child!r} varies with time; lookup needs t_ns")
        ts = dyn.t_ns
        if t_ns < ts[0] or t_ns > ts[-1]:
            raise GraphError(
                f"no pose {parent!r}->{child!r} at t_ns={t_ns}: known from {ts[0]} to {ts[-1]} (no extrapolation)"
            )
        i = bisect.bisect_left(ts, t_ns)
        if ts[i] == t_ns:
            return se3_from_pq(dyn.p[i], dyn.q_xyzw[i])
        t0, t1 = ts[i - 1], ts[i]
        a = (t_ns - t0) / (t1 - t0)
        p = (1.0 - a) * dyn.p[i - 1] + a * dyn.p[i]
        rots = Rotation.from_quat(np.stack([dyn.q_xyzw[i - 1], dyn.q_xyzw[i]]))
        R = Slerp([0.0, 1.0], rots)([a]).as_matrix()[0]
        return se3(R, p)

    def lookup(self, target: str, source: str, t_ns: int | None = None) -> Mat:
        """``T_target_source`` at ``t_ns`` (which static-only paths may omit)."""
        if target == source:
            return np.eye(4)
        up_s = self._path_up(source)
        up_t = self._path_up(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise GraphError(f"no transform between {target!r} and {source!r}: the frames are not connected")
        T_common_source = self._compose_up(up_s[: up_s.index(common) + 1], t_ns)
        T_common_target = self._compose_up(up_t[: up_t.index(common) + 1], t_ns)
        return inv_se3(T_common_target) @ T_common_source

    def _compose_up(self, chain: list[str], t_ns: int | None) -> Mat:
        """``T_last_first`` for a chain of frames from a frame up to one of its ancestors."""
        T = np.eye(4)
        for child, parent in itertools.pairwise(chain):
            T = self._edge(parent, child, t_ns) @ T
        return T
