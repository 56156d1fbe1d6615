"""hector_lidar loop closure: correlative matching on a likelihood field, the pose graph, the loop
closer on a ray-cast room walk with a drifting front end, and an aliased corridor refused."""

from __future__ import annotations

import numpy as np

from fusionkit.plugins.hector_lidar.matcher import transform_points
from fusionkit.plugins.hector_lidar.submap import (
    LikelihoodField,
    LoopCloser,
    LoopConfig,
    PoseGraph,
    correlative_match,
    refine,
)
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


def test_pose_graph_spreads_a_loop_closure_over_a_drifting_square() -> None:
    truth = []
    xi = np.zeros(3)
    for k in range(40):  # a 10 x 10 m square, 1 m steps, 90 deg turns at the corners
        truth.append(xi.copy())
        xi = _compose(xi, np.array([1.0, 0.0, np.pi / 2 if k % 10 == 9 else 0.0]))
    truth.append(xi.copy())
    truth_a = np.array(truth)
    g = PoseGraph()
    g.poses.append(truth_a[0].copy())
    for k in range(1, len(truth_a)):
        z = _rel(truth_a[k - 1], truth_a[k]) + np.array([0.0, 0.0, 0.01])  # a heading bias: 0.4 rad over the loop
        g.edges.append((k - 1, k, z, 1.0 / np.array([0.1, 0.1, 0.02]), False))
        g.poses.append(_compose(g.poses[-1], z))
    drift = np.hypot(*(np.array(g.poses)[:, :2] - truth_a[:, :2]).T)
    g.edges.append((0, len(truth_a) - 1, _rel(truth_a[0], truth_a[-1]), 1.0 / np.array([0.02, 0.02, 0.005]), True))
    g.optimize(100, "soft_l1", 2.0)
    err = np.hypot(*(np.array(g.poses)[:, :2] - truth_a[:, :2]).T)
    assert drift.max() > 2.0  # the open loop is far off
    assert err.max() < 0.4 * drift.max()
    assert np.hypot(*(g.poses[-1][:2] - truth_a[-1][:2])) < 0.1  # the closed end is back


def test_loop_closer_corrects_a_drifting_front_end_in_a_room() -> None:
    n = 120  # two laps of a 2.5 x 1.5 m ellipse in the 10 x 6 m room
    ang = np.linspace(0.0, 4 * np.pi, n, endpoint=False)
    truth = np.column_stack((2.5 * np.cos(ang) - 0.5, 1.5 * np.sin(ang), ang + np.pi / 2))
    front = [truth[0].copy()]
    for k in range(1, n):  # the front end: true motion with a heading bias of 0.01 rad per scan
        front.append(_compose(front[-1], _rel(truth[k - 1], truth[k]) + np.array([0.0, 0.0, 0.01])))
    lc = LoopCloser(LoopConfig(min_separation=40, every=3))
    for k in range(n):
        lc.add(scan_points(truth[k], noise=0.01, seed=k), front[k])
    est = lc.optimize()
    drift = np.hypot(*(np.array(front)[:, :2] - truth[:, :2]).T)
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    assert lc.loops >= 5
    assert drift.max() > 1.0
    assert np.sqrt(np.mean(err**2)) < 0.25 * np.sqrt(np.mean(drift**2))


def test_an_aliased_corridor_is_not_taken_as_a_loop() -> None:
    # two long parallel walls only: every position along the corridor fits equally well
    xs = np.arange(-20.0, 20.0, 0.05)
    walls = np.vstack((np.column_stack((xs, np.full_like(xs, 1.0))), np.column_stack((xs, np.full_like(xs, -1.0)))))

    def scan(x: float) -> np.ndarray:
        p = walls - np.array([x, 0.0])
        return p[(np.hypot(p[:, 0], p[:, 1]) < 3.0) & (p[:, 0] > 0)]  # short range: inside the old scans

    lc = LoopCloser(LoopConfig(min_separation=10, every=1, radius_m=3.0))
    for k in range(30):  # drive 0 .. 5.8 m and come back past the start region (a loop in index)
        x = 0.2 * k if k < 15 else 0.2 * (29 - k)
        lc.add(scan(x), np.array([x, 0.0, 0.0]))
    assert lc.tries > 0
    assert lc.loops == 0
    assert lc.rejected_ambiguous == lc.tries
