"""hector_lidar submap matching: correlative search and refinement on a likelihood field (the graph back
end built on it is tested in test_graphslam.py)."""

from __future__ import annotations

import numpy as np

from fusionkit.plugins.hector_lidar.matcher import transform_points
from fusionkit.plugins.hector_lidar.submap import LikelihoodField, correlative_match, refine
from tests.plugins.hector_lidar.test_hector_lidar import scan_points


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    d = b[:2] - a[:2]
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi])


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def test_correlative_match_and_refine_recover_a_large_offset() -> None:
    ref = np.array([-2.0, 0.0, 0.0])
    world = transform_points(ref, scan_points(ref, noise=0.005))
    coarse = LikelihoodField(world, 0.1, 0.2, 0.5)
    fine = LikelihoodField(world, 0.05, 0.1, 0.5)
    truth = np.array([-1.2, 0.4, 0.35])
    pts = scan_points(truth, noise=0.005, seed=3)
    found = correlative_match(coarse, pts, ref, 1.2, 0.6, 0.1, 0.03, keep=3)
    assert len(found) == 3 and found[0][0] >= found[1][0] >= found[2][0]
    best = correlative_match(fine, pts, found[0][1], 0.1, 0.03, 0.05, 0.005)[0][1]
    xi, score = refine(fine, pts, best)
    assert np.hypot(*(xi[:2] - truth[:2])) < 0.03
    assert abs(xi[2] - truth[2]) < 0.01
    assert score > 0.8
