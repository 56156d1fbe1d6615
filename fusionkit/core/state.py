"""Named state blocks and their layout in the error-state covariance.

A filter's state is a list of named *blocks*.  Each block has a nominal value (an ambient
representation: a vector, a rotation matrix, a pose) and a *tangent* of ``size`` dimensions in which
the filter keeps its covariance.  Two operations tie them together:

* ``boxplus(x, dx)``: move the value ``x`` by the tangent step ``dx`` (``x ⊞ dx``);
* ``residual(x1, x0)``: the tangent step from ``x0`` to ``x1`` (``x1 ⊟ x0``), so that
  ``residual(boxplus(x, dx), x) == dx`` for small ``dx``.

Conventions: rotations are perturbed on the right (local frame), ``R ⊞ dθ = R exp(dθ)`` and
``R1 ⊟ R0 = log(R0^T R1)``; a pose block holds ``(p, R)`` and is perturbed as ``(p + dp, R exp(dθ))``
with the tangent ordered ``(dp, dθ)``.

:class:`StateLayout` places blocks one after the other in the tangent vector; ``layout.slice(name)``
is where a block's rows and columns are in ``P``.  :class:`State` holds one value per block.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Block",
    "BlockKind",
    "State",
    "StateLayout",
    "exp_so3_fast",
    "imu_state_layout",
    "log_so3_fast",
]

F = NDArray[np.float64]

BlockKind = Literal["vector", "so3", "pose"]


_EYE3 = np.eye(3)


def exp_so3_fast(w: F) -> F:
    """Rodrigues' formula, ``I + a K + b K²`` with ``K = [w]×`` and ``K² = w wᵀ - |w|² I``, in Python
    floats and one array construction (for hot loops: far fewer numpy calls than the matrix form)."""
    x, y, z = (w.tolist() if isinstance(w, np.ndarray) else (float(w[0]), float(w[1]), float(w[2])))
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        theta = math.sqrt(theta2)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    return _i_ak_bk2(1.0, a, b, x, y, z)


def _i_ak_bk2(d: float, a: float, b: float, x: float, y: float, z: float) -> F:
    """``d I + a K + b K²`` for ``K = [(x, y, z)]×`` (``K² = w wᵀ - |w|² I``), built from floats."""
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    ax, ay, az = a * x, a * y, a * z
    xx, yy, zz = x * x, y * y, z * z
    return np.array(((d - b * (yy + zz), bxy - az, bxz + ay),
                     (bxy + az, d - b * (xx + zz), byz - ax),
                     (bxz - ay, byz + ax, d - b * (xx + yy))))


def log_so3_fast(R: F) -> F:
    """Rotation vector of ``R`` (radians), safe near 0 and pi; a numpy-light version for hot loops."""
    rows = R.tolist() if isinstance(R, np.ndarray) else np.asarray(R, dtype=float).tolist()
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rows
    c = min(1.0, max(-1.0, (r00 + r11 + r22 - 1.0) * 0.5))
    theta = math.acos(c)
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
    if theta < 1e-6:
        return np.array((0.5 * wx, 0.5 * wy, 0.5 * wz))
    if theta > np.pi - 1e-4:
        # near pi: the axis from the symmetric part
        R = np.asarray(R, dtype=float)
        w = np.array((wx, wy, wz))
        B = 0.5 * (R + R.T) - c * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.linalg.norm(B[:, k])
        if axis @ w < 0:
            axis = -axis
        return theta * axis
    f = theta / (2.0 * math.sin(theta))
    return np.array((f * wx, f * wy, f * wz))


@dataclass(frozen=True)
class Block:
    """One named block: ``kind`` says how it is stored and perturbed; ``dim`` is a vector's length."""

    name: str
    kind: BlockKind = "vector"
    dim: int = 3
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind == "vector" and self.dim < 1:
            raise ValueError(f"block {self.name!r}: a vector block needs dim >= 1, got {self.dim}")

    @property
    def size(self) -> int:
        """Tangent (error-state) dimension."""
        if self.kind == "so3":
            return 3
        if self.kind == "pose":
            return 6
        return self.dim

    def identity(self) -> Any:
        """The block's neutral value (zeros, the identity rotation, the identity pose)."""
        if self.kind == "so3":
            return np.eye(3)
        if self.kind == "pose":
            return (np.zeros(3), np.eye(3))
        return np.zeros(self.dim)

    def boxplus(self, x: Any, dx: F) -> Any:
        """``x ⊞ dx``."""
        if self.kind == "so3":
            return x @ exp_so3_fast(dx)
        if self.kind == "pose":
            p, R = x
            return (p + dx[:3], R @ exp_so3_fast(dx[3:6]))
        return x + dx

    def residual(self, x1: Any, x0: Any) -> F:
        """``x1 ⊟ x0``: the tangent step that takes ``x0`` to ``x1``."""
        if self.kind == "so3":
            return log_so3_fast(x0.T @ x1)
        if self.kind == "pose":
            return np.concatenate([x1[0] - x0[0], log_so3_fast(x0[1].T @ x1[1])])
        return np.asarray(x1 - x0, dtype=float)

    def copy(self, x: Any) -> Any:
        if self.kind == "pose":
            return (x[0].copy(), x[1].copy())
        return np.array(x, dtype=float, copy=True)

    def check(self, x: Any) -> Any:
        """``x`` as this block stores it, or a ValueError saying what was expected."""
        if self.kind == "pose":
            p, R = x
            return (self._vec(p, 3), self._rot(R))
        if self.kind == "so3":
            return self._rot(x)
        return self._vec(x, self.dim)

    def _vec(self, x: ArrayLike, n: int) -> F:
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.shape != (n,):
            raise ValueError(f"block {self.name!r}: expected {n} values, got {a.size}")
        return a

    def _rot(self, R: ArrayLike) -> F:
        M = np.asarray(R, dtype=float)
        if M.shape != (3, 3) or not np.allclose(M.T @ M, np.eye(3), atol=1e-6) or np.linalg.det(M) < 0:
            raise ValueError(f"block {self.name!r}: expected a 3x3 rotation matrix")
        return M


