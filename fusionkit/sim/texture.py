"""Procedural, photo-like textures sampled by surface coordinate (metres).

The texture is a *dead-leaves* image: opaque random shapes (discs, boxes, ellipses, strokes) of
random grey level, drawn from large to small over a multi-octave value-noise background.  Such
images have the scale-invariant statistics of natural photographs (the forest images projected
on the walls in the 2016 study), so they carry corners at every scale.  The atlas is a square,
power-of-two tile with a mip pyramid; :meth:`TextureAtlas.sample` picks the level from the
pixel footprint and interpolates bilinearly, so far surfaces do not alias into salt noise.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["TextureAtlas", "dead_leaves", "texture_atlas"]

F32 = NDArray[np.float32]


def _value_noise(rng: np.random.Generator, size: int, octaves: int = 6) -> NDArray[np.float32]:
    """Multi-octave value noise in [0, 1]: random grids upsampled bicubically, amplitude ~ 1/f."""
    out = np.zeros((size, size), np.float32)
    total = 0.0
    for k in range(octaves):
        cells = 4 * 2**k
        if cells > size:
            break
        grid = rng.random((cells, cells)).astype(np.float32)
        # wrap so the tile repeats seamlessly
        grid = np.pad(grid, 2, mode="wrap")
        up = cv2.resize(grid, None, fx=size / cells, fy=size / cells, interpolation=cv2.INTER_CUBIC)
        pad = round(2 * size / cells)
        amp = 0.6**k
        out += amp * up[pad:pad + size, pad:pad + size]
        total += amp
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def dead_leaves(size: int, seed: int, *, coverage: float = 0.45, min_radius_px: float = 3.0,
                elongation: float = 1.0) -> NDArray[np.uint8]:
    """A seamless ``size x size`` dead-leaves texture (uint8).

    Each octave (radius halves from ``size / 6`` to ``min_radius_px``) covers about ``coverage`` of
    the tile; ``elongation`` > 1 stretches shapes vertically (bark, grass).
    """
    rng = np.random.default_rng(seed)
    base = _value_noise(rng, size)
    core = (60 + 130 * base).astype(np.uint8)
    r = size / 6.0
    while r >= min_radius_px:
        n = int(coverage * size * size / (np.pi * r * r)) + 1
        xs = rng.uniform(0, size, n)
        ys = rng.uniform(0, size, n)
        rs = r * rng.uniform(0.6, 1.4, n)
        grey = rng.integers(0, 256, n)
        kind = rng.integers(0, 4, n)
        ang = rng.uniform(0, 180, n)
        reach = 1.7 * rs * max(1.0, elongation)
        for x, y, rr, g, k, a, m in zip(xs, ys, rs, grey, kind, ang, reach, strict=True):
            # near an edge, draw the wrapped copies too, so the tile repeats seamlessly
            sx = [0] + ([size] if x < m else []) + ([-size] if x > size - m else [])
            sy = [0] + ([size] if y < m else []) + ([-size] if y > size - m else [])
            for ox in sx:
                for oy in sy:
                    _draw(core, x + ox, y + oy, rr, int(g), int(k), float(a), elongation)
        r /= 2.0
    # fine grain, as a photograph printed on a wall has
    grain = rng.normal(0.0, 6.0, core.shape)
    return np.clip(core + grain, 0, 255).astype(np.uint8)


def _draw(img: NDArray[np.uint8], x: float, y: float, rr: float, col: int, kind: int, ang_deg: float,
          elongation: float) -> None:
    c = (int(x), int(y))
    if kind == 0:
        cv2.circle(img, c, max(1, int(rr)), col, -1, cv2.LINE_8)
    elif kind == 1:
        w, h = int(rr), max(1, int(rr * elongation * 0.7))
        cv2.rectangle(img, (c[0] - w, c[1] - h), (c[0] + w, c[1] + h), col, -1)
    elif kind == 2:
        ax = (max(1, int(rr)), max(1, int(rr * 0.45 * elongation)))
        cv2.ellipse(img, c, ax, ang_deg, 0, 360, col, -1)
    else:
        dx = rr * 1.6 * np.cos(np.radians(ang_deg))
        dy = rr * 1.6 * np.sin(np.radians(ang_deg)) * elongation
        cv2.line(img, (int(x - dx), int(y - dy)), (int(x + dx), int(y + dy)), col, max(1, int(rr * 0.3)))


class TextureAtlas:
    """A square power-of-two tile of ``texel_m`` metres per texel with its mip pyramid."""

    def __init__(self, image: NDArray[np.uint8], texel_m: float) -> None:
        size = image.shape[0]
        if image.shape != (size, size) or size & (size - 1):
            raise ValueError(f"texture must be square with a power-of-two side, got {image.shape}")
        self.size = size
        self.texel_m = float(texel_m)
        levels = [image.astype(np.float32)]
        while levels[-1].shape[0] > 8:
            levels.append(np.asarray(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_WRAP), np.float32))
        self.n_levels = len(levels)
        self.offsets = np.cumsum([0] + [lv.size for lv in levels[:-1]]).astype(np.int64)
        self.flat = np.concatenate([lv.ravel() for lv in levels]).astype(np.float32)
        # per-level tables (int32 indexing: the pyramid has fewer than 2**31 texels)
        self._side = np.array([size >> k for k in range(self.n_levels)], np.int32)
        self._inv = np.array([1.0 / (self.texel_m * 2**k) for k in range(self.n_levels)], np.float32)
        self._base = self.offsets.astype(np.int32)

    def sample(self, u_m: F32, v_m: F32, footprint_m: F32) -> F32:
        """Grey level (0..255) at surface coordinates ``(u_m, v_m)`` seen with a pixel footprint."""
        lvl = np.log2(np.maximum(footprint_m, np.float32(1e-9)) * np.float32(1.0 / self.texel_m))
        lvl = np.clip(lvl + np.float32(0.5), 0, self.n_levels - 1).astype(np.int32)
        side = self._side[lvl]
        inv = self._inv[lvl]
        x = u_m * inv - np.float32(0.5)
        y = v_m * inv - np.float32(0.5)
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = x - x0
        fy = y - y0
        mask = side - 1
        ix0 = x0.astype(np.int32) & mask
        iy0 = y0.astype(np.int32) & mask
        ix1 = (ix0 + 1) & mask
        iy1 = (iy0 + 1) & mask
        r0 = self._base[lvl] + iy0 * side
        r1 = r0 + (iy1 - iy0) * side
        f = self.flat
        top = f[r0 + ix0] * (1 - fx) + f[r0 + ix1] * fx
        bot = f[r1 + ix0] * (1 - fx) + f[r1 + ix1] * fx
        return (top * (1 - fy) + bot * fy).astype(np.float32)


@functools.lru_cache(maxsize=8)
def texture_atlas(seed: int, size: int = 2048, texel_m: float = 0.004, elongation: float = 1.0) -> TextureAtlas:
    """The (cached) dead-leaves atlas for ``seed``; 2048 texels of 4 mm tile an 8.2 m wall."""
    return TextureAtlas(dead_leaves(size, seed, elongation=elongation), texel_m)
