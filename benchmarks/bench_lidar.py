"""hector_lidar speed: scans per second for 1080-beam scans on one core, side by side with baselines.

Run:  OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_lidar.py [--scans N]
      [--carmen ../shared/data/carmen_2d_laser]

A 40 Hz scanner (1080 beams over 270 deg) walks 0.5 m/s through a ray-cast room of line segments.
Printed, measured in this one run on the same scans:

* ``hector_lidar``: the full step (levelled points in, multi-resolution Gauss-Newton, map update past
  the thresholds, correlative search only on a poor match: the default config);
* ``single-level GN``: the same matcher with one map level (no coarse-to-fine);
* ``bare grid update``: only integrating every scan into the three-level grid at the true pose.

With ``--carmen``: the ATE RMSE (after SE2 alignment) on each CARMEN log with configs/lidar_hector.yaml's
matcher settings, and scans per second there (long: minutes per log; Freiburg 079 about ten).
With ``loop_closure: true`` (the YAML's setting) the loop-closed ATE of the optimised graph is printed
too (``trajectory_graph.tum`` of a run), the truth-free map conflict of the graph and of the streamed
poses, and the ATE of the one the node chose for ``trajectory_optimized.tum``.
``--odometry-noise 0.05`` adds a simulated wheel-odometry prior (a what-if, not scan matching alone).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fusionkit.plugins.hector_lidar.config import HectorConfig
from fusionkit.plugins.hector_lidar.grid import MultiResGrid
from fusionkit.plugins.hector_lidar.slam import HectorSlam

SEGMENTS = np.array([[-8, -5, 8, -5], [8, -5, 8, 5], [8, 5, -8, 5], [-8, 5, -8, -5], [1, 0.5, 1.6, 0.5],
                     [1.6, 0.5, 1.6, 1.1], [1.6, 1.1, 1, 1.1], [1, 1.1, 1, 0.5], [-3, -5, -3, -3.8],
                     [-3, -3.8, -2.2, -3.8], [4, 5, 4, 3], [-6, 2, -5, 2]], dtype=float)


def raycast(xi: np.ndarray, beams: int, rng: np.random.Generator) -> np.ndarray:
    fov = np.radians(270.0)
    ang = xi[2] - fov / 2 + fov / (beams - 1) * np.arange(beams)
    d = np.column_stack((np.cos(ang), np.sin(ang)))
    p, q = SEGMENTS[:, :2], SEGMENTS[:, 2:] - SEGMENTS[:, :2]
    cross = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    w = p[None] - xi[None, None, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / cross
        s = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / cross
    r = np.where((np.abs(cross) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1), t, np.inf).min(axis=1)
    r = r + rng.normal(0, 0.01, beams)
    a = -fov / 2 + fov / (beams - 1) * np.arange(beams)
    ok = np.isfinite(r)
    return np.column_stack((r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])))


def walk(n: int) -> list[np.ndarray]:
    t = np.arange(n) / 40.0
    return [np.array([-4 + 0.5 * tk, 0.8 * np.sin(0.3 * tk), 0.3 * np.sin(0.5 * tk)]) for tk in t]


def time_slam(config: HectorConfig, scans: list[np.ndarray], first: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Wall and CPU seconds (this process) of the steps, and the poses."""
    slam = HectorSlam(config, initial_pose=first)
    est = []
    t0, c0 = time.perf_counter(), time.process_time()
    for pts in scans:
        est.append(slam.step(pts).xi)
    return time.perf_counter() - t0, time.process_time() - c0, np.array(est)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=400)
    ap.add_argument("--beams", type=int, default=1080)
    ap.add_argument("--carmen", type=Path, default=None, help="folder with the CARMEN logs (ATE per log)")
    ap.add_argument("--odometry-noise", type=float, default=None,
                    help="CARMEN only: also feed a simulated odometry prior, the reference's scan-to-scan "
                         "motion with this relative noise (e.g. 0.05) -- NOT scan matching alone")
    ap.add_argument("--logs", default="intel,freiburg-079,csail", help="CARMEN logs to run, comma separated")
    ap.add_argument("--out", type=Path, default=None,
                    help="CARMEN only: write each log's map files and trajectory_optimized.tum into OUT/LOG")
    ap.add_argument("--graph-only", action="store_true",
                    help="CARMEN only: run the graph back end (GraphSlam, the YAML's loop_* settings) alone on the "
                         "scans, every scan a node, started at the first reference pose; no Hector front end")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="CARMEN only: override a hector parameter of configs/lidar_hector.yaml (YAML value)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    poses = walk(args.scans)
    scans = [raycast(xi, args.beams, rng) for xi in poses]
    truth = np.array(poses)
    rows = []
    t, c, est = time_slam(HectorConfig(), scans, poses[0])
    rows.append(("hector_lidar (3 levels)", t, c, np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, 1)))))
    t1, c1, est1 = time_slam(HectorConfig(levels=1), scans, poses[0])
    rows.append(("single-level GN", t1, c1, np.sqrt(np.mean(np.sum((est1[:, :2] - truth[:, :2]) ** 2, 1)))))
    g = MultiResGrid(0.05, 3, 40.0, 0.9, 0.4, 8.0)
    t0, c0 = time.perf_counter(), time.process_time()
    for xi, pts in zip(poses, scans, strict=True):
        cs, sn = np.cos(xi[2]), np.sin(xi[2])
        w = np.column_stack((cs * pts[:, 0] - sn * pts[:, 1] + xi[0], sn * pts[:, 0] + cs * pts[:, 1] + xi[1]))
        g.integrate(xi[:2], w, np.ones(len(w), bool))
    rows.append(("bare grid update (every scan)", time.perf_counter() - t0, time.process_time() - c0, float("nan")))
    n = len(scans)
    print(f"{n} scans of {args.beams} beams, 40 Hz walk at 0.5 m/s (one process; set OMP_NUM_THREADS=1)")
    print("scans/s by wall clock and by this process's CPU time (the CPU figure is the one that a loaded machine "
          "does not inflate)")
    print(f"{'':32s} {'scans/s':>9s} {'CPU scans/s':>12s} {'CPU ratio to ours':>18s} {'position RMSE m':>16s}")
    for name, tt, cc, err in rows:
        print(f"{name:32s} {n / tt:9.1f} {n / cc:12.1f} {c / cc:18.2f} {err:16.4f}")
    if args.carmen is not None:
        if args.graph_only:
            graph_only(args.carmen, args.logs.split(","), args.set, args.out)
        else:
            carmen(args.carmen, args.logs.split(","), args.odometry_noise, args.set, args.out)


