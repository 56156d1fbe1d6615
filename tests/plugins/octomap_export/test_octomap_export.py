"""The ``octomap_export`` sink: scans placed by interpolated poses, files written at close."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import TransformTree, se3
from fusionkit.core.node import NodeContext
from fusionkit.core.types import STREAM_TYPES, GpsFix, LaserScan, PoseEstimate
from fusionkit.maps import PointCloud, extract_leaves, map_stats, read_datum, read_octree, read_point_cloud
from fusionkit.plugins.octomap_export.config import OctoMapExportConfig
from fusionkit.plugins.octomap_export.node import OctoMapExport
from fusionkit.sim.patterns import make_motion
from fusionkit.sim.scene import room_scene
from fusionkit.testing import check_node_contract

WALL_R_M = 5.0  # a round room: a vertical cylinder wall of radius 5 m around the origin
LASER_Z_M = 1.0


def ranges_to_wall(p_xy: np.ndarray, yaw: float, angles: np.ndarray) -> np.ndarray:
    d = np.stack([np.cos(yaw + angles), np.sin(yaw + angles)], axis=1)
    b = d @ p_xy
    c = p_xy @ p_xy - WALL_R_M**2
    return -b + np.sqrt(b * b - c)


def walk(n: int = 60) -> list[tuple[int, np.ndarray, float]]:
    t = np.arange(n) * 0.1
    return [(int(ti * 1e9), np.array([1.5 * np.cos(0.3 * ti), 1.5 * np.sin(0.3 * ti), 0.0]), 0.5 * ti) for ti in t]


def feed(node: OctoMapExport, *, with_gps: bool = False, laser_frame: str = "laser") -> None:
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    rng = np.random.default_rng(0)
    poses = walk()
    for k, (t_ns, p, yaw) in enumerate(poses):
        q = Rotation.from_euler("z", yaw).as_quat()
        node.process("pose", PoseEstimate(t_ns, p, q, "world", "base_link"))
        if with_gps and k == 5:
            node.process("gps", GpsFix(t_ns, 42.0, -71.0, 30.0))
        if k + 1 < len(poses):  # a scan half-way to the next pose, placed by interpolation
            t1, p1, yaw1 = poses[k + 1]
            ts = (t_ns + t1) // 2
            pm, ym = (p + p1) / 2, (yaw + yaw1) / 2
            r = ranges_to_wall(pm[:2], ym, angles) + rng.normal(0, 0.01, len(angles))
            r[::40] = np.inf  # some beams without a return
            node.process("laser", LaserScan(ts, float(angles[0]), float(angles[1] - angles[0]), r, 0.1, 30.0,
                                            laser_frame))


def make(tmp_path: Path | None, **kw: object) -> tuple[OctoMapExport, NodeContext]:
    tree = TransformTree()
    tree.set_static("base_link", "laser", se3(np.eye(3), [0.0, 0.0, LASER_Z_M]))
    ctx = NodeContext("mapper", lambda port, rec: None, tree, output_dir=tmp_path)
    return OctoMapExport("mapper", OctoMapExportConfig(**kw), ctx), ctx  # type: ignore[arg-type]


def test_contract() -> None:
    check_node_contract(OctoMapExport, record_types={**STREAM_TYPES, "points": PointCloud})


def test_registers_the_points_stream_type(fk_registry) -> None:  # type: ignore[no-untyped-def]
    assert fk_registry.record_types["points"] is PointCloud
    assert fk_registry.nodes["octomap_export"].cls is OctoMapExport


def test_depth_clouds_from_a_body_sensor_in_the_sim_room(tmp_path: Path) -> None:
    """Depth rays of a head-mounted sensor in the simulator's room, placed by the walk's poses."""
    scene = room_scene(seed=1)
    motion = make_motion("circle_in", "walk", seconds=12.0, seed=1)
    T_body_depth = se3(Rotation.from_euler("y", 15, degrees=True).as_matrix(), [0.1, 0.0, 0.05])
    tree = TransformTree()
    tree.set_static("base_link", "depth", T_body_depth)
    ctx = NodeContext("mapper", lambda port, rec: None, tree, output_dir=tmp_path)
    node = OctoMapExport("mapper", OctoMapExportConfig(resolution_m=0.1, max_range_m=12.0), ctx)
    az, el = np.meshgrid(np.radians(np.linspace(-35, 35, 24)), np.radians(np.linspace(-40, 20, 16)))
    D = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    ts = np.arange(motion.t0_s, motion.t1_s, 0.1)
    for k, t in enumerate(ts):
        p, R = motion.position(t), motion.rotation(t).as_matrix()
        t_ns = int(t * 1e9)
        node.process("pose", PoseEstimate(t_ns, p, Rotation.from_matrix(R).as_quat(), "world", "base_link"))
        if k % 2 == 0:  # a depth frame with each second pose, in the sensor's own frame
            T = se3(R, p) @ T_body_depth
            hit = scene.intersect(T[:3, 3], (D @ T[:3, :3].T).astype(np.float32))
            node.process("points", PointCloud(t_ns, D * hit.t_m[:, None].astype(float), np.zeros(3), "depth"))
    # and a tracker's map points, already in the world, seen from nowhere in particular: hits only
    node.process("points", PointCloud(int(ts[-1] * 1e9), np.array([[0.0, 0.0, 2.9]]), None, "world"))
    node.close()
    assert ctx.counters["clouds_inserted"] == len(ts[::2]) + 1
    leaves = extract_leaves(read_octree(tmp_path / "map.bt"))
    occ = leaves.centers_m[leaves.occupied]
    assert len(occ) > 2000
    lo, hi = np.array(scene.room.lo), np.array(scene.room.hi)
    d = np.minimum(occ - lo, hi - occ).min(axis=1)  # distance to the room's walls, floor and ceiling
    for box in scene.furniture:
        blo, bhi = np.array(box.lo), np.array(box.hi)
        out = np.linalg.norm(np.maximum(np.maximum(blo - occ, occ - bhi), 0.0), axis=1)
        d = np.minimum(d, np.where(out > 0, out, np.minimum(occ - blo, bhi - occ).min(axis=1)))
    assert np.mean(np.abs(d) <= 2 * 0.1) >= 0.95


def test_round_room_map_and_files(tmp_path: Path) -> None:
    node, ctx = make(tmp_path, resolution_m=0.1, max_range_m=8.0, point_cloud=["ply", "pcd"], write_ot=True)
    feed(node)
    node.close()
    assert ctx.counters["scans_inserted"] == 59
    tree = read_octree(tmp_path / "map.bt")
    leaves = extract_leaves(tree)
    occ = leaves.centers_m[leaves.occupied]
    assert len(occ) > 250
    r = np.linalg.norm(occ[:, :2], axis=1)
    assert np.mean(np.abs(r - WALL_R_M) <= 2 * 0.1) >= 0.95
    assert np.all(np.abs(occ[:, 2] - LASER_Z_M) <= 0.1)
    # the wearer's path is free space
    for _, p, _ in walk()[::10]:
        node_at = tree.search(p + np.array([0.0, 0.0, LASER_Z_M]))
        assert node_at is not None and not tree.isNodeOccupied(node_at)
    assert map_stats(read_octree(tmp_path / "map.ot")) == map_stats(tree)
    for suffix in (".ply", ".pcd"):
        pts = read_point_cloud(tmp_path / f"map{suffix}")
        assert len(pts) == ctx.counters["occupied_leaves"] == len(occ)
    assert read_datum(tmp_path / "map.bt") is None  # no GPS, no configured datum


def test_probabilities_reach_the_tree(tmp_path: Path) -> None:
    node, _ = make(tmp_path, prob_hit=0.9, prob_miss=0.2, clamping_max=0.95)
    t = node.builder.tree()
    assert (t.getProbHit(), t.getProbMiss(), t.getClampingThresMax()) == pytest.approx((0.9, 0.2, 0.95))


def test_datum_from_gps(tmp_path: Path) -> None:
    node, _ = make(tmp_path, resolution_m=0.2, max_range_m=6.0)
    feed(node, with_gps=True)
    node.close()
    datum = read_datum(tmp_path / "map.bt")
    assert datum is not None and datum.heading_deg == 90.0
    assert json.loads((tmp_path / "map.bt.datum.json").read_text())["format"] == "fusionkit-enu-datum/1"
    # the fix was taken at pose 5: seen from the map's origin, it lies where that pose is
    e, n, u = pymap3d.geodetic2enu(42.0, -71.0, 30.0, datum.latitude_deg, datum.longitude_deg, datum.altitude_m)
    assert [e, n, u] == pytest.approx(walk()[5][1], abs=1e-6)


def test_datum_through_the_gps_sources_enu_frame(tmp_path: Path) -> None:
    node, ctx = make(tmp_path, resolution_m=0.2, max_range_m=6.0)
    yaw = np.radians(30.0)  # the map's x axis points 30 deg north of east
    ctx.tree.set_static("enu", "world", se3(Rotation.from_euler("z", yaw).as_matrix(), [100.0, 50.0, 2.0]))
    feed(node, with_gps=True)
    node.close()
    datum = read_datum(tmp_path / "map.bt")
    assert datum is not None
    assert datum.heading_deg == pytest.approx(60.0)
    e, n, u = pymap3d.geodetic2enu(datum.latitude_deg, datum.longitude_deg, datum.altitude_m, 42.0, -71.0, 30.0)
    assert [e, n, u] == pytest.approx([100.0, 50.0, 2.0], abs=1e-6)  # the map origin, from the gps datum
    assert datum.R_enu_map() == pytest.approx(Rotation.from_euler("z", yaw).as_matrix())
    # a datum given to the gps source explicitly is given here too, and wins over the first fix
    node, ctx = make(tmp_path, resolution_m=0.2, enu_datum={"latitude_deg": 42.001, "longitude_deg": -71.0})
    ctx.tree.set_static("enu", "world", se3(np.eye(3), [0.0, 0.0, 0.0]))
    feed(node, with_gps=True)
    node.close()
    again = read_datum(tmp_path / "map.bt")
    assert again is not None and (again.latitude_deg, again.altitude_m) == pytest.approx((42.001, 0.0))


def test_unknown_laser_frame_and_in_memory_run(tmp_path: Path) -> None:
    node, ctx = make(None)
    feed(node, laser_frame="laser_unknown")
    node.close()
    assert ctx.counters["scans_unknown_frame"] == 59
    assert "scans_inserted" not in ctx.counters
    assert not list(tmp_path.iterdir())


def test_config_rejects_unknown_point_cloud_format() -> None:
    with pytest.raises(ValueError, match="point_cloud: unknown format 'xyz'"):
        OctoMapExportConfig(point_cloud=["xyz"])
