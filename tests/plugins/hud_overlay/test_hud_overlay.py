"""The ``hud_overlay`` sink: poses in, the difference stream and overlay frames out."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_BODY_OPTICAL, TransformTree, se3
from fusionkit.core.node import NodeContext
from fusionkit.core.types import CameraFrame, PoseEstimate
from fusionkit.errors import InputError
from fusionkit.maps import OccupancyParams, OctoMapBuilder, write_octree
from fusionkit.plugins.hud_overlay.config import HudOverlayConfig
from fusionkit.plugins.hud_overlay.node import HudOverlay
from fusionkit.testing import check_node_contract


def test_contract() -> None:
    check_node_contract(HudOverlay)


@pytest.fixture
def wall_map(tmp_path: Path) -> Path:
    """A wall of voxels at x = 6 m, y in [-3, 3], z in [0, 2.5]."""
    ys, zs = np.meshgrid(np.arange(-3.0, 3.0, 0.1), np.arange(0.0, 2.5, 0.1))
    b = OctoMapBuilder(OccupancyParams(resolution_m=0.1))
    b.insert_points(np.stack([np.full(ys.size, 6.05), ys.ravel() + 0.05, zs.ravel() + 0.05], axis=1))
    return write_octree(b.tree(), tmp_path / "wall.bt")


def make(tmp_path: Path, **kw: object) -> tuple[HudOverlay, NodeContext]:
    tree = TransformTree()
    tree.set_static("base_link", "hud", se3(R_BODY_OPTICAL, [0.1, 0.0, 0.05]))
    ctx = NodeContext("hud", lambda port, rec: None, tree, output_dir=tmp_path)
    return HudOverlay("hud", HudOverlayConfig(**kw), ctx), ctx  # type: ignore[arg-type]


def pose(t_s: float, yaw_deg: float) -> PoseEstimate:
    q = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat()
    return PoseEstimate(int(t_s * 1e9), np.array([0.0, 0.0, 1.5]), q, "world", "base_link")


def test_diff_stream_replays_to_what_is_drawn(tmp_path: Path, wall_map: Path) -> None:
    node, ctx = make(tmp_path, map=str(wall_map), display_frame="hud", max_rate_hz=10.0, budget=500,
                     markers=[{"id": "exit", "position_m": (6.0, 2.0, 1.0), "priority": 9, "label": "EXIT"}])
    for k in range(40):  # 40 poses 0.1 s apart, each followed by one too soon for the 10 Hz limit
        node.process("pose", pose(k * 0.1, 30.0 * np.sin(k / 8.0)))
        node.process("pose", pose(k * 0.1 + 0.05, 30.0 * np.sin(k / 8.0)))  # too soon: rate-limited
    node.close()
    lines = [json.loads(s) for s in (tmp_path / "hud_diffs.jsonl").read_text().splitlines()]
    assert len(lines) == ctx.counters["updates"] == 40
    shown: dict[str, dict] = {}
    for rec in lines:
        for it in rec["added"]:
            assert it["id"] not in shown
            shown[it["id"]] = it
        for it in rec["modified"]:
            assert it["id"] in shown
            shown[it["id"]] = it
        for vid in rec["removed"]:
            del shown[vid]
        assert len(shown) == rec["drawn"] <= 500  # a display applying the diffs holds exactly what is drawn
    assert any(it["id"] == "exit" for rec in lines for it in rec["added"])
    assert lines[0]["added"][0]["id"] == "exit"  # highest priority first
    assert {it["kind"] for rec in lines for it in rec["added"]} == {"target", "voxel"}


def test_overlay_png_frames(tmp_path: Path, wall_map: Path) -> None:
    node, ctx = make(tmp_path, map=str(wall_map), display_frame="hud", overlay="png",
                     display={"width_px": 320, "height_px": 240, "hfov_deg": 70.0})
    img = np.full((240, 320), 90, np.uint8)
    node.process("camera", CameraFrame(0, "cam0", img))  # before its pose (same time): waits, then drawn
    for k in range(5):
        node.process("pose", pose(k * 0.05, 0.0))
        node.process("camera", CameraFrame(int(k * 0.05e9) + 1000, "cam0", img))
    node.process("camera", CameraFrame(int(3e9), "cam0", img))  # no pose near it: counted, not drawn
    node.close()
    files = sorted((tmp_path / "hud_overlay").glob("*.png"))
    assert len(files) == 6 and ctx.counters["frames_without_pose"] == 1
    assert ctx.counters["overlay_frames"] == 6
    frame = cv2.imread(str(files[-1]))
    assert frame.shape == (240, 320, 3)
    assert (np.abs(frame.astype(int) - 90).sum(axis=2) > 30).mean() > 0.05  # the wall is drawn over the image


def test_overlay_mp4(tmp_path: Path, wall_map: Path) -> None:
    node, _ = make(tmp_path, map=str(wall_map), overlay="mp4", display={"width_px": 160, "height_px": 120})
    for k in range(6):
        node.process("pose", pose(k * 0.05, 0.0))
        node.process("camera", CameraFrame(int(k * 0.05e9), "cam0", np.zeros((120, 160, 3), np.uint8)))
    node.close()
    cap = cv2.VideoCapture(str(tmp_path / "hud_overlay.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6


def test_bad_inputs_are_one_line_errors_or_counted(tmp_path: Path) -> None:
    bad = tmp_path / "bad.bt"
    bad.write_text("not a map\n")
    with pytest.raises(InputError, match=r"bad\.bt: not an OctoMap file"):
        make(tmp_path, map=str(bad))
    empty = write_octree(OctoMapBuilder().tree(), tmp_path / "empty.bt")
    node, ctx = make(tmp_path, map=str(empty), display_frame="no_such_display",
                     markers=[{"id": "m", "frame": "nowhere", "position_m": (1.0, 0.0, 0.0)}])
    node.process("pose", pose(0.0, 0.0))
    node.close()
    assert ctx.counters["map_empty"] == 1
    assert ctx.counters["markers_unknown_frame"] == 1
    assert ctx.counters["poses_no_display_transform"] == 1
    markers = tmp_path / "markers.yaml"
    markers.write_text("markers:\n  - {id: a, position_m: [1, 2]}\n")
    with pytest.raises(InputError, match=r"markers\.yaml: markers\.0\.position_m"):
        make(tmp_path, markers_file=str(markers))


def test_map_in_its_own_frame(tmp_path: Path, wall_map: Path) -> None:
    """The map is kept in its frame and placed through the tree: moved 3 m towards the wearer here."""
    ranges = {}
    for frame in ("world", "map"):
        node, ctx = make(tmp_path / frame, map=str(wall_map), map_frame=frame, display_frame="hud")
        ctx.tree.set_static("world", "map", se3(np.eye(3), [-3.0, 0.0, 0.0]))
        node.process("pose", pose(0.0, 0.0))
        node.close()
        first = json.loads((tmp_path / frame / "hud_diffs.jsonl").read_text().splitlines()[0])
        ranges[frame] = min(it["range_m"] for it in first["added"])
    # the wall's nearest voxel centre: x = 6.05 m in the map, the display 0.1 m ahead of the head at x = 0
    assert ranges["world"] == pytest.approx(6.05 - 0.1, abs=0.06)
    assert ranges["map"] == pytest.approx(3.05 - 0.1, abs=0.06)


def test_map_frame_not_in_tree_hides_the_map(tmp_path: Path, wall_map: Path) -> None:
    node, ctx = make(tmp_path, map=str(wall_map), map_frame="robot_map", display_frame="hud",
                     markers=[{"id": "door", "position_m": (5.0, 0.0, 1.5)}])
    node.process("pose", pose(0.0, 0.0))
    node.process("pose", pose(0.1, 0.0))
    node.close()
    lines = [json.loads(s) for s in (tmp_path / "hud_diffs.jsonl").read_text().splitlines()]
    assert [it["id"] for it in lines[0]["added"]] == ["door"]  # markers still shown, the map is not
    assert ctx.counters["map_no_transform"] == 1 and ctx.counters["updates_without_map_transform"] == 2
