"""hector_lidar: grid and interpolation numerics, matching on a ray-cast room, bad scans, map export,
attitude compensation on the simulator's tilted-scanner walk, a pipeline run on a CARMEN log prefix."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, LaserScan, PoseEstimate, Record
from fusionkit.plugins.hector_lidar.attitude import TiltFilter, level_points, tilt_only
from fusionkit.plugins.hector_lidar.config import HectorConfig
from fusionkit.plugins.hector_lidar.grid import GridLevel, MultiResGrid, bilinear_with_gradient
from fusionkit.plugins.hector_lidar.mapio import FREE, OCCUPIED, read_map_yaml, write_map
from fusionkit.plugins.hector_lidar.matcher import HitMapCache, _gn_terms, correlative_search, match_scan
from fusionkit.plugins.hector_lidar.node import HectorLidar
from fusionkit.plugins.hector_lidar.slam import relative
from fusionkit.testing import check_node_contract

# -- a room of line segments, ray-cast ----------------------------------------------------------------

SEGMENTS = np.array([  # (x0, y0, x1, y1), metres: walls of a 10 x 6 room, a pillar, a cabinet
    [-5, -3, 5, -3], [5, -3, 5, 3], [5, 3, -5, 3], [-5, 3, -5, -3],
    [1.0, 0.5, 1.6, 0.5], [1.6, 0.5, 1.6, 1.1], [1.6, 1.1, 1.0, 1.1], [1.0, 1.1, 1.0, 0.5],
    [-3.0, -3.0, -3.0, -1.8], [-3.0, -1.8, -2.2, -1.8],
], dtype=float)


def raycast(xi: np.ndarray, n_beams: int = 541, fov: float = np.radians(270), noise: float = 0.0,
            seed: int = 0) -> tuple[float, float, np.ndarray]:
    """Ranges of a planar scanner at pose ``xi`` in the room: (angle_min, increment, ranges)."""
    a0, inc = -fov / 2, fov / (n_beams - 1)
    ang = xi[2] + a0 + inc * np.arange(n_beams)
    d = np.column_stack((np.cos(ang), np.sin(ang)))
    p, q = SEGMENTS[:, :2], SEGMENTS[:, 2:] - SEGMENTS[:, :2]
    o = xi[:2]
    # o + t d = p + s q  ->  solve for t, s per (beam, segment)
    cross = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    w = p[None, :, :] - o[None, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / cross
        s = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / cross
    t = np.where((np.abs(cross) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1), t, np.inf)
    r = t.min(axis=1) + np.random.default_rng(seed).normal(0, noise, n_beams)
    return a0, inc, r


def scan_points(xi: np.ndarray, **kw: float) -> np.ndarray:
    a0, inc, r = raycast(xi, **kw)  # type: ignore[arg-type]
    a = a0 + inc * np.arange(len(r))
    ok = np.isfinite(r)
    return np.column_stack((r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])))


def room_grid(xi: np.ndarray, resolution: float = 0.05, updates: int = 3) -> MultiResGrid:
    g = MultiResGrid(resolution, 3, 20.0, 0.9, 0.4, 8.0)
    for k in range(updates):  # a few identical updates make the walls confident
        pts = scan_points(xi, seed=k, noise=0.005)
        c, s = np.cos(xi[2]), np.sin(xi[2])
        w = np.column_stack((c * pts[:, 0] - s * pts[:, 1] + xi[0], s * pts[:, 0] + c * pts[:, 1] + xi[1]))
        g.integrate(xi[:2], w, np.ones(len(w), bool))
    return g


# -- numerics -------------------------------------------------------------------------------------------


def test_bilinear_is_exact_on_a_plane_and_gradient_matches_differences() -> None:
    v, u = np.mgrid[0:20, 0:30].astype(float)
    plane = 0.3 * u - 0.7 * v + 2.0
    rng = np.random.default_rng(1)
    uu, vv = rng.uniform(0, 28.9, 50), rng.uniform(0, 18.9, 50)
    M, du, dv = bilinear_with_gradient(plane, uu, vv)
    assert np.allclose(M, 0.3 * uu - 0.7 * vv + 2.0) and np.allclose(du, 0.3) and np.allclose(dv, -0.7)
    bumpy = np.sin(u / 3.0) * np.cos(v / 4.0)
    h = 1e-6
    uu, vv = uu + 0.37, vv + 0.21  # away from cell borders, where the bilinear gradient jumps
    M, du, dv = bilinear_with_gradient(bumpy, uu, vv)
    du_num = (bilinear_with_gradient(bumpy, uu + h, vv)[0] - bilinear_with_gradient(bumpy, uu - h, vv)[0]) / (2 * h)
    dv_num = (bilinear_with_gradient(bumpy, uu, vv + h)[0] - bilinear_with_gradient(bumpy, uu, vv - h)[0]) / (2 * h)
    assert np.allclose(du, du_num, atol=1e-6) and np.allclose(dv, dv_num, atol=1e-6)
    outside = bilinear_with_gradient(bumpy, np.array([-1.0, 40.0]), np.array([5.0, 5.0]), outside=0.5)
    assert np.all(outside[0] == 0.5) and np.all(outside[1] == 0.0)


def test_gauss_newton_jacobian_matches_central_differences() -> None:
    g = room_grid(np.array([0.0, 0.0, 0.0]))
    pts = scan_points(np.array([0.3, -0.2, 0.1]))
    xi = np.array([0.31, -0.18, 0.105])
    level = g.levels[1]
    _, J, _ = _gn_terms(level, xi, pts)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        num = (_gn_terms(level, xi + e, pts)[2] - _gn_terms(level, xi - e, pts)[2]) / (2 * h)
        ok = np.abs(num - J[:, i]) < 1e-4 * (1 + np.abs(num))
        assert ok.mean() > 0.97, f"column {i}: {ok.mean():.3f} of rows agree"  # cell borders may differ


def test_grid_rays_clear_and_hit_and_grow() -> None:
    lvl = GridLevel(0.1, 4.0, 2.2, -0.4, 8.0)
    lvl.integrate(np.array([0.0, 0.0]), np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([True, True]))
    p = lvl.prob()

    def at(x: float, y: float) -> float:
        u, v = lvl.to_cell(np.array([[x, y]]))
        return float(p[round(v[0]), round(u[0])])

    assert at(1.02, 0.02) > 0.85 and at(0.02, 1.02) > 0.85  # end points occupied
    assert at(0.52, 0.02) < 0.45 and at(0.02, 0.52) < 0.45  # passed cells free
    assert at(-1.0, -1.0) == pytest.approx(0.5)  # untouched cells unknown
    shape0 = lvl.shape
    lvl.integrate(np.array([0.0, 0.0]), np.array([[7.0, -6.0]]), np.array([True]))
    assert lvl.shape[0] > shape0[0] and lvl.shape[1] > shape0[1]
    u, v = lvl.to_cell(np.array([[7.0, -6.0]]))
    assert lvl.prob()[round(v[0]), round(u[0])] > 0.85  # still at the right place after growing


# -- matching -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("field_sigma", [0.0, 1.5])  # occupancy (Hector), likelihood field
def test_gauss_newton_recovers_a_small_offset_with_a_tight_covariance(field_sigma: float) -> None:
    truth = np.array([0.2, 0.1, 0.05])
    g = room_grid(np.array([0.0, 0.0, 0.0]))
    for lvl in g.levels:
        lvl.field_sigma_cells = field_sigma
    pts = scan_points(truth, noise=0.005, seed=7)
    res = match_scan(g, truth + np.array([0.15, -0.12, 0.06]), pts, 10)
    err = relative(truth, res.xi)
    assert np.hypot(err[0], err[1]) < 0.02 and abs(err[2]) < np.radians(0.5)
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
    assert np.sqrt(res.covariance[0, 0]) < 0.05


def test_correlative_search_finds_what_gauss_newton_alone_misses() -> None:
    truth = np.array([0.9, -0.5, 0.9])  # 1 m and 52 deg from the prediction, like the CARMEN logs
    g = room_grid(np.array([0.0, 0.0, 0.0]))
    pts = scan_points(truth, noise=0.005, seed=3)
    pred = np.zeros(3)
    gn_only = match_scan(g, pred, pts, 10)
    assert np.hypot(*relative(truth, gn_only.xi)[:2]) > 0.2  # the basin is too narrow for this jump
    lvl = g.levels[2]
    found = correlative_search(HitMapCache(1.0).get(lvl), lvl, pred, pts, 1.2, 1.4, 0.02)
    res = match_scan(g, found.xi, pts, 10)
    err = relative(truth, res.xi)
    assert np.hypot(err[0], err[1]) < 0.03 and abs(err[2]) < np.radians(1.0)


# -- the node -------------------------------------------------------------------------------------------


def _run(records: list[tuple[str, Record]], **params: object) -> tuple[list[PoseEstimate], NodeContext, HectorLidar]:
    out: list[PoseEstimate] = []
    ctx = NodeContext("hector", lambda port, rec: out.append(rec))  # type: ignore[arg-type]
    node = HectorLidar("hector", HectorConfig(**params), ctx)  # type: ignore[arg-type]
    for port, rec in records:
        node.process(port, rec)
    node.close()
    return out, ctx, node


def _walk(n: int = 30) -> list[np.ndarray]:
    return [np.array([-2.0 + 0.1 * k, -0.5 + 0.03 * k, 0.02 * k]) for k in range(n)]


def test_node_tracks_a_room_walk_and_reports_covariance() -> None:
    poses = _walk()
    recs: list[tuple[str, Record]] = []
    for k, xi in enumerate(poses):
        a0, inc, r = raycast(xi, noise=0.005, seed=k)
        recs.append(("laser", LaserScan(k * 50_000_000, a0, inc, r, 0.1, 30.0)))
    out, ctx, _ = _run(recs)
    assert len(out) == len(poses)
    for est, xi in zip(out, poses, strict=True):
        rel_est = est.p_m[:2] - out[0].p_m[:2]
        assert np.linalg.norm(rel_est - (xi[:2] - poses[0][:2]) @ np.array(
            [[np.cos(poses[0][2]), -np.sin(poses[0][2])], [np.sin(poses[0][2]), np.cos(poses[0][2])]])) < 0.05
        assert est.p_m[2] == 0.0 and est.quat_xyzw[0] == 0.0 and est.quat_xyzw[1] == 0.0
        assert est.covariance is not None and np.all(np.linalg.eigvalsh(est.covariance) > 0)
    assert ctx.counters["scans_matched"] == len(poses)


def test_pose_prior_carries_the_matcher_over_a_jump() -> None:
    # 1.2 m and 50 deg between scans, no correlative search: only the prior's motion gets it right
    poses = [np.array([-2.0, -0.5, 0.0]), np.array([-2.0, -0.5, 0.1]), np.array([-0.9, 0.0, 0.97])]
    scans = []
    for k, xi in enumerate(poses):
        a0, inc, r = raycast(xi, noise=0.005, seed=k)
        scans.append(LaserScan(k * 100_000_000, a0, inc, r, 0.1, 30.0))

    def prior(k: int) -> PoseEstimate:  # odometry in its own frame: offset and rotated by 0.3 rad
        x, y, th = poses[k]
        c, s = np.cos(0.3), np.sin(0.3)
        p = np.array([c * x - s * y + 5.0, s * x + c * y - 1.0, 0.0])
        return PoseEstimate(k * 100_000_000, p, np.array([0, 0, np.sin((th + 0.3) / 2), np.cos((th + 0.3) / 2)]))

    def last_error(with_prior: bool) -> float:
        recs: list[tuple[str, Record]] = []
        for k, sc in enumerate(scans):
            if with_prior:
                recs.append(("prior", prior(k)))
            recs.append(("laser", sc))
        out, _, _ = _run(recs, search="never", motion_model="static")
        est = [np.array([p.p_m[0], p.p_m[1], 2 * np.arctan2(p.quat_xyzw[2], p.quat_xyzw[3])]) for p in out]
        d_est = relative(est[0], est[-1])
        d_true = relative(poses[0], poses[-1])
        return float(np.hypot(*(d_est - d_true)[:2]))

    assert last_error(with_prior=True) < 0.03
    assert last_error(with_prior=False) > 0.2


def test_motion_models_predict_as_documented() -> None:
    from fusionkit.plugins.hector_lidar.slam import HectorSlam

    pose = np.array([1.0, 2.0, 0.5])
    for model, window in (("static", 1), ("constant_velocity", 1), ("mean_forward", 2)):
        slam = HectorSlam(HectorConfig(motion_model=model, motion_window=window))
        slam.xi, slam.prev_xi = pose, None
        slam._steps = [np.array([0.2, 0.0, 0.3]), np.array([0.4, 0.2, -0.1])]
        slam.prev_xi = np.array([1.0 - 0.4 * np.cos(0.6) + 0.2 * np.sin(0.6),
                                 2.0 - 0.4 * np.sin(0.6) - 0.2 * np.cos(0.6), 0.6])  # the last step above
        d = relative(pose, slam.predict())
        if model == "static":
            assert np.allclose(d, 0.0)
        elif model == "constant_velocity":
            assert np.allclose(d, [0.4, 0.2, -0.1], atol=1e-9)
        else:  # mean translation of the last two steps, no turn
            assert np.allclose(d, [0.3, 0.1, 0.0], atol=1e-9)


def test_bad_scans_are_skipped_counted_and_the_run_goes_on(caplog: pytest.LogCaptureFixture) -> None:
    poses = _walk(8)
    recs: list[tuple[str, Record]] = []
    t = 0
    for k, xi in enumerate(poses):
        a0, inc, r = raycast(xi, seed=k)
        recs.append(("laser", LaserScan(t, a0, inc, r, 0.1, 30.0)))
        t += 50_000_000
        if k == 2:
            recs.append(("laser", LaserScan(t, a0, inc, np.full_like(r, np.nan), 0.1, 30.0)))  # all NaN
            t += 50_000_000
            recs.append(("laser", LaserScan(t, a0, inc, np.zeros_like(r), 0.1, 30.0)))  # all below min range
            t += 50_000_000
            recs.append(("laser", LaserScan(t, a0, inc, r[:300], 0.1, 30.0)))  # fewer beams than declared
            t += 50_000_000
            half = r.copy()
            half[::2] = np.nan  # some NaN ranges: used, the NaNs dropped
            recs.append(("laser", LaserScan(t, a0, inc, half, 0.1, 30.0)))
            t += 50_000_000
    with caplog.at_level(logging.WARNING):
        out, ctx, _ = _run(recs, min_points=20)
    c = ctx.counters
    assert c["scans_skipped_no_valid_ranges"] == 2
    assert c["scans_skipped_short"] == 1
    assert c["scans_with_nan_ranges"] == 2
    assert c["scans_matched"] == len(poses) + 1 == len(out)
    assert "fewer" not in caplog.text and "300 ranges, 541 declared" in caplog.text


def test_node_contract() -> None:
    check_node_contract(HectorLidar)


def test_map_export_is_a_readable_map_server_pair(tmp_path: Path) -> None:
    g = room_grid(np.array([0.0, 0.0, 0.0]), updates=6)  # 6 x log-odds(0.4): free below map_server's 0.196
    paths = write_map(g.finest, tmp_path, "room")
    assert sorted(p.name for p in paths) == ["room.pgm", "room.png", "room.yaml"]
    meta, img = read_map_yaml(tmp_path / "room.yaml")
    assert meta["resolution"] == pytest.approx(0.05) and meta["negate"] == 0
    ox, oy, _ = meta["origin"]  # type: ignore[misc]
    h = img.shape[0]

    def pixel(x: float, y: float) -> int:
        col = int((x - ox) / 0.05)
        row = h - 1 - int((y - oy) / 0.05)
        return int(img[row, col])

    assert pixel(4.99, 0.0) == OCCUPIED and pixel(0.0, -2.99) == OCCUPIED  # walls where they are
    assert pixel(2.5, -1.0) == FREE  # open floor
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporary behind


# -- attitude -----------------------------------------------------------------------------------------


def test_level_points_and_tilt_filter() -> None:
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [0.0, np.radians(5.0), np.radians(40.0)]).as_matrix()
    Rt = tilt_only(R)
    assert np.degrees(Rotation.from_matrix(Rt).as_euler("xyz"))[2] == pytest.approx(0.0, abs=1e-9)
    pts = np.array([[4.0, 0.0, 0.0], [30.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    xy, keep = level_points(pts, Rt, 1.7, 0.2)
    # pitched 5 deg down: the forward beams shorten by cos(5 deg); the 30 m one is below the ground
    assert keep.tolist() == [True, False, True]
    assert xy[0, 0] == pytest.approx(4.0 * np.cos(np.radians(5.0))) and xy[1, 1] == pytest.approx(4.0)
    f = TiltFilter(gain=0.05)
    g_body = Rt.T @ np.array([0.0, 0.0, 9.81])  # at rest, tilted: specific force is gravity, seen tilted
    f.update(0, np.zeros(3), np.array([0.0, 0.0, 9.81]))  # start level (wrong)
    for k in range(1, 400):
        f.update(k * 5_000_000, np.zeros(3), g_body)
    assert f.R is not None
    up = f.R.T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(up @ (g_body / 9.81), -1, 1))) < 0.2


@pytest.fixture(scope="module")
def tilted_walk():  # type: ignore[no-untyped-def]
    from fusionkit.sim import simulate

    return simulate("room", "erratic", 12.0, 0, **{"camera.enabled": False, "lidar.tilt_deg": 5.0,
                                                  "lidar.rate_hz": 10.0, "lidar.beams": 541,
                                                  "gps.enabled": False})


def _ate_2d(est: np.ndarray, ref: np.ndarray) -> float:
    me, mr = est.mean(axis=0), ref.mean(axis=0)
    U, _, Vt = np.linalg.svd((est - me).T @ (ref - mr))
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return float(np.sqrt(np.mean(np.sum(((est - me) @ R.T + mr - ref) ** 2, axis=1))))


def run_tilted_walk(rec, compensate: bool) -> tuple[float, dict[str, int]]:  # type: ignore[no-untyped-def]
    """ATE (m) of hector_lidar on the simulator's walk: levelled with the INS attitude and the scanner's
    5-degree mounting, or matched in the scanner's own plane (what an uncompensated matcher does)."""
    out: list[PoseEstimate] = []
    ctx = NodeContext("hector", lambda port, r: out.append(r))  # type: ignore[arg-type]
    if compensate:
        ctx.tree.set_static("base_link", "scan0", rec.extrinsics["scan0"])
    node = HectorLidar("hector", HectorConfig(attitude="imu" if compensate else "off", laser_frame="scan0",
                                              imu_frame="imu0"), ctx)
    L, ins = rec.laser, rec.ins
    events = [(int(t), 1, k) for k, t in enumerate(L.t_ns)]
    if compensate:
        events += [(int(t), 0, k) for k, t in enumerate(ins.t_ns)]
    for t, kind, k in sorted(events):
        if kind:
            node.process("laser", LaserScan(t, L.angle_min_rad, L.angle_increment_rad, L.ranges_m[k],
                                            L.range_min_m, L.range_max_m, "scan0"))
        else:
            node.process("imu", ImuSample(t, ins.gyro_rad_s[k], ins.accel_m_s2[k], "imu0", ins.quat_xyzw[k]))
    est = np.array([p.p_m[:2] for p in out])
    ref = np.array([rec.T_world_body(p.t_ns)[:2, 3] for p in out])
    return _ate_2d(est, ref), ctx.counters