def carmen(folder: Path, logs: list[str], odometry_noise: float | None, overrides: list[str],
           out_root: Path | None = None) -> None:
    import yaml

    from fusionkit.core.node import NodeContext
    from fusionkit.core.types import PoseEstimate
    from fusionkit.plugins.carmen.config import CarmenConfig
    from fusionkit.plugins.carmen.reader import CarmenReader
    from fusionkit.plugins.hector_lidar.node import HectorLidar
    from fusionkit.plugins.hector_lidar.slam import compose, relative

    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "lidar_hector.yaml").read_text())
    params = cfg["nodes"]["hector"]["params"]
    for item in overrides:
        key, _, value = item.partition("=")
        params[key] = yaml.safe_load(value)
    if odometry_noise is not None:
        print(f"with a simulated odometry prior: reference motion + {odometry_noise:.0%} noise (+1 cm, 0.5 deg)")
    for name in logs:
        reader = CarmenReader(str(folder / f"{name}-corrected.log.gz"), CarmenConfig())
        out: list = []
        run_dir = None if out_root is None else out_root / name
        if run_dir is not None:
            run_dir.mkdir(parents=True, exist_ok=True)
        ctx = NodeContext("hector", lambda port, rec, out=out: out.append(rec), output_dir=run_dir)
        for parent, child, T in reader.frames():
            ctx.tree.set_static(parent, child, T)
        node = HectorLidar("hector", HectorConfig(**{**params, "write_map": run_dir is not None}), ctx)
        ref = list(reader.iter_stream("scan_pose"))
        truth = {p.t_ns: p.p_m[:2] for p in ref}
        rng = np.random.default_rng(0)
        xy_yaw = [np.array([p.p_m[0], p.p_m[1], 2 * np.arctan2(p.quat_xyzw[2], p.quat_xyzw[3])]) for p in ref]
        odo = xy_yaw[0].copy()
        odo_track: list[np.ndarray] = []
        t0 = time.perf_counter()
        for k, scan in enumerate(reader.iter_stream("laser")):
            if odometry_noise is not None:
                d = relative(xy_yaw[max(k - 1, 0)], xy_yaw[k])
                sig = odometry_noise * np.abs(d) + np.array([0.01, 0.01, np.radians(0.5)])
                odo = compose(odo, d + rng.normal(0.0, sig))
                odo_track.append(odo[:2].copy())
                q = np.array([0.0, 0.0, np.sin(odo[2] / 2), np.cos(odo[2] / 2)])
                node.process("prior", PoseEstimate(scan.t_ns, np.array([odo[0], odo[1], 0.0]), q))
            node.process("laser", scan)
        dt = time.perf_counter() - t0
        err = ate_errors(np.array([p.p_m[:2] for p in out]), np.array([truth[p.t_ns] for p in out]))
        extra = ""
        if odo_track:
            odo_err = ate_errors(np.array(odo_track), np.array([p[:2] for p in xy_yaw]))
            extra = f"; the odometry prior alone: {np.sqrt(np.mean(odo_err**2)):.3f} m"
        t1 = time.perf_counter()
        node.close()  # with loop_closure: optimises the pose graph (node.optimized, one row per scan)
        if node.optimized is not None and node.graph_poses is not None:
            ref_xy = np.array([truth[p.t_ns] for p in out])
            opt = ate_errors(node.optimized[:, :2], ref_xy)
            gra = ate_errors(node.graph_poses[:, :2], ref_xy)
            g = node.graph
            assert g is not None
            cg, cs = node.conflict["graph"].fraction, node.conflict["streamed"].fraction
            extra += (f"; loop-closed graph ({g.loops} closures, {g.rejected_inconsistent} removed as "
                      f"inconsistent, {len(g.ambiguous_steps)} aliased steps; "
                      f"finish {time.perf_counter() - t1:.1f} s): "
                      f"ATE RMSE {np.sqrt(np.mean(gra**2)):.3f} m (max {gra.max():.3f}); map conflict graph "
                      f"{cg:.4f}, streamed {cs:.4f} -> trajectory_optimized.tum = "
                      f"{'graph' if node.chose_graph else 'streamed'}: ATE RMSE {np.sqrt(np.mean(opt**2)):.3f} m "
                      f"(max {opt.max():.3f})")
        print(f"{name}: {len(out)} scans, streamed ATE RMSE {np.sqrt(np.mean(err**2)):.3f} m "
              f"(max {err.max():.3f}), {len(out) / dt:.1f} scans/s{extra}")


