"""An OctoMap from the simulator's own room walk: fusionkit.sim's motion-capture room (walls, floor,
ceiling, five furniture boxes) ray-cast by its scene model along the study's square walk."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusionkit.maps import OccupancyParams, OctoMapBuilder, extract_leaves, map_stats, read_octree, write_octree
from fusionkit.sim.patterns import make_motion
from fusionkit.sim.scene import Box, room_scene

RES_M = 0.08


def boundary_distance(P: np.ndarray, box: Box) -> np.ndarray:
    lo, hi = np.array(box.lo), np.array(box.hi)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - P, P - hi), 0.0), axis=1)
    inside = np.minimum(P - lo, hi - P).min(axis=1)
    return np.where(outside > 0, outside, np.maximum(inside, 0.0))


def test_sim_room_walk_map(tmp_path: Path) -> None:
    scene = room_scene(seed=0)
    motion = make_motion("square_cw", "walk", seconds=25.0, seed=0)
    az, el = np.meshgrid(np.radians(np.linspace(-40, 40, 32)), np.radians(np.linspace(-45, 25, 20)))
    D_body = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    builder = OctoMapBuilder(OccupancyParams(resolution_m=RES_M), max_range_m=12.0)
    ts = np.arange(motion.t0_s, motion.t1_s, 0.25)
    for p, R in zip(motion.position(ts), motion.rotation(ts), strict=True):
        D = R.apply(D_body).astype(np.float32)
        hit = scene.intersect(p, D)
        r = hit.t_m.astype(float) + rng.normal(0.0, 0.02, len(D))
        builder.insert_rays(p + D * r[:, None], p)
    path = write_octree(builder.tree(), tmp_path / "simroom.bt")
    tree = read_octree(path)
    assert map_stats(tree) == map_stats(builder.tree())
    leaves = extract_leaves(tree)
    occ = leaves.centers_m[leaves.occupied]
    assert len(occ) > 5000
    d = boundary_distance(occ, scene.room)
    for box in scene.furniture:
        d = np.minimum(d, boundary_distance(occ, box))
    # coarse (pruned) occupied leaves are at most a few; their centres lie within their own size of a surface
    slack = np.maximum(leaves.size_m[leaves.occupied] - RES_M, 0.0)
    within = float(np.mean(d <= 2 * RES_M + slack))
    assert within >= 0.95, f"{within:.1%} of occupied voxels within two voxels of the simulator's surfaces"
    seen_boxes = sum(int(np.any(boundary_distance(occ, b) <= RES_M)) for b in scene.furniture)
    assert seen_boxes == len(scene.furniture)
