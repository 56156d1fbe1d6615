"""ORB extraction over a scale pyramid, bucketed on a grid so features spread over the whole image."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from operator import attrgetter

import cv2
import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.orb_tracker.camera import CameraModel

__all__ = ["Features", "LatticeUndistortion", "OrbExtractor", "bucket_keypoints", "hamming", "lattice_undistortion",
           "to_grey"]

_RESPONSE, _OCTAVE, _ANGLE = attrgetter("response"), attrgetter("octave"), attrgetter("angle")


@dataclass
class Features:
    """The keypoints of one image: raw and undistorted pixels, pyramid octave, ORB descriptors."""

    px: NDArray[np.float64]  # (N, 2) raw image pixels
    un: NDArray[np.float64]  # (N, 2) ideal pinhole pixels (see camera.py)
    octave: NDArray[np.int32]  # (N,)
    response: NDArray[np.float32]  # (N,)
    desc: NDArray[np.uint8]  # (N, 32)
    angle: NDArray[np.float32] | None = None  # (N,) keypoint orientation, degrees

    def __len__(self) -> int:
        return len(self.px)

    def extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((min x, min y), (max x, max y)) of the ideal pixels ``un``, computed once."""
        ext = getattr(self, "_extent", None)
        if ext is None:
            x, y = self.un[:, 0], self.un[:, 1]
            ext = ((float(x.min()), float(y.min())), (float(x.max()), float(y.max())))
            self._extent = ext
        return ext

    @classmethod
    def empty(cls) -> Features:
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int32), np.zeros(0, np.float32),
                   np.zeros((0, 32), np.uint8))


