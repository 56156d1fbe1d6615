"""`fusionkit eval` of a run directory leaves out placeholder poses (status initializing / lost)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fusionkit.cli import main
from fusionkit.core.types import PoseEstimate
from fusionkit.io.trajectory import TumStreamWriter, t_ns_to_str


def _run_dir(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    q = np.array([0.0, 0.0, 0.0, 1.0])
    with TumStreamWriter(run / "truth.tum") as w:
        for k in range(50):
            w.write(PoseEstimate(k * 100_000_000, np.array([0.1 * k, 0.0, 0.0]), q))
    lines = ["# t_s,status"]
    with TumStreamWriter(run / "trajectory.tum") as w:
        for k in range(50):
            placeholder = k < 10  # a tracker reports its origin until it initializes
            p = np.zeros(3) if placeholder else np.array([0.1 * k, 0.0, 0.0])
            w.write(PoseEstimate(k * 100_000_000, p, q))
            lines.append(f"{t_ns_to_str(k * 100_000_000)},{'initializing' if placeholder else 'ok'}")
    (run / "trajectory_status.csv").write_text("\n".join(lines) + "\n")
    return run


def test_placeholders_are_left_out_unless_asked(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    run = _run_dir(tmp_path)
    assert main(["eval", "--est", str(run), "--align", "none", "--no-plots", "--json"]) == 0
    out = capsys.readouterr().out
    res = json.loads(out[out.index("{"):out.rindex("}") + 1])
    assert res["ate_m"]["rmse"] < 1e-9
    assert any("10 placeholder poses" in n for n in res["notes"])
    assert main(["eval", "--est", str(run), "--align", "none", "--no-plots", "--json", "--keep-placeholders"]) == 0
    out = capsys.readouterr().out
    res = json.loads(out[out.index("{"):out.rindex("}") + 1])
    assert res["ate_m"]["rmse"] > 0.1


def test_run_writes_a_status_per_pose(tmp_path: Path) -> None:
    cfg = Path(__file__).resolve().parents[2] / "configs" / "synthetic_walk_dr.yaml"
    assert main(["run", str(cfg), "-i", "synthetic:walk?seconds=3", "-o", str(tmp_path / "r"), "-q"]) == 0
    status = [ln.split(",") for ln in (tmp_path / "r" / "trajectory_status.csv").read_text().splitlines()[1:]]
    poses = (tmp_path / "r" / "trajectory.tum").read_text().splitlines()[1:]
    assert [s[0] for s in status] == [p.split()[0] for p in poses]
    assert {s[1] for s in status} <= {"ok", "initializing", "lost", "position_only"}
