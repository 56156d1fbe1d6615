"""hector_lidar graph back end: the SE(2) pose-graph optimiser, swapping an aliased step for its rival,
the free-space check, GraphSlam on a ray-cast room walk and in an aliased corridor.  The CARMEN logs:
benchmarks/bench_lidar.py, and test_hector_lidar.py's pipeline run on a Freiburg 079 prefix."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.plugins.hector_lidar.graphslam import GraphSlam, GraphSlamConfig, free_space_violations, range_change
from fusionkit.plugins.hector_lidar.matcher import transform_points
from fusionkit.plugins.hector_lidar.posegraph import optimize_pose_graph
from fusionkit.plugins.hector_lidar.slam import compose, relative
from tests.plugins.hector_lidar.test_hector_lidar import scan_points


def _square(n: int = 40) -> np.ndarray:
    truth, xi = [], np.zeros(3)
    for k in range(n):  # a 10 x 10 m square, 1 m steps, 90 deg turns at the corners
        truth.append(xi.copy())
        xi = compose(xi, np.array([1.0, 0.0, np.pi / 2 if k % 10 == 9 else 0.0]))
    truth.append(xi.copy())
    return np.array(truth)


def _graph(truth: np.ndarray, z_odo: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    n = len(truth)
    I = np.r_[np.arange(n - 1), 0]
    J = np.r_[np.arange(1, n), n - 1]
    Z = np.vstack([*z_odo, relative(truth[0], truth[-1])])  # the loop: the last pose is the first one
    S = np.vstack([np.array([0.05, 0.05, 0.02])] * (n - 1) + [np.array([0.02, 0.02, 0.005])])
    P0 = [truth[0]]
    for z in z_odo:
        P0.append(compose(P0[-1], z))
    return np.array(P0), I, J, Z, S


def test_pose_graph_closes_a_heading_biased_square() -> None:
    truth = _square()
    z_odo = [relative(truth[k - 1], truth[k]) + np.array([0.0, 0.0, 0.01]) for k in range(1, len(truth))]
    P0, I, J, Z, S = _graph(truth, z_odo)
    P, w, _ = optimize_pose_graph(P0, I, J, Z, S, np.inf, 30)
    drift = np.hypot(*(P0[:, :2] - truth[:, :2]).T)
    err = np.hypot(*(P[:, :2] - truth[:, :2]).T)
    assert drift.max() > 2.0  # the open loop is far off
    assert err.max() < 0.3 * drift.max()
    assert np.hypot(*(P[-1, :2] - truth[-1, :2])) < 0.05  # the closed end is back
    assert np.all(w == 1.0)  # plain least squares where robust_c is inf


def test_an_aliased_step_is_swapped_for_the_rival_the_loop_supports() -> None:
    truth = _square()
    z_odo = [relative(truth[k - 1], truth[k]) for k in range(1, len(truth))]
    right = z_odo[14].copy()
    z_odo[14] = right + np.array([-1.0, 0.0, 0.0])  # an aliased corridor step: 1 m short
    P0, I, J, Z, S = _graph(truth, z_odo)
    g = GraphSlam()
    g.poses = list(P0)
    g.edges = [(int(i), int(j), z, s, k == len(I) - 1, right[None, :] if k == 14 else np.zeros((0, 3)))
               for k, (i, j, z, s) in enumerate(zip(I, J, Z, S, strict=True))]
    g.optimize(30)
    err1 = np.hypot(*(np.array(g.poses)[:, :2] - truth[:, :2]).T)
    assert err1.max() > 0.3  # the wrong step bends the square: locally the rival never fits better
    assert g.resolve_aliased_steps() == 1
    g.optimize(30)
    err2 = np.hypot(*(np.array(g.poses)[:, :2] - truth[:, :2]).T)
    assert err2.max() < 0.02
    np.testing.assert_allclose(g.edges[14][2], right)


def test_free_space_violations_flag_a_scan_placed_through_walls() -> None:
    xi = np.array([0.0, 0.0, 0.2])
    world = transform_points(xi, scan_points(xi, noise=0.005, seed=1))
    pts = scan_points(xi, noise=0.005, seed=2)
    assert free_space_violations(world, pts, xi, 0.3) < 0.01
    assert free_space_violations(world, pts, compose(xi, np.array([1.5, 0.0, 0.0])), 0.3) > 0.1


def test_graph_slam_tracks_a_two_lap_room_walk_and_closes_loops() -> None:
    n = 80  # two laps of a 2.5 x 1.5 m ellipse in the 10 x 6 m room, ~0.25 m and 9 deg per scan
    ang = np.linspace(0.0, 4 * np.pi, n, endpoint=False)
    truth = np.column_stack((2.5 * np.cos(ang) - 0.5, 1.5 * np.sin(ang), ang + np.pi / 2))
    g = GraphSlam(GraphSlamConfig(window_m=0.6, window_rad=0.5, loop_window_m=1.0, loop_min_separation=30),
                  initial_pose=truth[0])
    for k in range(n):
        g.add(scan_points(truth[k], n_beams=181, noise=0.01, seed=k))
    est = g.finish()
    err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
    assert g.loops >= 5
    assert g.rejected_inconsistent == 0
    assert np.sqrt(np.mean(err**2)) < 0.06


def test_an_aliased_corridor_is_not_taken_as_a_loop() -> None:
    # two long parallel walls only: every position along the corridor fits equally well
    xs = np.arange(-20.0, 20.0, 0.05)
    walls = np.vstack((np.column_stack((xs, np.full_like(xs, 1.0))), np.column_stack((xs, np.full_like(xs, -1.0)))))

    def scan(x: float) -> np.ndarray:
        p = walls - np.array([x, 0.0])
        return p[(np.hypot(p[:, 0], p[:, 1]) < 3.0) & (p[:, 0] > 0)]

    g = GraphSlam(GraphSlamConfig(window_m=0.6, window_rad=0.3, loop_window_m=1.0, loop_min_separation=10, loop_every=1,
                                  loop_radius_m=3.0, final_pass=False))
    for k in range(30):  # drive 0 .. 2.8 m and back past the start (a loop in index, not in shape)
        g.add(scan(0.2 * k if k < 15 else 0.2 * (29 - k)))
    assert g.loop_tries > 0
    assert g.loops == 0
    assert g.rejected_aliased == g.loop_tries


def test_the_motion_filter_does_not_trust_a_front_end_that_says_it_did_not_move() -> None:
    xi = np.array([0.0, 0.0, 0.3])
    here = scan_points(xi, n_beams=181, noise=0.01, seed=1)
    again = scan_points(xi, n_beams=181, noise=0.01, seed=2)
    moved = scan_points(compose(xi, np.array([1.0, 0.0, 0.0])), n_beams=181, noise=0.01, seed=3)
    assert range_change(here, again, np.zeros(3), 0.15) < 0.05  # stood still: the same ranges
    assert range_change(here, moved, np.zeros(3), 0.15) > 0.3  # moved 1 m, "did not move" is wrong
    assert range_change(here, moved, np.array([1.0, 0.0, 0.0]), 0.15) < 0.1  # ... the right motion fits
    cfg = GraphSlamConfig(node_distance_m=0.3, loop_closure=False)
    g = GraphSlam(cfg, initial_pose=xi)
    g.add(here, front_pose=xi)
    g.add(again, front_pose=xi)  # stood still by both: follows node 0
    assert len(g.poses) == 1
    g.add(moved, front_pose=xi)  # the front end says "still here", the ranges say otherwise: a node
    assert len(g.poses) == 2
    assert g.node_scans == [0, 2]


def test_a_corridor_step_is_weak_along_the_corridor() -> None:
    g = GraphSlam(GraphSlamConfig(odo_information="hessian", odo_sigma_m=0.05, odo_min_conditioning=0.01))
    H = np.diag([1e-4, 1.0, 1.0])  # world frame: the match pins y, hardly x (a corridor along x)
    for theta_i in (0.0, np.pi / 2):  # the residual is in the frame of pose i: x_world is y_i at 90 deg
        W = g._shaped_information(H, theta_i)
        cov = np.linalg.inv(W.T @ W)
        along = np.array([np.cos(theta_i), -np.sin(theta_i)])  # world x in frame i
        across = np.array([np.sin(theta_i), np.cos(theta_i)])
        assert np.sqrt(along @ cov[:2, :2] @ along) == pytest.approx(0.5, rel=1e-6)  # 0.05 / sqrt(0.01)
        assert np.sqrt(across @ cov[:2, :2] @ across) == pytest.approx(0.05, rel=1e-6)
        assert cov[2, 2] == pytest.approx(0.02**2)
