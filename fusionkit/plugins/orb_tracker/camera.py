"""Camera models: pinhole with radial-tangential distortion, and equidistant (Kannala-Brandt) fisheye.

The tracker undistorts *keypoints*, never whole images: every keypoint is mapped to the pixel it would
have in an ideal pinhole camera with the same ``K``.  From there on all geometry (projection of map
points, epipolar checks, PnP) uses that ideal pinhole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.orb_tracker.config import CameraConfig

__all__ = ["CameraModel"]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class CameraModel:
    """``K`` (3x3) and the distortion of one camera; ``model`` is ``"pinhole"`` or ``"fisheye"``."""

    K: Arr
    model: str = "pinhole"
    distortion: Arr = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> CameraModel | None:
        """The model a configuration describes, or None when it has no intrinsics."""
        if cfg.intrinsics is None:
            return None
        fx, fy, cx, cy = cfg.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(K, cfg.model, np.asarray(cfg.distortion, dtype=float))

    @classmethod
    def from_calibration(cls, cam: object) -> CameraModel:
        """From a :class:`fusionkit.io.calibration.CameraModel` (EuRoC, Kalibr, KITTI readers)."""
        K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])  # type: ignore[attr-defined]
        dist_model = getattr(cam, "distortion_model", "none")
        coeffs = np.asarray(getattr(cam, "distortion", ()), dtype=float)
        if dist_model == "equidistant":
            return cls(K, "fisheye", coeffs)
        if dist_model == "radtan" and len(coeffs) > 5:
            raise ValueError(f"radtan with {len(coeffs)} coefficients is not supported (4 or 5)")
        return cls(K, "pinhole", coeffs if dist_model == "radtan" else np.zeros(0))

    def config(self) -> dict[str, object]:
        """The ``camera`` section of an orb_tracker configuration describing this model."""
        return {"model": self.model, "intrinsics": [self.fx, self.fy, float(self.K[0, 2]), float(self.K[1, 2])],
                "distortion": [float(x) for x in self.distortion]}

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def has_distortion(self) -> bool:
        return bool(self.distortion.size and np.any(self.distortion != 0.0))

    def undistort_px(self, px: Arr) -> Arr:
        """Raw pixel coordinates (N, 2) -> ideal pinhole pixel coordinates (N, 2) with the same ``K``."""
        px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(px) == 0:
            return px.copy()
        src = px.reshape(-1, 1, 2)
        if self.model == "fisheye":
            out = cv2.fisheye.undistortPoints(src, self.K, self.distortion.reshape(4, 1), P=self.K)
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)  # strong radial terms need it
            out = cv2.undistortPoints(src, self.K, self.distortion, None, None, self.K, crit)
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def distort_px(self, px_ideal: Arr) -> Arr:
        """Inverse of :meth:`undistort_px`: ideal pinhole pixels (N, 2) -> raw image pixels (N, 2)."""
        px_ideal = np.asarray(px_ideal, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(px_ideal) == 0:
            return px_ideal.copy()
        xn = self.normalized(px_ideal)
        pts = np.hstack([xn, np.ones((len(xn), 1))]).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.model == "fisheye":
            out = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.distortion.reshape(4, 1))[0]
        else:
            out = cv2.projectPoints(pts, zero, zero, self.K, self.distortion)[0]
        return np.asarray(out, dtype=np.float64).reshape(-1, 2)

    def normalized(self, px_ideal: Arr) -> Arr:
        """Ideal pixels (N, 2) -> normalized image coordinates (x/z, y/z)."""
        px_ideal = np.asarray(px_ideal, dtype=np.float64).reshape(-1, 2)
        return (px_ideal - self.K[:2, 2]) / np.array([self.K[0, 0], self.K[1, 1]])

    def project(self, X_c: Arr) -> tuple[Arr, NDArray[np.bool_]]:
        """Points in the camera frame (N, 3) -> ideal pixels (N, 2) and a mask of points in front."""
        X_c = np.asarray(X_c, dtype=np.float64).reshape(-1, 3)
        z = X_c[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = self.K[0, 0] * X_c[:, 0] / zs + self.K[0, 2]
        v = self.K[1, 1] * X_c[:, 1] / zs + self.K[1, 2]
        return np.stack([u, v], axis=1), front