class StateLayout:
    """Blocks in order; each block's slice of the tangent vector and of the covariance."""

    def __init__(self, blocks: Iterable[Block]) -> None:
        self.blocks: tuple[Block, ...] = tuple(blocks)
        self._by_name: dict[str, Block] = {}
        self._slices: dict[str, slice] = {}
        i = 0
        for b in self.blocks:
            if b.name in self._by_name:
                raise ValueError(f"state block {b.name!r} appears twice")
            self._by_name[b.name] = b
            self._slices[b.name] = slice(i, i + b.size)
            i += b.size
        self.size = i
        #: (name, kind, start, stop) per block, for the hot loops of ⊞ and ⊟
        self.spans: tuple[tuple[str, BlockKind, int, int], ...] = tuple(
            (b.name, b.kind, self._slices[b.name].start, self._slices[b.name].stop) for b in self.blocks)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[Block]:
        return iter(self.blocks)

    def block(self, name: str) -> Block:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no state block {name!r}; the layout has {', '.join(self._by_name)}") from None

    def slice(self, name: str) -> slice:
        """Where block ``name`` sits in the tangent vector (and in P's rows and columns)."""
        self.block(name)
        return self._slices[name]

    def indices(self, names: Iterable[str]) -> NDArray[np.intp]:
        """The tangent indices of several blocks, in the order given."""
        return np.concatenate([np.arange(self.size)[self.slice(n)] for n in names])

    def extended(self, blocks: Iterable[Block]) -> StateLayout:
        """This layout with more blocks appended (a plugin adding its own)."""
        return StateLayout([*self.blocks, *blocks])

    def names(self) -> list[str]:
        return [b.name for b in self.blocks]


class State:
    """One value per block of a layout; ``state["v"]`` reads, ``state["v"] = ...`` writes (checked)."""

    __slots__ = ("layout", "values")

    def __init__(self, layout: StateLayout, values: Mapping[str, Any] | None = None) -> None:
        self.layout = layout
        self.values: dict[str, Any] = {b.name: b.identity() for b in layout}
        for name, v in (values or {}).items():
            self[name] = v

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def __setitem__(self, name: str, value: Any) -> None:
        self.values[name] = self.layout.block(name).check(value)

    def copy(self) -> State:
        out = State.__new__(State)
        out.layout = self.layout
        out.values = {b.name: b.copy(self.values[b.name]) for b in self.layout}
        return out

    def boxplus(self, dx: ArrayLike) -> State:
        """``self ⊞ dx`` for a whole tangent vector."""
        d = np.asarray(dx, dtype=float)
        if d.shape != (self.layout.size,):
            raise ValueError(f"tangent step has shape {d.shape}, expected ({self.layout.size},)")
        out = State.__new__(State)
        out.layout = self.layout
        vals = self.values
        new: dict[str, Any] = {}
        for name, kind, i, j in self.layout.spans:
            x = vals[name]
            if kind == "vector":
                new[name] = x + d[i:j]
            elif kind == "so3":
                new[name] = x.dot(exp_so3_fast(d[i:j]))
            else:
                new[name] = (x[0] + d[i:i + 3], x[1].dot(exp_so3_fast(d[i + 3:j])))
        out.values = new
        return out

    def residual(self, other: State) -> F:
        """``self ⊟ other`` as one tangent vector."""
        return np.concatenate([b.residual(self.values[b.name], other.values[b.name]) for b in self.layout])


def imu_state_layout(n_visual_maps: int = 1, extra: Iterable[Block] = ()) -> StateLayout:
    """The inertial navigation state with visual scale and visual-map frames.

    Blocks: ``p`` (position of the IMU in the world, m), ``v`` (velocity in the world, m/s), ``R``
    (``R_world_imu``), ``ba`` (accelerometer bias, m/s^2), ``bg`` (gyro bias, rad/s), ``scale``
    (visual units per metre: a monocular tracker's displacement is ``scale`` times the metric one), and
    ``vmap<i>``: the pose ``T_world_vmap<i>`` of each visual map's frame.  ``extra`` blocks follow.
    """
    blocks = [
        Block("p", "vector", 3, "position of the IMU in the world, m"),
        Block("v", "vector", 3, "velocity of the IMU in the world, m/s"),
        Block("R", "so3", description="R_world_imu"),
        Block("ba", "vector", 3, "accelerometer bias, m/s^2"),
        Block("bg", "vector", 3, "gyro bias, rad/s"),
        Block("scale", "vector", 1, "visual units per metre"),
    ]
    blocks += [Block(f"vmap{i}", "pose", description=f"T_world_vmap{i}") for i in range(n_visual_maps)]
    return StateLayout([*blocks, *extra])