def graph_only(folder: Path, logs: list[str], overrides: list[str], out_root: Path | None = None) -> None:
    import yaml

    from fusionkit.core.node import NodeContext
    from fusionkit.plugins.carmen.config import CarmenConfig
    from fusionkit.plugins.carmen.reader import CarmenReader
    from fusionkit.plugins.hector_lidar.graphslam import GraphSlam
    from fusionkit.plugins.hector_lidar.node import HectorLidar, graph_config

    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "lidar_hector.yaml").read_text())
    params = cfg["nodes"]["hector"]["params"]
    for item in overrides:
        key, _, value = item.partition("=")
        params[key] = yaml.safe_load(value)
    config = HectorConfig(**{**params, "write_map": False})
    for name in logs:
        reader = CarmenReader(str(folder / f"{name}-corrected.log.gz"), CarmenConfig())
        ctx = NodeContext("hector", lambda port, rec: None)
        for parent, child, T in reader.frames():
            ctx.tree.set_static(parent, child, T)
        node = HectorLidar("hector", config, ctx)  # only for its scan-to-points conversion
        ref = list(reader.iter_stream("scan_pose"))
        xy_yaw = np.array([[p.p_m[0], p.p_m[1], 2 * np.arctan2(p.quat_xyzw[2], p.quat_xyzw[3])] for p in ref])
        g = GraphSlam(graph_config(config), initial_pose=xy_yaw[0])
        t0 = time.perf_counter()
        for scan in reader.iter_stream("laser"):
            pts = node._points(scan)
            assert pts is not None
            g.add(pts[:, :2])
        t1 = time.perf_counter()
        P = g.finish()
        online = time.perf_counter() - t0
        err = ate_errors(P[:, :2], xy_yaw[:, :2])
        print(f"{name} (graph back end alone): {len(P)} scans, ATE RMSE {np.sqrt(np.mean(err**2)):.3f} m "
              f"(max {err.max():.3f}); {g.loops} closures, {g.rejected_inconsistent} removed, "
              f"{len(g.ambiguous_steps)} aliased steps ({g.swapped_steps} swapped); "
              f"{len(P) / (t1 - t0):.1f} scans/s online, finish {online - (t1 - t0):.1f} s")
        if out_root is not None:  # the map rebuilt from the loop-closed poses, and the poses (x y yaw)
            from fusionkit.plugins.hector_lidar.mapio import write_map
            from fusionkit.plugins.hector_lidar.matcher import transform_points

            run_dir = out_root / f"{name}_graph_only"
            run_dir.mkdir(parents=True, exist_ok=True)
            grid = MultiResGrid(config.resolution_m, 1, config.initial_size_m, config.p_occupied, config.p_free,
                                config.logodds_clamp)
            for xi, pts in zip(g.poses, g.pts, strict=True):
                grid.integrate(xi[:2], transform_points(xi, pts), np.ones(len(pts), bool))
            write_map(grid.finest, run_dir, "map")
            np.savetxt(run_dir / "poses_xy_yaw.txt", P, fmt="%.6f")


def ate_errors(E: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Position errors (m) of ``E`` against ``R`` (N, 2) after the best rigid 2-D alignment (Umeyama)."""
    me, mr = E.mean(0), R.mean(0)
    U, _, Vt = np.linalg.svd((E - me).T @ (R - mr))
    Rot = Vt.T @ np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return np.asarray(np.linalg.norm((E - me) @ Rot.T + mr - R, axis=1))


if __name__ == "__main__":
    main()
