"""An OctoMap built from depth rays of a simulated helmet walk through a room of known geometry.

The walk is :func:`fusionkit.sim.motion.helmet_walk`; the room (walls, floor, ceiling and boxes) is
defined here and ray-cast exactly (slab method), with seeded range noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.maps import OccupancyParams, OctoMapBuilder, extract_leaves, map_stats, read_octree, write_octree
from fusionkit.sim.motion import helmet_walk

RES_M = 0.08
ROOM = (np.array([-4.0, -2.0, 0.0]), np.array([4.0, 6.0, 3.0]))  # the walk circles (0, 2.1) with radius 2.1
BOXES = [
    (np.array([2.8, 4.6, 0.0]), np.array([3.8, 5.8, 0.9])),
    (np.array([-3.8, -1.0, 0.0]), np.array([-3.0, 1.5, 0.75])),
    (np.array([-1.0, -1.8, 0.0]), np.array([0.6, -1.0, 1.8])),
]


def cast(origin: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Distance along unit rays D (N, 3) from origin (inside the room) to the first surface."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / D
        lo, hi = ROOM
        t = np.where(D > 0, (hi - origin) * inv, (lo - origin) * inv)
        t = np.where(np.isfinite(t), t, np.inf).min(axis=1)
        for blo, bhi in BOXES:
            t1, t2 = (blo - origin) * inv, (bhi - origin) * inv
            tnear = np.nanmax(np.minimum(t1, t2), axis=1)
            tfar = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tnear <= tfar) & (tnear > 0) & (tnear < t)
            t = np.where(hit, tnear, t)
    return t


def surface_distance(P: np.ndarray) -> np.ndarray:
    """Distance of points (N, 3) to the nearest true surface (room boundary or a box face)."""
    def to_boundary(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        outside = np.linalg.norm(np.maximum(np.maximum(lo - P, P - hi), 0.0), axis=1)
        inside = np.minimum(P - lo, hi - P).min(axis=1)
        return np.where(outside > 0, outside, np.maximum(inside, 0.0))

    d = to_boundary(*ROOM)
    for blo, bhi in BOXES:
        d = np.minimum(d, to_boundary(blo, bhi))
    return d


def depth_rays() -> np.ndarray:
    """Unit ray directions (N, 3) of a 32 x 20 depth sensor, 90 x 60 deg, looking along body x."""
    az = np.radians(np.linspace(-45, 45, 32))
    el = np.radians(np.linspace(-30, 30, 20))
    A, E = np.meshgrid(az, el)
    D = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    return D


@pytest.fixture(scope="module")
def room_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, OctoMapBuilder, np.ndarray]:
    rng = np.random.default_rng(3)
    walk = helmet_walk(30.0, seed=1)
    D_body = depth_rays()
    builder = OctoMapBuilder(OccupancyParams(resolution_m=RES_M), max_range_m=12.0)
    times = np.arange(walk.t0_s, walk.t1_s, 0.25)
    pos = walk.position(times)
    rots = walk.rotation(times)
    # the sensor looks down a little (20 deg) so the floor and the boxes are seen too
    R_body_sensor = Rotation.from_euler("y", 20, degrees=True)
    for p, R in zip(pos, rots, strict=True):
        D = (R * R_body_sensor).apply(D_body)
        r = cast(p, D) + rng.normal(0.0, 0.02, len(D))
        builder.insert_rays(p + D * r[:, None], p)
    out = write_octree(builder.tree(), tmp_path_factory.mktemp("room") / "room.bt")
    return out, builder, pos


def finest_centers(tree) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Centres of every finest-resolution voxel of every occupied leaf (pruned leaves expanded)."""
    leaves = extract_leaves(tree)
    c_occ, s_occ = leaves.centers_m[leaves.occupied], leaves.size_m[leaves.occupied]
    fine = np.isclose(s_occ, RES_M)
    out = [c_occ[fine]]
    for c, s in zip(c_occ[~fine], s_occ[~fine], strict=True):
        n = round(float(s) / RES_M)
        g = (np.arange(n) - (n - 1) / 2.0) * RES_M
        out.append(c + np.stack(np.meshgrid(g, g, g), axis=-1).reshape(-1, 3))
    return np.concatenate(out)


def test_room_map_matches_true_geometry(room_map: tuple[Path, OctoMapBuilder, np.ndarray]) -> None:
    path, builder, pos = room_map
    tree = read_octree(path)  # the .bt opens in the OctoMap library
    st = map_stats(tree)
    assert st.resolution_m == pytest.approx(RES_M)
    assert st == map_stats(builder.tree())
    occ = finest_centers(tree)
    assert len(occ) > 10_000  # walls, floor, ceiling and boxes seen: not a near-empty map
    d = surface_distance(occ)
    within = float(np.mean(d <= 2 * RES_M))
    assert within >= 0.95, f"only {within:.1%} of occupied voxels within two voxels of a true surface"
    # and the place the wearer walked through is free space, not unknown or occupied
    for p in pos[::10]:
        node = tree.search(p)
        assert node is not None and not tree.isNodeOccupied(node)


def test_every_box_is_seen(room_map: tuple[Path, OctoMapBuilder, np.ndarray]) -> None:
    path, _, _ = room_map
    occ = finest_centers(read_octree(path))
    for blo, bhi in BOXES:
        near_box = np.all((occ >= blo - 2 * RES_M) & (occ <= bhi + 2 * RES_M), axis=1)
        assert near_box.sum() > 50
