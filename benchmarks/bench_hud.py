"""HUD update time on a large lakebed OctoMap, and OctoMap insertion speed, each against a baseline.

Map: a lakebed mapped by a boat along two crossing 1 km transects (2 m sonar swaths) at 0.1 m, built
with OctoMap.  1 km / 0.1 m = 10,000 cells per side: the occupied content spans 14 octree levels
(2**13 < 10,000 <= 2**14) below OctoMap's 16-level root; the tree has about half a million nodes.

HUD update (one pose: frustum and range culling, marker budget 2000, level of detail by octree
depth, add / modify / delete differences) on poses of a wearer standing on the transect, looking
along it and across it.  Baseline: the naive update -- project every occupied leaf, no culling
structure and no level of detail, keep the 2000 nearest on screen.

Load: read the .bt, take the leaves into numpy, build the level-of-detail pyramid (the study's app
took about 30 s to load a map of this size).

Insertion: points per second of OctoMap's own real 3D scan (scan.dat) into OctoMap with ray casting
(``insertPointCloud``: free space along each ray, log-odds and clamping), against OctoMap point by
point from Python (occupied only, no rays) and open3d's ``VoxelGrid.create_from_point_cloud``
(occupied only, no probabilities).

    .venv/bin/python benchmarks/bench_hud.py           # or: benchmarks/run.py hud
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_BODY_OPTICAL, inv_se3, se3
from fusionkit.hud import DisplayModel, HudModel, HudSettings, build_pyramid
from fusionkit.maps import OccupancyParams, OctoMapBuilder, extract_leaves, map_stats, read_octree, write_octree

RES_M = 0.1
LENGTH_M = 1000.0
SWATH_M = 2.0
BUDGET = 2000


def lakebed_points() -> np.ndarray:
    """Bed surface points of two crossing transects; the bed height is a smooth field in metres."""
    s = np.arange(-LENGTH_M / 2, LENGTH_M / 2, RES_M) + RES_M / 2
    w = np.arange(-SWATH_M / 2, SWATH_M / 2, RES_M) + RES_M / 2
    S, W = np.meshgrid(s, w)
    out = []
    for along_x in (True, False):
        x, y = (S, W) if along_x else (W, S)
        z = -3.0 + 1.5 * np.sin(x / 37.0) * np.cos(y / 53.0) + 0.4 * np.sin(x / 7.0 + y / 11.0)
        out.append(np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1))
    return np.concatenate(out)


def build_map() -> OctoMapBuilder:
    b = OctoMapBuilder(OccupancyParams(resolution_m=RES_M))
    pts = lakebed_points()
    b.insert_points(pts)
    return b


def poses(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``T_world_display`` of a wearer on the x transect, 1.7 m above the bed, turning around."""
    out = []
    for _ in range(n):
        x = rng.uniform(-400, 400)
        yaw = rng.uniform(-np.pi, np.pi)
        pitch = rng.uniform(-0.35, 0.05)  # looking down at the bed a little
        R = Rotation.from_euler("ZY", [yaw, -pitch]).as_matrix() @ R_BODY_OPTICAL
        out.append(se3(R, [x, rng.uniform(-0.5, 0.5), 0.0]))
    return out


def naive_update(centers: np.ndarray, sizes: np.ndarray, display: DisplayModel,
                 T_world_display: np.ndarray) -> np.ndarray:
    """Project every occupied leaf; keep the BUDGET nearest on screen (no culling structure, no LOD)."""
    T = inv_se3(T_world_display)
    pc = centers @ T[:3, :3].T + T[:3, 3]
    front = pc[:, 2] > display.near_m
    pc = pc[front]
    uv = display.project(pc)
    size_px = display.focal_px * sizes[front] / pc[:, 2]
    vis = display.in_image(uv, size_px / 2)
    d = np.linalg.norm(pc[vis], axis=1)
    idx = np.flatnonzero(vis)
    if len(idx) > BUDGET:
        idx = idx[np.argpartition(d, BUDGET - 1)[:BUDGET]]
    return idx


