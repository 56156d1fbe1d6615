"""Vectorised unit-quaternion helpers (``quat_xyzw``, Hamilton product) for batches of samples.

``q`` arrays have shape ``(..., 4)`` ordered x, y, z, w; ``q`` rotates body vectors into the world
(``R_world_body``).  These exist because scipy's ``Rotation`` has no cumulative product, which the
batch integrator needs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]

__all__ = ["cross", "qcumprod", "qexp", "qmul", "qnormalize", "qrotate", "yaw_of"]


def qmul(a: F, b: F) -> F:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), broadcast over leading axes."""
    x1, y1, z1, w1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    x2, y2, z2, w2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[..., 1] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[..., 2] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    out[..., 3] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    return out


def cross(a: F, b: F) -> F:
    """``np.cross`` for (..., 3) arrays without its axis bookkeeping (a few times faster)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def qexp(rotvec: F) -> F:
    """Quaternions of rotation vectors (radians), exact also for tiny angles (no branch)."""
    angle = np.sqrt(np.einsum("...i,...i->...", rotvec, rotvec))
    s = 0.5 * np.sinc(angle / (2.0 * np.pi))  # sin(angle/2)/angle
    return np.concatenate([rotvec * s[..., None], np.cos(0.5 * angle)[..., None]], axis=-1)


def _left_matrices(q: F) -> F:
    """``L(q)`` with ``q * p == L(q) @ p`` for each quaternion (n, 4) -> (n, 4, 4)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    L = np.empty((len(q), 4, 4))
    L[:, 0, 0], L[:, 0, 1], L[:, 0, 2], L[:, 0, 3] = w, -z, y, x
    L[:, 1, 0], L[:, 1, 1], L[:, 1, 2], L[:, 1, 3] = z, w, -x, y
    L[:, 2, 0], L[:, 2, 1], L[:, 2, 2], L[:, 2, 3] = -y, x, w, z
    L[:, 3, 0], L[:, 3, 1], L[:, 3, 2], L[:, 3, 3] = -x, -y, -z, w
    return L


def qcumprod(q: F) -> F:
    """Inclusive prefix product ``q[0] * q[1] * ... * q[k]`` along axis 0 (Hillis-Steele scan).

    ``log2(n)`` batched 4x4 matrix products (of the left-multiplication matrices) instead of ``n``
    Python steps; the product is associative, so the order of the factors is kept exactly.  The
    quaternion of ``L(a) L(b)`` is its last column, ``a * b * identity``.
    """
    M = _left_matrices(np.asarray(q, dtype=float))
    n = len(M)
    s = 1
    while s < n:
        M[s:] = np.matmul(M[:-s], M[s:])
        s *= 2
    return np.array(M[:, :, 3])


def qnormalize(q: F) -> F:
    """Unit quaternions with ``w >= 0`` (one representative of each rotation)."""
    q = q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]
    return np.where(q[..., 3:4] < 0, -q, q)


def qrotate(q: F, v: F) -> F:
    """Rotate vectors ``v`` by unit quaternions ``q`` (``R(q) @ v``), broadcast over leading axes."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def yaw_of(q: F) -> F:
    """Heading (rad, about world z, ZYX convention) of ``R_world_body``."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.asarray(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
