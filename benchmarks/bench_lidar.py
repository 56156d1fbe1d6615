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
matcher settings, and scans per second there (long: minutes per log).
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


def time_slam(config: HectorConfig, scans: list[np.ndarray], first: np.ndarray) -> tuple[float, np.ndarray]:
    slam = HectorSlam(config, initial_pose=first)
    est = []
    t0 = time.perf_counter()
    for pts in scans:
        est.append(slam.step(pts).xi)
    return time.perf_counter() - t0, np.array(est)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=400)
    ap.add_argument("--beams", type=int, default=1080)
    ap.add_argument("--carmen", type=Path, default=None, help="folder with the CARMEN logs (ATE per log)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    poses = walk(args.scans)
    scans = [raycast(xi, args.beams, rng) for xi in poses]
    truth = np.array(poses)
    rows = []
    t, est = time_slam(HectorConfig(), scans, poses[0])
    rows.append(("hector_lidar (3 levels)", t, np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, 1)))))
    t1, est1 = time_slam(HectorConfig(levels=1), scans, poses[0])
    rows.append(("single-level GN", t1, np.sqrt(np.mean(np.sum((est1[:, :2] - truth[:, :2]) ** 2, 1)))))
    g = MultiResGrid(0.05, 3, 40.0, 0.9, 0.4, 8.0)
    t0 = time.perf_counter()
    for xi, pts in zip(poses, scans, strict=True):
        c, s = np.cos(xi[2]), np.sin(xi[2])
        w = np.column_stack((c * pts[:, 0] - s * pts[:, 1] + xi[0], s * pts[:, 0] + c * pts[:, 1] + xi[1]))
        g.integrate(xi[:2], w, np.ones(len(w), bool))
    t2 = time.perf_counter() - t0
    rows.append(("bare grid update (every scan)", t2, float("nan")))
    n = len(scans)
    print(f"{n} scans of {args.beams} beams, 40 Hz walk at 0.5 m/s (one process; set OMP_NUM_THREADS=1)")
    print(f"{'':32s} {'scans/s':>9s} {'ratio to ours':>14s} {'position RMSE m':>16s}")
    for name, tt, err in rows:
        print(f"{name:32s} {n / tt:9.1f} {t / tt:14.2f} {err:16.4f}")
    if args.carmen is not None:
        carmen(args.carmen)


def carmen(folder: Path) -> None:
    import yaml

    from fusionkit.core.node import NodeContext
    from fusionkit.plugins.carmen.config import CarmenConfig
    from fusionkit.plugins.carmen.reader import CarmenReader
    from fusionkit.plugins.hector_lidar.node import HectorLidar

    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs" / "lidar_hector.yaml").read_text())
    params = cfg["nodes"]["hector"]["params"]
    for name in ("intel", "freiburg-079", "csail"):
        reader = CarmenReader(str(folder / f"{name}-corrected.log.gz"), CarmenConfig())
        out: list = []
        ctx = NodeContext("hector", lambda port, rec, out=out: out.append(rec))
        for parent, child, T in reader.frames():
            ctx.tree.set_static(parent, child, T)
        node = HectorLidar("hector", HectorConfig(**params), ctx)
        truth = {p.t_ns: p.p_m[:2] for p in reader.iter_stream("scan_pose")}
        t0 = time.perf_counter()
        for scan in reader.iter_stream("laser"):
            node.process("laser", scan)
        dt = time.perf_counter() - t0
        E = np.array([p.p_m[:2] for p in out])
        R = np.array([truth[p.t_ns] for p in out])
        me, mr = E.mean(0), R.mean(0)
        U, _, Vt = np.linalg.svd((E - me).T @ (R - mr))
        Rot = Vt.T @ np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        err = np.linalg.norm((E - me) @ Rot.T + mr - R, axis=1)
        print(f"{name}: {len(out)} scans, ATE RMSE {np.sqrt(np.mean(err**2)):.3f} m (max {err.max():.3f}), "
              f"{len(out) / dt:.1f} scans/s")


if __name__ == "__main__":
    main()
