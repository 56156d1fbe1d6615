"""The display (or camera) model the HUD draws through: pinhole intrinsics, OpenCV radial-tangential
distortion, image size, and the view frustum that culling uses.

Points are given in the display's optical frame (x right, y down, z forward, metres).  The
projection is written out here (vectorised numpy); tests compare it with ``cv2.projectPoints``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fusionkit.errors import ConfigError

__all__ = ["DisplayModel"]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class DisplayModel:
    """A pinhole display ``width_px`` x ``height_px`` with focal lengths and principal point in pixels.

    ``dist_coeffs`` are OpenCV's ``(k1, k2, p1, p2[, k3])``.  ``near_m`` is the closest distance drawn.
    ``cull_margin`` widens the culling frustum (a fraction of the half field of view), so that
    distortion and marker size never cut something that is still partly on screen.
    """

    width_px: int
    height_px: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist_coeffs: tuple[float, ...] = ()
    near_m: float = 0.1
    cull_margin: float = 0.1
    _planes: Arr = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0 or self.fx <= 0 or self.fy <= 0:
            raise ConfigError(f"display model: expected positive size and focal lengths, got "
                              f"{self.width_px}x{self.height_px} px, fx={self.fx}, fy={self.fy}")
        if len(self.dist_coeffs) not in (0, 4, 5):
            raise ConfigError(f"display model: dist_coeffs must have 4 or 5 values (k1, k2, p1, p2[, k3]), "
                              f"got {len(self.dist_coeffs)}")
        object.__setattr__(self, "_planes", self._side_planes())

    @staticmethod
    def from_fov(width_px: int, height_px: int, hfov_deg: float, **kw: float) -> DisplayModel:
        """A distortion-free display with square pixels and horizontal field of view ``hfov_deg``."""
        f = 0.5 * width_px / np.tan(np.radians(hfov_deg) / 2.0)
        return DisplayModel(width_px, height_px, f, f, width_px / 2.0, height_px / 2.0, **kw)  # type: ignore[arg-type]

    @property
    def K(self) -> Arr:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def focal_px(self) -> float:
        return float(max(self.fx, self.fy))

    def _side_planes(self) -> Arr:
        """Unit inward normals (4, 3) of the four side planes through the optical centre."""
        m = self.cull_margin
        xl = -self.cx / self.fx
        xr = (self.width_px - self.cx) / self.fx
        yt = -self.cy / self.fy
        yb = (self.height_px - self.cy) / self.fy
        xl, xr = xl - m * (xr - xl) / 2.0, xr + m * (xr - xl) / 2.0
        yt, yb = yt - m * (yb - yt) / 2.0, yb + m * (yb - yt) / 2.0
        n = np.array([[1.0, 0.0, -xl], [-1.0, 0.0, xr], [0.0, 1.0, -yt], [0.0, -1.0, yb]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def spheres_in_frustum(self, centers_opt: Arr, radius: ArrayLike) -> NDArray[np.bool_]:
        """Which spheres (centres in the optical frame) touch the frustum beyond ``near_m``."""
        r = np.asarray(radius, dtype=float)
        keep = centers_opt[:, 2] + r >= self.near_m
        d = centers_opt @ self._planes.T
        keep &= (d >= -r[:, None] if r.ndim else d >= -r).all(axis=1)
        return keep

    def project(self, points_opt: ArrayLike) -> Arr:
        """Pixel coordinates (N, 2) of points (N, 3) in the optical frame (z > 0 assumed)."""
        P = np.asarray(points_opt, dtype=float).reshape(-1, 3)
        x = P[:, 0] / P[:, 2]
        y = P[:, 1] / P[:, 2]
        if self.dist_coeffs:
            x, y = self._distort(x, y)
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=1)

    def _distort(self, x: Arr, y: Arr) -> tuple[Arr, Arr]:
        # OpenCV's radial-tangential model: x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
        k1, k2, p1, p2 = self.dist_coeffs[:4]
        k3 = self.dist_coeffs[4] if len(self.dist_coeffs) > 4 else 0.0
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return xd, yd

    def in_image(self, uv: Arr, margin_px: ArrayLike = 0.0) -> NDArray[np.bool_]:
        """Which pixels (N, 2) lie on the image, widened by ``margin_px`` (scalar or per point)."""
        m = np.asarray(margin_px, dtype=float)
        return ((uv[:, 0] >= -m) & (uv[:, 0] < self.width_px + m)
                & (uv[:, 1] >= -m) & (uv[:, 1] < self.height_px + m))