def test_attitude_compensation_reduces_ate_on_a_tilted_scanner_walk(tilted_walk) -> None:  # type: ignore[no-untyped-def]
    ate_on, counters = run_tilted_walk(tilted_walk, compensate=True)
    ate_off, _ = run_tilted_walk(tilted_walk, compensate=False)
    assert counters["scans_matched"] == len(tilted_walk.laser.t_ns)
    assert ate_on < ate_off  # measured: 0.040 m against 0.062 m
    assert ate_on < 0.06


# -- a pipeline run on the first scans of a CARMEN log ----------------------------------------------------


def test_pipeline_on_freiburg_079_prefix(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """configs/lidar_hector.yaml with ``fusionkit run``'s engine on the first ~150 scans (15 m) of Freiburg 079."""
    import gzip

    from fusionkit.runner import run_pipeline

    src = shared_data("carmen_2d_laser") / "freiburg-079-corrected.log.gz"
    with gzip.open(src, "rt") as f:
        head = [next(f) for _ in range(800)]
    log = tmp_path / "fr079-prefix-corrected.log"
    log.write_text("".join(head))
    out = tmp_path / "run"
    root = Path(__file__).resolve().parents[3]
    result = run_pipeline(root / "configs" / "lidar_hector.yaml", str(log), out, keep_poses=True)
    assert result.summary["status"] == "ok"
    for name in ("trajectory.tum", "trajectory_optimized.tum", "trajectory_graph.tum", "truth.tum", "map.pgm",
                 "map.yaml", "map.png", "run.json"):
        assert (out / name).is_file(), name
    truth = np.loadtxt(out / "truth.tum")
    est = np.loadtxt(out / "trajectory.tum")
    assert len(est) == len(result.poses) > 140
    t_idx = {round(t, 6): k for k, t in enumerate(truth[:, 0])}
    ref = np.array([truth[t_idx[round(t, 6)], 1:3] for t in est[:, 0]])
    assert _ate_2d(est[:, 1:3], ref) < 0.15  # 0.051 m measured (the bound for Intel)
    assert np.all(est[:, 3] == 0.0)
    opt = np.loadtxt(out / "trajectory_optimized.tum")  # loop_closure: one corrected pose per streamed one
    assert np.array_equal(opt[:, 0], est[:, 0])
    assert _ate_2d(opt[:, 1:3], ref) < 0.15
    meta = yaml.safe_load((out / "map.yaml").read_text())
    assert meta["image"] == "map.pgm"
    summary = json.loads((out / "run.json").read_text())
    counters = summary["nodes"]["hector"]["counters"]
    assert counters["scans_matched"] == len(est)
    # the truth-free check chose one of the two for trajectory_optimized.tum
    assert counters.get("loop_result_graph", 0) + counters.get("loop_result_streamed", 0) == 1