def side_by_side(hud: HudModel, centers: np.ndarray, sizes: np.ndarray, display: DisplayModel,
                 ps: list[np.ndarray], rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose times (ms, best of ``rounds``) of ours and of the naive update, on the same poses in
    the same run: each round walks the poses with ours, then with the naive update, so neither
    evicts the other's data from the caches between two of its own updates (as in a running HUD)."""
    po = np.full(len(ps), np.inf)
    pn = np.full(len(ps), np.inf)
    for _ in range(rounds):
        for i, T in enumerate(ps):
            po[i] = min(po[i], timed(lambda T=T: hud.update(T)))
        for i, T in enumerate(ps):
            pn[i] = min(pn[i], timed(lambda T=T: naive_update(centers, sizes, display, T)))
    return po * 1e3, pn * 1e3


def timed(fn: Callable[[], object], repeats: int = 1) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_hud() -> None:
    t0 = time.perf_counter()
    builder = build_map()
    tree = builder.tree()
    t_build = time.perf_counter() - t0
    st = map_stats(tree)
    leaves_all = extract_leaves(tree)
    extent_cells = (np.array(st.metric_max_m) - np.array(st.metric_min_m)) / RES_M
    levels = int(np.ceil(np.log2(extent_cells.max())))
    print(f"map: {st.num_nodes} nodes, {st.num_leaves} leaves ({st.occupied_leaves} occupied), resolution "
          f"{RES_M} m, extent {extent_cells.max() * RES_M:.0f} m = {extent_cells.max():.0f} cells: content spans "
          f"{levels} octree levels; leaf depths {sorted(set(leaves_all.depth.tolist()))}; built in {t_build:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = write_octree(tree, Path(tmp) / "lakebed.bt")
        t0 = time.perf_counter()
        loaded = read_octree(path)
        t_read = time.perf_counter() - t0
        leaves = extract_leaves(loaded)
        t_leaves = time.perf_counter() - t0 - t_read
        pyramid = build_pyramid(leaves)
        t_pyr = time.perf_counter() - t0 - t_read - t_leaves
    print(f"load: read .bt {t_read:.2f} s + leaves to numpy {t_leaves:.2f} s + LOD pyramid {t_pyr:.2f} s = "
          f"{t_read + t_leaves + t_pyr:.2f} s  (study's app: ~30 s)")
    print("  pyramid levels (depth: voxels): "
          + ", ".join(f"{lv.depth}: {len(lv)}" for lv in pyramid.levels))

    display = DisplayModel.from_fov(1280, 720, 60.0)
    hud = HudModel(display, HudSettings(budget=BUDGET, map_range_m=500.0), pyramid=pyramid)
    rng = np.random.default_rng(0)
    ps = poses(200, rng)
    hud.update(ps[0])
    ours = []
    drawn = []
    for T in ps:
        t0 = time.perf_counter()
        up = hud.update(T)
        ours.append(time.perf_counter() - t0)
        drawn.append(len(up.items))
    occ = leaves.occupied
    centers, sizes = leaves.centers_m[occ], leaves.size_m[occ]
    po, pn = side_by_side(hud, centers, sizes, display, ps[:30])
    ours_ms = np.array(ours) * 1e3
    print(f"HUD update ({len(ps)} poses, budget {BUDGET}, {np.mean(drawn):.0f} items drawn on average):")
    print(f"  ours : median {np.median(ours_ms):6.2f} ms, p95 {np.percentile(ours_ms, 95):6.2f} ms, "
          f"max {ours_ms.max():6.2f} ms")
    print(f"  side by side on 30 poses (best of 3 rounds each): ours median {np.median(po):.2f} ms, naive (every "
          f"occupied leaf projected) median {np.median(pn):.2f} ms; naive / ours = {np.median(pn / po):.1f}x "
          f"(median of per-pose ratios)")


def bench_geb079() -> None:
    """The same update on OctoMap's real geb079.bt (a building, 0.08 m), when ../shared/data has it."""
    from fusionkit.testing.pytest_plugin import shared_data_root

    path = shared_data_root() / "octomap_samples" / "geb079.bt"
    if not path.exists():
        print(f"geb079: skipped ({path.name} not found under ../shared/data)")
        return
    t0 = time.perf_counter()
    leaves = extract_leaves(read_octree(path))
    pyramid = build_pyramid(leaves)
    t_load = time.perf_counter() - t0
    display = DisplayModel.from_fov(1280, 720, 60.0)
    hud = HudModel(display, HudSettings(budget=BUDGET), pyramid=pyramid)
    rng = np.random.default_rng(2)
    occ = leaves.occupied
    centers, sizes = leaves.centers_m[occ], leaves.size_m[occ]
    ps = []
    for _ in range(30):
        R = Rotation.from_euler("ZY", [rng.uniform(-np.pi, np.pi), rng.uniform(-0.2, 0.2)]).as_matrix()
        ps.append(se3(R @ R_BODY_OPTICAL, [rng.uniform(-6, 29), rng.uniform(-6, 6), 1.2]))
    po_ms, pn_ms = side_by_side(hud, centers, sizes, display, ps)
    print(f"geb079.bt ({len(leaves)} leaves, {int(occ.sum())} occupied): load + pyramid {t_load:.2f} s; update "
          f"median {np.median(po_ms):.2f} ms (p95 {np.percentile(po_ms, 95):.2f}), naive median {np.median(pn_ms):.2f} "
          f"ms; naive / ours = {np.median(pn_ms / po_ms):.1f}x (30 poses inside the building)")


def scan_points() -> tuple[np.ndarray, str]:
    """OctoMap's real 3D laser scan (``scan.dat``, sensor frame) when ../shared/data has it, else a
    synthetic scan of the same size."""
    import bz2

    from fusionkit.testing.pytest_plugin import shared_data_root

    path = shared_data_root() / "octomap_samples" / "scan.dat.bz2"
    if path.exists():
        with bz2.open(path, "rt") as f:
            pts = np.loadtxt(f, dtype=np.float64).reshape(-1, 3)
        return pts, f"OctoMap's real scan.dat ({len(pts)} points, up to {np.linalg.norm(pts, axis=1).max():.0f} m)"
    rng = np.random.default_rng(1)
    d = rng.normal(size=(88206, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(2.0, 10.0, (len(d), 1)), "a synthetic scan (88206 points, 2-10 m; scan.dat not found)"


def bench_insert() -> None:
    import open3d as o3d

    pts, what = scan_points()
    n = len(pts)
    origin = np.zeros(3)

    def rays() -> None:
        OctoMapBuilder(OccupancyParams(resolution_m=RES_M)).insert_rays(pts, origin)

    def occupied_batch() -> None:
        OctoMapBuilder(OccupancyParams(resolution_m=RES_M)).insert_points(pts)

    sub = pts[:20_000]

    def point_by_point() -> None:
        b = OctoMapBuilder(OccupancyParams(resolution_m=RES_M))
        tree = b._tree
        for p in sub:
            tree.updateNode(p, True, True)
        tree.updateInnerOccupancy()

    def o3d_voxels() -> None:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.geometry.VoxelGrid.create_from_point_cloud(pcd, RES_M)

    rows = [
        ("OctoMap insertPointCloud (rays, free space)", n, timed(rays, 2)),
        ("OctoMap updateNodes batch (occupied only)", n, timed(occupied_batch, 2)),
        ("OctoMap updateNode, one call per point", len(sub), timed(point_by_point, 2)),
        ("open3d VoxelGrid (occupied only)", n, timed(o3d_voxels, 3)),
    ]
    base = rows[0][1] / rows[0][2]
    print(f"insertion of {what}, {RES_M} m voxels:")
    for name, count, t in rows:
        rate = count / t
        print(f"  {name:46s} {rate:12,.0f} points/s  ({rate / base:5.2f}x the ray-cast rate)")


def main() -> None:
    print(f"load average at start: {os.getloadavg()[0]:.1f} (2-core machine shared with other work)")
    bench_hud()
    bench_geb079()
    bench_insert()


if __name__ == "__main__":
    main()
    sys.exit(0)
