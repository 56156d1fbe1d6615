"""The wall texture has the statistics of a photograph and tiles without seams."""

from __future__ import annotations

import numpy as np

from fusionkit.sim.texture import TextureAtlas, dead_leaves, texture_atlas


def test_power_spectrum_falls_as_in_natural_images() -> None:
    a = texture_atlas(0)
    img = a.flat[: a.size**2].reshape(a.size, a.size).astype(float)
    power = np.abs(np.fft.fftshift(np.fft.fft2(img - img.mean()))) ** 2
    yy, xx = np.indices(power.shape)
    r = np.hypot(xx - a.size // 2, yy - a.size // 2).astype(int)
    radial = np.bincount(r.ravel(), power.ravel()) / np.bincount(r.ravel())
    f = np.arange(len(radial))
    sel = (f > 4) & (f < a.size // 4)
    slope = np.polyfit(np.log(f[sel]), np.log(radial[sel]), 1)[0]
    assert -2.6 < slope < -1.6  # natural images: about -2 (scale invariance, corners at every scale)


def test_tile_wraps_without_a_seam() -> None:
    img = dead_leaves(256, 3).astype(float)
    inner = np.abs(np.diff(img, axis=1)).mean()
    seam = np.abs(img[:, 0] - img[:, -1]).mean()
    assert seam < 1.5 * inner
    assert np.abs(img[0] - img[-1]).mean() < 1.5 * np.abs(np.diff(img, axis=0)).mean()


def test_mip_level_follows_the_footprint() -> None:
    a = TextureAtlas(dead_leaves(256, 1), 0.004)
    u = np.random.default_rng(0).uniform(0, 1.0, 20000).astype(np.float32)
    v = np.random.default_rng(1).uniform(0, 1.0, 20000).astype(np.float32)
    near = a.sample(u, v, np.full_like(u, 0.004))
    far = a.sample(u, v, np.full_like(u, 0.004 * 16))
    assert far.std() < 0.7 * near.std()  # far away, the texture is averaged, not aliased
    assert abs(far.mean() - near.mean()) < 5.0