def to_grey(image: NDArray[np.generic]) -> NDArray[np.uint8]:
    """An 8-bit single-channel view of a decoded image (grey, BGR or BGRA; 16-bit scaled down)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    return np.ascontiguousarray(img)


def hamming(a: NDArray[np.uint8], b: NDArray[np.uint8]) -> NDArray[np.int64]:
    """Hamming distances between ORB descriptors of broadcastable shapes (..., 32) -> (...)."""
    x = np.bitwise_xor(np.ascontiguousarray(a).view(np.uint64), np.ascontiguousarray(b).view(np.uint64))
    c = np.bitwise_count(x)
    return c[..., 0].astype(np.int64) + c[..., 1] + c[..., 2] + c[..., 3]


def bucket_keypoints(xy: NDArray[np.float64], response: NDArray[np.float32], n_keep: int, width: int,
                     height: int, cols: int, rows: int) -> NDArray[np.intp]:
    """Indices of at most ``n_keep`` keypoints: the strongest of each grid cell first, then the rest.

    Each of the ``cols x rows`` cells keeps up to ``ceil(n_keep / cells)`` of its strongest corners;
    what is left of the budget goes to the strongest remaining corners anywhere.
    """
    n = len(xy)
    if n <= n_keep:
        return np.arange(n)
    cx = np.clip((xy[:, 0] * cols / max(width, 1)).astype(np.int64), 0, cols - 1)
    cy = np.clip((xy[:, 1] * rows / max(height, 1)).astype(np.int64), 0, rows - 1)
    cell = cy * cols + cx
    strongest = np.argsort(-response, kind="stable")  # strongest first, equal ones by index
    rank = np.empty(n, dtype=np.int64)
    rank[strongest] = np.arange(n)
    order = np.argsort(cell * n + rank)  # by cell, strongest first (the keys are unique)
    per_cell = np.bincount(cell, minlength=cols * rows)
    first = np.cumsum(per_cell) - per_cell
    quota = -(-n_keep // (cols * rows))
    take = order[np.arange(n) - first[cell[order]] < quota]
    if len(take) > n_keep:
        take = take[np.argsort(-response[take], kind="stable")[:n_keep]]
    elif len(take) < n_keep:
        taken = np.zeros(n, dtype=bool)
        taken[take] = True
        rest = strongest[~taken[strongest]][: n_keep - len(take)]
        take = np.concatenate([take, rest])
    return np.sort(take)


class LatticeUndistortion:
    """:meth:`CameraModel.undistort_px` of every position an ORB keypoint can take, computed once.

    cv2's ORB puts a keypoint of pyramid level ``L`` at ``float32(i) * s_L`` (``i`` an integer pixel of
    that level, ``s_L = float32(scale_factor ** L)`` with the factor as a float32), so the raw positions
    form one lattice per level.  The ideal pixels of all lattice points are computed by the camera model
    at once (about 1.1 M points, 18 MB, half a second for a 752 x 480 image with 8 levels) and looked up
    afterwards.  A lookup is used only where the keypoint's position equals its lattice point exactly, and
    the camera model undistorts each point on its own, so the result is bit for bit the camera model's;
    any other position is undistorted by the camera model there and then.
    """

    def __init__(self, camera: CameraModel, width: int, height: int, scale_factor: float, n_levels: int) -> None:
        f = float(np.float32(scale_factor))
        self.scale = np.array([np.float32(f**level) for level in range(n_levels)], dtype=np.float32)
        self.camera = camera
        self.nx = np.zeros(n_levels, dtype=np.int64)
        self.ny = np.zeros(n_levels, dtype=np.int64)
        self.base = np.zeros(n_levels, dtype=np.int64)
        raw = []
        start = 0
        for level, s in enumerate(self.scale.tolist()):
            nx, ny = int(np.ceil(width / s)) + 2, int(np.ceil(height / s)) + 2
            i = np.arange(nx, dtype=np.float32) * self.scale[level]
            j = np.arange(ny, dtype=np.float32) * self.scale[level]
            xx, yy = np.meshgrid(i.astype(np.float64), j.astype(np.float64))
            raw.append(np.stack([xx.ravel(), yy.ravel()], axis=1))
            self.nx[level], self.ny[level], self.base[level] = nx, ny, start
            start += nx * ny
        self.ideal = camera.undistort_px(np.concatenate(raw))

    def undistort(self, px: NDArray[np.float64], octave: NDArray[np.int32]) -> NDArray[np.float64]:
        """Ideal pixels of keypoints at raw pixels ``px`` (N, 2) found on pyramid levels ``octave`` (N,)."""
        level = np.minimum(octave, len(self.scale) - 1)
        s = self.scale[level]
        i = np.rint(px[:, 0] / s).astype(np.int64)
        j = np.rint(px[:, 1] / s).astype(np.int64)
        nx, ny = self.nx[level], self.ny[level]
        on = ((level == octave) & (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
              & (i.astype(np.float32) * s == px[:, 0]) & (j.astype(np.float32) * s == px[:, 1]))
        out = np.take(self.ideal, np.where(on, self.base[level] + j * nx + i, 0), axis=0)
        if not on.all():
            off = np.flatnonzero(~on)
            out[off] = self.camera.undistort_px(px[off])
        return out


_LATTICES: dict[tuple[object, ...], LatticeUndistortion] = {}
_LATTICES_LOCK = threading.Lock()


def lattice_undistortion(camera: CameraModel, width: int, height: int, scale_factor: float,
                         n_levels: int) -> LatticeUndistortion:
    """The :class:`LatticeUndistortion` of a camera, image size and pyramid, made once per process (the
    last two kept)."""
    key = (camera.model, camera.K.tobytes(), camera.distortion.tobytes(), width, height, float(scale_factor),
           n_levels)
    with _LATTICES_LOCK:
        lattice = _LATTICES.get(key)
        if lattice is None:
            lattice = LatticeUndistortion(camera, width, height, scale_factor, n_levels)
            while len(_LATTICES) >= 2:
                _LATTICES.pop(next(iter(_LATTICES)))
            _LATTICES[key] = lattice
        return lattice


class OrbExtractor:
    """ORB corners over an image pyramid (cv2), spread by grid bucketing, with descriptors."""

    def __init__(self, n_features: int = 1000, scale_factor: float = 1.2, n_levels: int = 8,
                 fast_threshold: int = 20, grid_cols: int = 16, grid_rows: int = 8,
                 oversample: float = 1.2, min_fast_threshold: int = 7) -> None:
        self.n_features = n_features
        self.scale_factor = scale_factor
        self.n_levels = n_levels
        self.grid = (grid_cols, grid_rows)
        self.orb = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=int(n_features * oversample), scaleFactor=scale_factor, nlevels=n_levels,
            fastThreshold=fast_threshold, edgeThreshold=19, patchSize=31)
        # low-texture frames: a second pass with a lower FAST threshold (ORB-SLAM's minThFAST)
        self.orb_low = cv2.ORB_create(  # type: ignore[attr-defined]
            nfeatures=int(n_features * oversample), scaleFactor=scale_factor, nlevels=n_levels,
            fastThreshold=min(min_fast_threshold, fast_threshold), edgeThreshold=19, patchSize=31)
        #: sigma^2 of a keypoint's position at each octave (pixels^2): scale^(2 * octave)
        self.level_sigma2: NDArray[np.float64] = np.asarray(scale_factor ** (2.0 * np.arange(n_levels)),
                                                            dtype=np.float64)

    def _undistort(self, camera: CameraModel, width: int, height: int) -> LatticeUndistortion:
        return lattice_undistortion(camera, width, height, self.scale_factor, self.n_levels)

    def extract(self, grey: NDArray[np.uint8], camera: CameraModel | None = None) -> Features:
        """Detect, bucket, describe and undistort the keypoints of a grey image."""
        # one pass over the pyramid (detect + describe), a little oversampled; the grid then keeps the
        # strongest corners of every cell (describing a few extra corners is cheaper than a second pass)
        kps, desc = self.orb.detectAndCompute(grey, None)
        if len(kps) < self.n_features // 2:
            kps, desc = self.orb_low.detectAndCompute(grey, None)
        if desc is None or not kps:
            return Features.empty()
        xy = cv2.KeyPoint_convert(kps).astype(np.float64)  # type: ignore[attr-defined]
        n = len(kps)
        # the attributes of every keypoint by C-level getters (no Python frame per keypoint), then kept ones
        resp = np.fromiter(map(_RESPONSE, kps), dtype=np.float32, count=n)
        h, w = grey.shape[:2]
        keep = bucket_keypoints(xy, resp, self.n_features, w, h, *self.grid)
        desc = desc[keep]
        px = xy[keep]
        octave = np.fromiter(map(_OCTAVE, kps), dtype=np.int32, count=n)[keep] & 0xFF
        resp = resp[keep]
        angle = np.fromiter(map(_ANGLE, kps), dtype=np.float32, count=n)[keep]
        if camera is None:
            un = px.copy()
        elif not camera.has_distortion:
            un = camera.undistort_px(px)
        else:
            un = self._undistort(camera, w, h).undistort(px, octave)
        return Features(px, un, octave, resp, np.ascontiguousarray(desc, dtype=np.uint8), angle)
