"""hector_lidar's truth-free map check (:func:`map_conflict`): a second visit placed wrong puts walls in the
first visit's free space; small misalignment and the order of visits do not count."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.plugins.hector_lidar.consistency import map_conflict
from fusionkit.plugins.hector_lidar.slam import compose
from tests.plugins.hector_lidar.test_hector_lidar import scan_points


def _two_laps(n: int = 80) -> tuple[np.ndarray, list[np.ndarray]]:
    ang = np.linspace(0.0, 4 * np.pi, n, endpoint=False)  # two laps of an ellipse in the 10 x 6 m room
    truth = np.column_stack((2.5 * np.cos(ang) - 0.5, 1.5 * np.sin(ang), ang + np.pi / 2))
    return truth, [scan_points(xi, n_beams=181, noise=0.01, seed=k) for k, xi in enumerate(truth)]


def test_a_wrongly_placed_second_lap_conflicts_and_small_noise_does_not() -> None:
    truth, scans = _two_laps()
    good = map_conflict(truth, scans, block_m=3.0)
    assert good.blocks >= 8
    assert good.observed > 0.8 * sum(len(s) for s in scans)  # the laps see each other's walls
    assert good.fraction < 0.01
    rng = np.random.default_rng(3)
    jitter = truth + rng.normal(0.0, [0.03, 0.03, 0.005], truth.shape)  # a few cm per pose: within tolerance
    assert map_conflict(jitter, scans, block_m=3.0).fraction < 0.02
    for offset in (np.array([0.5, 0.0, 0.0]), np.array([0.0, 0.0, np.radians(5.0)])):
        bad = truth.copy()  # the second lap shifted (a wrong step between the laps, never closed back)
        bad[40:] = [compose(offset, xi) for xi in truth[40:]]
        assert map_conflict(bad, scans, block_m=3.0).fraction > 5 * max(good.fraction, 0.005)


def test_map_conflict_checks_its_input() -> None:
    truth, scans = _two_laps(10)
    with pytest.raises(ValueError, match="10 poses but 9 scans"):
        map_conflict(truth, scans[:9])
    assert map_conflict(truth[:1], scans[:1]).fraction == 0.0
