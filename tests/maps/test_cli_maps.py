"""``fusionkit map info|convert`` and ``fusionkit hud`` end to end, with one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionkit.cli import main
from fusionkit.io.trajectory import Trajectory, write_trajectory
from fusionkit.maps import OccupancyParams, OctoMapBuilder, read_point_cloud, write_octree
from fusionkit.sim.motion import helmet_walk


def test_map_info_and_convert(shared_data, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    bt = shared_data("octomap_samples") / "geb079.bt"
    assert main(["map", "info", str(bt), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["num_nodes"], info["num_leaves"], info["occupied_leaves"]) == (532566, 428144, 143729)
    assert main(["map", "convert", str(bt), str(tmp_path / "geb.ply")]) == 0
    assert len(read_point_cloud(tmp_path / "geb.ply")) == 143729


def test_map_info_bad_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "robot.bt"
    bad.write_bytes(b"\x00\x01garbage")
    assert main(["map", "info", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "robot.bt: not an OctoMap file" in err


def test_hud_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    walk = helmet_walk(6.0, seed=0)
    t = np.arange(walk.t0_s, walk.t1_s, 0.01)
    traj = Trajectory.from_arrays((t * 1e9).astype(np.int64), walk.position(t), walk.rotation(t).as_quat())
    write_trajectory(tmp_path / "walk.tum", traj, "tum")
    ys, zs = np.meshgrid(np.arange(-4.0, 8.0, 0.1), np.arange(0.0, 3.0, 0.1))
    b = OctoMapBuilder(OccupancyParams(resolution_m=0.1))
    b.insert_points(np.stack([np.full(ys.size, 4.0), ys.ravel(), zs.ravel()], axis=1))
    write_octree(b.tree(), tmp_path / "wall.bt")
    (tmp_path / "hud.yaml").write_text("budget: 300\nmax_rate_hz: 20\ndisplay: {width_px: 640, height_px: 480}\n"
                                       "display_frame: hud\n")
    # the display's optical frame on the head: x right, y down, z forward (body x forward, z up)
    (tmp_path / "frames.yaml").write_text("- {parent: base_link, child: hud, translation_m: [0.1, 0, 0.05], "
                                          "quat_xyzw: [-0.5, 0.5, -0.5, 0.5]}\n")
    (tmp_path / "markers.yaml").write_text("- {id: exit, position_m: [4.0, 1.0, 1.5], priority: 3}\n")
    rc = main(["hud", str(tmp_path / "walk.tum"), "-c", str(tmp_path / "hud.yaml"), "--map", str(tmp_path / "wall.bt"),
               "--markers", str(tmp_path / "markers.yaml"), "--frames", str(tmp_path / "frames.yaml"),
               "-o", str(tmp_path / "out")])
    assert rc == 0
    summary = json.loads((tmp_path / "out" / "hud_summary.json").read_text())
    assert summary["updates"] == 120  # 6 s at the 20 Hz limit
    lines = (tmp_path / "out" / "hud_diffs.jsonl").read_text().splitlines()
    assert len(lines) == 120
    assert 0 < summary["drawn_mean"] <= 300
    assert "poses_no_display_transform" not in summary["counters"]


def test_hud_command_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "walk.tum").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "hud.yaml").write_text("budgett: 10\n")
    assert main(["hud", str(tmp_path / "walk.tum"), "-c", str(tmp_path / "hud.yaml"), "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "budgett" in err
