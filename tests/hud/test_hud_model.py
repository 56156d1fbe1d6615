"""The HUD model: projection against OpenCV, the wearer's rotation, culling, budget, level of
detail and add / modify / delete differences."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_BODY_OPTICAL, TransformTree, inv_se3, se3
from fusionkit.hud import DisplayModel, HudModel, HudSettings, Marker, build_pyramid
from fusionkit.hud.model import KIND_VOXEL
from fusionkit.maps import OccupancyParams, OctoMapBuilder, extract_leaves
from fusionkit.sim.motion import helmet_walk

DIST = (-0.28, 0.07, 2e-4, -1e-4, 0.0)
DISPLAY = DisplayModel(1280, 720, 900.0, 905.0, 641.5, 358.2, DIST)
T_HEAD_DISPLAY = se3(Rotation.from_euler("xyz", [1.0, -2.0, 0.5], degrees=True).as_matrix() @ R_BODY_OPTICAL,
                     [0.08, 0.03, 0.05])


def head_tree() -> TransformTree:
    tree = TransformTree()
    tree.set_static("base_link", "hud_optical", T_HEAD_DISPLAY)
    return tree


def points_in_view(T_world_display: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """World points whose (undistorted) pixel is well inside the image, 1-40 m away."""
    uv = rng.uniform([100, 80], [1180, 640], size=(n, 2))
    z = rng.uniform(1.0, 40.0, n)
    x = (uv[:, 0] - DISPLAY.cx) / DISPLAY.fx * z
    y = (uv[:, 1] - DISPLAY.cy) / DISPLAY.fy * z
    P_disp = np.stack([x, y, z], axis=1)
    return P_disp @ T_world_display[:3, :3].T + T_world_display[:3, 3]


def test_projection_matches_opencv_on_truth_poses() -> None:
    rng = np.random.default_rng(0)
    walk = helmet_walk(20.0, seed=2)
    tree = head_tree()
    T_head_display = tree.lookup("base_link", "hud_optical")
    worst = 0.0
    n_drawn = 0
    for t in np.linspace(walk.t0_s, walk.t1_s, 12):
        T_world_head = se3(walk.rotation(t).as_matrix(), walk.position(t))
        T_world_display = T_world_head @ T_head_display
        P = points_in_view(T_world_display, 50, rng)
        hud = HudModel(DISPLAY, tree=tree)
        hud.set_markers([Marker(id=f"m{i}", position_m=tuple(p)) for i, p in enumerate(P)])
        up = hud.update(T_world_display)
        T_dw = inv_se3(T_world_display)
        rvec, _ = cv2.Rodrigues(T_dw[:3, :3])
        ref, _ = cv2.projectPoints(P.reshape(-1, 1, 3), rvec, T_dw[:3, 3], DISPLAY.K, np.array(DIST))
        ref = ref.reshape(-1, 2)
        idx = [int(hud.label(i)[1:]) for i in up.items.ids]
        worst = max(worst, float(np.abs(up.items.uv_px - ref[idx]).max()))
        n_drawn += len(idx)
    assert n_drawn == 12 * 50  # every point was in view and drawn
    assert worst < 1.0, f"HUD projection is {worst:.3f} px from cv2.projectPoints"


def one_marker_uv(T_world_head: np.ndarray, p_world: tuple[float, float, float]) -> np.ndarray:
    tree = head_tree()
    hud = HudModel(DisplayModel.from_fov(1280, 720, 60.0), tree=tree)
    hud.set_markers([Marker(id="target", position_m=p_world)])
    up = hud.update(T_world_head @ tree.lookup("base_link", "hud_optical"))
    assert len(up.items) == 1
    return up.items.uv_px[0]


@pytest.mark.parametrize("angle_deg", [5.0, 15.0])
def test_turning_the_head_moves_markers_the_other_way(angle_deg: float) -> None:
    target = (10.0, 0.5, 1.8)
    T0 = se3(np.eye(3), [0.0, 0.0, 1.7])
    uv0 = one_marker_uv(T0, target)
    # yaw left (counter-clockwise seen from above, z up): the target slides right on the display
    uv_left = one_marker_uv(T0 @ se3(Rotation.from_euler("z", angle_deg, degrees=True).as_matrix(), np.zeros(3)),
                            target)
    uv_right = one_marker_uv(T0 @ se3(Rotation.from_euler("z", -angle_deg, degrees=True).as_matrix(), np.zeros(3)),
                             target)
    assert uv_left[0] > uv0[0] + 10 and uv_right[0] < uv0[0] - 10
    # look up (pitch nose up is a negative rotation about body y): the target sinks down the display
    uv_up = one_marker_uv(T0 @ se3(Rotation.from_euler("y", -angle_deg, degrees=True).as_matrix(), np.zeros(3)),
                          target)
    assert uv_up[1] > uv0[1] + 10
    # and by the amount the angle says (the display sits almost on the rotation axis)
    f = DisplayModel.from_fov(1280, 720, 60.0).fx
    expected = f * (np.tan(np.arctan2(-(0.5 - 0.03), 10 - 0.08) + np.radians(angle_deg))
                    - np.tan(np.arctan2(-(0.5 - 0.03), 10 - 0.08)))
    assert uv_left[0] - uv0[0] == pytest.approx(expected, rel=0.05)


def test_culling_behind_outside_and_range() -> None:
    hud = HudModel(DisplayModel.from_fov(640, 480, 60.0), HudSettings(marker_range_m=3000.0))
    T_world_display = se3(R_BODY_OPTICAL, [0.0, 0.0, 0.0])  # looking along world +x
    hud.set_markers([
        Marker(id="ahead", position_m=(5.0, 0.0, 0.0)),
        Marker(id="behind", position_m=(-5.0, 0.0, 0.0)),
        Marker(id="left_out_of_view", position_m=(1.0, 5.0, 0.0)),
        Marker(id="far_but_in_range", position_m=(2500.0, 10.0, 0.0)),
        Marker(id="too_far", position_m=(4000.0, 0.0, 0.0)),
        Marker(id="too_close", position_m=(0.05, 0.0, 0.0)),
    ])
    up = hud.update(T_world_display)
    assert sorted(hud.label(i) for i in up.items.ids) == ["ahead", "far_but_in_range"]


def test_budget_by_priority_then_distance() -> None:
    rng = np.random.default_rng(1)
    T_world_display = se3(R_BODY_OPTICAL, [0.0, 0.0, 0.0])
    P = points_in_view(T_world_display, 3000, rng)
    prio = np.where(np.arange(3000) < 300, 5, 0)
    hud = HudModel(DISPLAY)  # default budget: 2000
    hud.set_markers([Marker(id=str(i), position_m=tuple(p), priority=int(pr)) for i, (p, pr) in
                     enumerate(zip(P, prio, strict=True))])
    up = hud.update(T_world_display)
    assert len(up.items) == 2000 and up.stats["over_budget"] == 1000
    drawn = {int(hud.label(i)) for i in up.items.ids}
    assert set(range(300)) <= drawn  # every high-priority marker won a place
    low = np.arange(300, 3000)
    d = np.linalg.norm(P[low], axis=1)
    nearest_low = set(low[np.argsort(d)[:1700]].tolist())
    assert drawn - set(range(300)) == nearest_low


def test_diffs_add_modify_delete_with_stable_ids() -> None:
    hud = HudModel(DisplayModel.from_fov(640, 480, 60.0))
    hud.set_markers([Marker(id="a", position_m=(5.0, 0.0, 0.0)), Marker(id="b", position_m=(5.0, 1.5, 0.0))])
    T = se3(R_BODY_OPTICAL, np.zeros(3))
    first = hud.update(T)
    assert sorted(hud.label(i) for i in first.diff.added) == ["a", "b"]
    same = hud.update(T)
    assert len(same.diff.added) == len(same.diff.modified) == len(same.diff.removed) == 0
    turned = hud.update(se3(Rotation.from_euler("z", 3, degrees=True).as_matrix(), np.zeros(3)) @ T)
    assert sorted(hud.label(i) for i in turned.diff.modified) == ["a", "b"]
    away = hud.update(se3(Rotation.from_euler("z", -25, degrees=True).as_matrix(), np.zeros(3)) @ T)
    assert [hud.label(i) for i in away.diff.removed] == ["b"]  # b (to the left) left the view; a stays
    assert [hud.label(i) for i in away.diff.modified] == ["a"]
    assert set(first.items.ids) >= set(away.items.ids)  # ids did not change between updates


def test_markers_in_unknown_and_moving_frames() -> None:
    tree = TransformTree()
    tree.set_static("world", "room", se3(np.eye(3), [1.0, 0.0, 0.0]))
    tree.add_pose("world", "robot1", 0, [5.0, 0.0, 0.0], [0, 0, 0, 1])
    tree.add_pose("world", "robot1", 10**9, [5.0, 2.0, 0.0], [0, 0, 0, 1])
    hud = HudModel(DisplayModel.from_fov(640, 480, 90.0), tree=tree)
    hud.set_markers([
        Marker(id="door", frame="room", position_m=(4.0, 0.0, 0.0)),
        Marker(id="robot", kind="robot", frame="robot1", position_m=(0.0, 0.0, 0.0)),
        Marker(id="ghost", frame="no_such_frame", position_m=(3.0, 0.0, 0.0)),
    ])
    assert hud.counters == {"markers_unknown_frame": 1}
    T = se3(R_BODY_OPTICAL, np.zeros(3))
    at0 = hud.update(T, t_ns=0)
    at1 = hud.update(T, t_ns=10**9)
    uv = {hud.label(i): at0.items.uv_px[k] for k, i in enumerate(at0.items.ids)}
    uv1 = {hud.label(i): at1.items.uv_px[k] for k, i in enumerate(at1.items.ids)}
    assert set(uv) == {"door", "robot"}
    assert uv["door"][0] == pytest.approx(320.0, abs=1e-6)  # 5 m straight ahead
    assert uv1["robot"][0] < uv["robot"][0] - 100  # the robot moved to the wearer's left
    later = hud.update(T, t_ns=5 * 10**9)  # no robot pose then: skipped and counted, not extrapolated
    assert "robot" not in {hud.label(i) for i in later.items.ids}
    assert later.stats["markers_no_transform"] == 1


def plane_map(res: float, x_max: float) -> object:
    """A floor strip z = 0 from x = 1 m to x_max, y in [-4, 4] m, as OctoMap voxels."""
    xs = np.arange(1.0, x_max, res)
    ys = np.arange(-4.0, 4.0, res)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, 0.5 * res)], axis=1)
    b = OctoMapBuilder(OccupancyParams(resolution_m=res))
    b.insert_points(pts)
    return b.tree()


def test_level_of_detail_coarsens_with_distance() -> None:
    res, p_px = 0.2, 4.0
    leaves = extract_leaves(plane_map(res, 420.0))
    pyr = build_pyramid(leaves, num_levels=5)
    display = DisplayModel.from_fov(1280, 720, 60.0)
    f = display.focal_px
    hud = HudModel(display, HudSettings(budget=10**6, lod_pixels=p_px, map_range_m=1000.0), pyramid=pyr)
    T = se3(R_BODY_OPTICAL @ Rotation.from_euler("x", -8, degrees=True).as_matrix(), [0.0, 0.0, 1.7])
    up = hud.update(T)
    vox = up.items.kind == KIND_VOXEL
    ids, depth, rng = up.items.ids[vox], up.items.depth[vox].astype(int), up.items.range_m[vox]
    assert set(depth.tolist()) >= {16, 15, 14}
    med = [np.median(rng[depth == d]) for d in (16, 15, 14)]
    assert med[0] < med[1] < med[2]  # coarser depths further away
    size = res * 2.0 ** (16 - depth)
    coarse = depth < 16
    assert np.all(f * size[coarse] / rng[coarse] <= p_px * 1.001)  # a drawn inner node would not be refined
    # no overlap: no drawn voxel lies inside another drawn voxel
    keys = np.stack([(ids >> 32) & 0xFFFF, (ids >> 16) & 0xFFFF, ids & 0xFFFF], axis=1)
    drawn = {(int(d), *map(int, k)) for d, k in zip(depth, keys, strict=True)}
    for d, k in zip(depth, keys, strict=True):
        for up_d in range(int(d) - 1, 11, -1):
            assert (up_d, *map(int, k >> (int(d) - up_d))) not in drawn
    # and no hole: every finest voxel well inside the view has exactly one drawn voxel covering it
    T_dw = inv_se3(T)
    c = leaves.centers_m[leaves.occupied]
    pc = c @ T_dw[:3, :3].T + T_dw[:3, 3]
    front = pc[:, 2] > 1.0
    uv = display.project(pc[front])
    inside = (uv[:, 0] > 60) & (uv[:, 0] < 1220) & (uv[:, 1] > 60) & (uv[:, 1] < 660)
    k16 = leaves.keys()[leaves.occupied][front][inside]
    assert len(k16) > 1000
    for k in k16[:: max(1, len(k16) // 2000)]:
        covering = sum((d, *map(int, k >> (16 - d))) in drawn for d in range(16, 11, -1))
        assert covering == 1


def test_culling_and_pruning_agree_with_brute_force() -> None:
    """With one level only, the update draws exactly the budget's nearest voxels a naive pass finds."""
    leaves = extract_leaves(plane_map(0.2, 60.0))
    pyr = build_pyramid(leaves, num_levels=1)
    display = DisplayModel.from_fov(1280, 720, 70.0)
    hud = HudModel(display, HudSettings(budget=1500, map_range_m=80.0), pyramid=pyr)
    for yaw in (0.0, 20.0, 75.0):
        T = se3(Rotation.from_euler("z", yaw, degrees=True).as_matrix() @ R_BODY_OPTICAL
                @ Rotation.from_euler("x", -15, degrees=True).as_matrix(), [0.0, 0.0, 1.7])
        up = hud.update(T)
        lv = pyr.levels[0]
        T_dw = inv_se3(T)
        pc = lv.centers_m @ T_dw[:3, :3].T + T_dw[:3, 3]
        d = np.linalg.norm(pc, axis=1)
        ok = (pc[:, 2] > display.near_m) & (d <= 80.0)
        uv = display.project(pc[ok])
        size = display.focal_px * lv.sizes_m[ok] / pc[ok, 2]
        vis = display.in_image(uv, size / 2)
        cand = np.flatnonzero(ok)[vis]
        best = cand[np.argsort(d[cand], kind="stable")[:1500]]
        assert len(up.items) == min(1500, len(cand)) > 0
        assert set(up.items.ids.tolist()) == set(lv.ids[best].tolist())
