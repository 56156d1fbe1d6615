"""Camera models and the ray-casting renderer.

:class:`fusionkit.io.calibration.CameraModel` (the one calibration readers give) is either a
pinhole camera with radial-tangential distortion or an equidistant fisheye (Kannala-Brandt
k1..k4); :func:`project_points` / :func:`unproject_pixels` are its vectorised numpy model and its
exact inverse.  Points are in the camera optical frame (x right, y down, z forward).

:class:`Renderer` casts one ray per pixel centre through the *inverse* of that model (so the
image is distorted exactly as the model says), intersects it with the scene, samples the
surface texture with a footprint-matched mip level, and then applies exposure: motion blur along
the exact image motion during the exposure, gain changes, glare, vignetting and pixel noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from fusionkit.io.calibration import CameraModel
from fusionkit.sim.scene import Hit

__all__ = ["Exposure", "Renderer", "euroc_cam0", "fisheye_cam0", "project_points", "unproject_pixels"]

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]


def _coeffs(cam: CameraModel, n: int) -> list[float]:
    return (list(cam.distortion) + [0.0] * n)[:n]


def _distort_radtan(cam: CameraModel, x: F64, y: F64) -> tuple[F64, F64]:
    if cam.distortion_model == "none":
        return x, y
    k1, k2, p1, p2, k3 = _coeffs(cam, 5)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def project_points(cam: CameraModel, X_cam: F64) -> F64:
    """Pixel coordinates (N, 2) of points (N, 3) in the optical frame (numpy, same model as OpenCV)."""
    X = np.asarray(X_cam, dtype=float).reshape(-1, 3)
    if cam.distortion_model == "equidistant":
        r = np.hypot(X[:, 0], X[:, 1])
        th = np.arctan2(r, X[:, 2])
        k1, k2, k3, k4 = _coeffs(cam, 4)
        thd = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0 / np.maximum(X[:, 2], 1e-12))
        xd, yd = X[:, 0] * s, X[:, 1] * s
    else:
        xd, yd = _distort_radtan(cam, X[:, 0] / X[:, 2], X[:, 1] / X[:, 2])
    return np.stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], axis=1)


def unproject_pixels(cam: CameraModel, uv: F64) -> F64:
    """Unit rays (N, 3) in the optical frame through pixel coordinates (N, 2): the exact inverse."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    xd = (uv[:, 0] - cam.cx) / cam.fx
    yd = (uv[:, 1] - cam.cy) / cam.fy
    if cam.distortion_model == "equidistant":
        k1, k2, k3, k4 = _coeffs(cam, 4)
        thd = np.hypot(xd, yd)
        th = thd.copy()
        for _ in range(30):  # Newton on theta_d(theta) = thd
            f = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8) - thd
            df = 1 + 3 * k1 * th**2 + 5 * k2 * th**4 + 7 * k3 * th**6 + 9 * k4 * th**8
            th = th - f / df
            if float(np.max(np.abs(f), initial=0.0)) < 1e-12:
                break
        s = np.where(thd > 1e-12, np.sin(th) / np.maximum(thd, 1e-12), 1.0)
        rays = np.stack([xd * s, yd * s, np.cos(th)], axis=1)
    else:
        x, y = xd.copy(), yd.copy()
        for _ in range(50):  # Gauss-Newton on distort(x, y) = (xd, yd), Jacobian by differences
            ex, ey = _distort_radtan(cam, x, y)
            rx, ry = ex - xd, ey - yd
            if max(float(np.max(np.abs(rx), initial=0.0)), float(np.max(np.abs(ry), initial=0.0))) < 1e-12:
                break
            h = 1e-7
            ax, ay = _distort_radtan(cam, x + h, y)
            bx, by = _distort_radtan(cam, x, y + h)
            j11, j21 = (ax - ex) / h, (ay - ey) / h
            j12, j22 = (bx - ex) / h, (by - ey) / h
            det = j11 * j22 - j12 * j21
            x = x - (j22 * rx - j12 * ry) / det
            y = y - (-j21 * rx + j11 * ry) / det
        rays = np.stack([x, y, np.ones_like(x)], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def euroc_cam0(width: int = 752, height: int = 480, rate_hz: float = 20.0,
               T_body_cam: F64 | None = None) -> CameraModel:
    """The EuRoC MAV cam0 calibration (MT9V034, 752 x 480), scaled when the size differs."""
    sx, sy = width / 752.0, height / 480.0
    return CameraModel("cam0", width, height, 458.654 * sx, 457.296 * sy, 367.215 * sx, 248.375 * sy,
                       "radtan", (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05), rate_hz, T_body_cam)


def fisheye_cam0(width: int = 752, height: int = 480, rate_hz: float = 20.0,
                 T_body_cam: F64 | None = None) -> CameraModel:
    """An equidistant fisheye (Kannala-Brandt k1..k4) of about 150 degrees across the diagonal."""
    f = 0.45 * width
    return CameraModel("cam0", width, height, f, f, width / 2 - 0.5, height / 2 - 0.5, "equidistant",
                       (-0.012, 0.004, -0.001, 0.0002), rate_hz, T_body_cam)


@dataclass(frozen=True)
class Exposure:
    """How a frame is exposed (the fields of :class:`fusionkit.sim.config.CameraSim` with units).

    ``blur_samples`` is the least number of warped copies averaged for motion blur (more are used when
    the image moves further); ``supersample`` k casts k x k rays per pixel and averages them.
    """

    exposure_s: float = 0.008
    blur_samples: int = 4
    noise_sigma: float = 2.0
    gain_variation: float = 0.0
    gain_period_s: float = 7.0
    glare: float = 0.0
    vignetting: float = 0.25
    supersample: int = 1


class SceneLike(Protocol):
    """What the renderer and the LIDAR need of a scene (:class:`RoomScene`, :class:`TrailScene`)."""

    def intersect(self, origin: F64, D: F32, max_range_m: float | None = None) -> Hit: ...

    def shade(self, hit: Hit, footprint_m: F32) -> F32: ...


@dataclass
class Renderer:
    """Renders 8-bit grey images of ``scene`` through ``camera`` from world poses of the optical frame."""

    scene: SceneLike
    camera: CameraModel
    exposure: Exposure = field(default_factory=Exposure)
    light_world: tuple[float, float, float] | None = (0.0, 0.0, 2.9)

    def __post_init__(self) -> None:
        c = self.camera
        u, v = np.meshgrid(np.arange(c.width, dtype=float), np.arange(c.height, dtype=float))
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        rays = unproject_pixels(c, uv)
        self.rays_cam = rays.astype(np.float32)
        self._rays_T = np.ascontiguousarray(self.rays_cam.T)  # (3, N): each component contiguous
        self._grid = np.meshgrid(np.arange(c.width, dtype=np.float32), np.arange(c.height, dtype=np.float32))
        # the blur's image motion is smooth: computed on a coarse grid of pixels and interpolated
        self._step = 4
        self._coarse = (slice(None, None, self._step), slice(None, None, self._step))
        # angle one pixel spans along each ray (from the neighbour one column over)
        nb = unproject_pixels(c, uv + np.array([1.0, 0.0]))
        self.pixel_angle = np.arccos(np.clip(np.sum(rays * nb, axis=1), -1, 1)).astype(np.float32)
        r2 = ((u - c.width / 2) ** 2 + (v - c.height / 2) ** 2) / ((c.width / 2) ** 2 + (c.height / 2) ** 2)
        self.vignette = (1.0 - self.exposure.vignetting * r2.ravel()).astype(np.float32)
        # k x k rays spread evenly over each pixel's square, averaged (a box filter: area sampling)
        k = max(1, int(self.exposure.supersample))
        self._sub_rays_T: F32 | None = None
        if k > 1:
            off = (np.arange(k) + 0.5) / k - 0.5
            subs = [unproject_pixels(c, uv + np.array([dx, dy])) for dy in off for dx in off]
            self._sub_rays_T = np.ascontiguousarray(np.concatenate(subs).T.astype(np.float32))
            self._sub_angle = np.tile(self.pixel_angle / np.float32(k), k * k)
        # the coarse grid's own rays, for the image motion of the blur
        self._coarse_rays_T = np.ascontiguousarray(
            self.rays_cam.reshape(c.height, c.width, 3)[self._coarse].reshape(-1, 3).T)

    def geometry(self, T_world_cam: F64) -> tuple[Hit, F32]:
        """The hit of every pixel ray, and the world rays (N, 3), for the optical-frame pose given."""
        return self._cast(T_world_cam, self._rays_T)

    def _cast(self, T_world_cam: F64, r: F32) -> tuple[Hit, F32]:
        R = np.asarray(T_world_cam[:3, :3], np.float32)
        # three explicit rows (no BLAS call: its threads only get in the way here); columns contiguous
        D = np.stack([R[i, 0] * r[0] + R[i, 1] * r[1] + R[i, 2] * r[2] for i in range(3)]).T
        hit = self.scene.intersect(np.asarray(T_world_cam[:3, 3], float), D)
        return hit, D

    def render(self, T_world_cam: F64, *, T_world_cam_end: F64 | None = None, t_s: float = 0.0,
               rng: np.random.Generator | None = None) -> NDArray[np.uint8]:
        """One image.  ``T_world_cam_end`` is the pose at the end of the exposure (for motion blur,
        the middle pose being ``T_world_cam``); ``t_s`` drives gain changes; ``rng`` adds noise."""
        c = self.camera
        ex = self.exposure
        if self._sub_rays_T is None:
            hit, _ = self.geometry(T_world_cam)
            foot = hit.t_m * self.pixel_angle / np.maximum(hit.cos_incidence, np.float32(0.15))
            g = self.scene.shade(hit, foot)
        else:
            hit, _ = self._cast(T_world_cam, self._sub_rays_T)
            foot = hit.t_m * self._sub_angle / np.maximum(hit.cos_incidence, np.float32(0.15))
            g = self.scene.shade(hit, foot).reshape(-1, c.width * c.height).mean(axis=0)
        g *= self.vignette
        img = g.reshape(c.height, c.width)
        if T_world_cam_end is not None and ex.blur_samples > 1:
            img = self._blur(img, T_world_cam, T_world_cam_end)
        gain = 1.0 + ex.gain_variation * np.sin(2 * np.pi * t_s / ex.gain_period_s)
        img = img * np.float32(gain)
        if ex.glare > 0 and self.light_world is not None:
            img = self._glare(img, T_world_cam)
        if rng is not None and ex.noise_sigma > 0:
            img = img + rng.normal(0.0, ex.noise_sigma, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _blur(self, img: F32, T0: F64, T1: F64) -> F32:
        """Average of the image warped along each pixel's motion from mid-exposure to its ends."""
        c = self.camera
        h, w = c.height, c.width
        hit, Dc = self._cast(T0, self._coarse_rays_T)
        t = np.where(np.isfinite(hit.t_m), hit.t_m, np.float32(1e3))
        Xw = T0[:3, 3] + t[:, None].astype(float) * Dc
        # where each (coarse) pixel's point is seen at the end of the exposure
        Xc = (Xw - T1[:3, 3]) @ T1[:3, :3]
        front = Xc[:, 2] > 0.05
        uv1 = np.full((len(Xc), 2), np.nan)
        uv1[front] = project_points(c, Xc[front])
        u0, v0 = self._grid
        cu, cv = u0[self._coarse], v0[self._coarse]
        du = np.nan_to_num(uv1[:, 0].reshape(cu.shape) - cu).astype(np.float32)
        dv = np.nan_to_num(uv1[:, 1].reshape(cu.shape) - cv).astype(np.float32)
        if max(float(np.abs(du).max()), float(np.abs(dv).max())) < 0.2:
            return img  # less than a fifth of a pixel of motion: no visible blur
        du = np.asarray(cv2.resize(du, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)
        dv = np.asarray(cv2.resize(dv, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)
        # enough warped copies that neighbours are at most ~1.5 px apart (no ghost edges), at most 48
        span = 2.0 * max(float(np.abs(du).max()), float(np.abs(dv).max()))
        n = int(min(48, max(self.exposure.blur_samples, np.ceil(span / 1.5))))
        acc = np.zeros_like(img)
        for k in range(n):
            # the exposure runs from the mirror of the end pose (-1) through the middle (0) to the end (+1)
            s = np.float32(2.0 * ((k + 0.5) / n - 0.5))
            acc += cv2.remap(img, u0 + s * du, v0 + s * dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return acc / np.float32(n)

    def _glare(self, img: F32, T_world_cam: F64) -> F32:
        assert self.light_world is not None
        c = self.camera
        p = np.asarray(self.light_world) - T_world_cam[:3, 3]
        Xc = T_world_cam[:3, :3].T @ p
        if Xc[2] <= 0.1:
            return img
        uv = project_points(c, Xc[None])[0]
        u, v = self._grid
        r2 = ((u - uv[0]) ** 2 + (v - uv[1]) ** 2) / np.float32((0.25 * c.width) ** 2)
        return img + np.float32(255 * self.exposure.glare) * np.exp(-r2)
