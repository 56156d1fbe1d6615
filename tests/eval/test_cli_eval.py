"""``fusionkit eval`` end to end: run directories, reports, recordings as reference, bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusionkit.cli import main
from fusionkit.commands.pipeline import demo_config_path
from fusionkit.eval import evaluate
from fusionkit.eval.sources import drop_placeholders
from fusionkit.io.trajectory import Trajectory, read_trajectory, write_tum
from fusionkit.runner import run_pipeline


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: Any) -> Path:
    out = tmp_path_factory.mktemp("demo")
    run_pipeline(demo_config_path(), "synthetic:walk?seconds=8", out)
    return Path(out)


def _one_line_error(capsys: Any) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("fusionkit: error: ")
    return err[0]


def test_eval_of_a_run_directory_writes_report_and_plots(run_dir: Path, capsys: Any) -> None:
    assert main(["eval", "--est", str(run_dir), "--rpe", "1s", "--rpe", "2m"]) == 0
    out = capsys.readouterr().out
    assert "ATE RMSE" in out and "report:" in out
    data = json.loads((run_dir / "eval.json").read_text())
    # the dead reckoning's "initializing" poses (before its biases are calibrated) are placeholders
    est, dropped = drop_placeholders(read_trajectory(run_dir / "trajectory.tum"), run_dir)
    assert dropped > 0
    want = evaluate(est, read_trajectory(run_dir / "truth.tum"))
    assert data["ate_m"]["rmse"] == pytest.approx(want.ate.rmse, rel=1e-12)
    assert [r["delta"] for r in data["rpe"]] == ["1s", "2m"]
    assert 0.5 < data["coverage"]["fraction"] <= 1.0
    md = (run_dir / "eval.md").read_text()
    for name in ("eval_xy.png", "eval_error.png", "eval_axes.png"):
        assert f"]({name})" in md
        assert (run_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_against_a_recording_truth_equals_truth_file(run_dir: Path, capsys: Any) -> None:
    assert main(["eval", "--est", str(run_dir / "trajectory.tum"), "--ref", "synthetic:walk?seconds=8",
                 "--json", "--align", "posyaw"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(["eval", "--est", str(run_dir / "trajectory.tum"), "--ref", str(run_dir / "truth.tum"),
                 "--json", "--align", "posyaw"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["ate_m"]["rmse"] == pytest.approx(b["ate_m"]["rmse"], rel=1e-12)
    assert a["alignment"]["R"][2] == [0.0, 0.0, 1.0]  # position-and-yaw keeps the vertical


def test_eval_kitti_files_with_cli(shared_data: Any, capsys: Any) -> None:
    d = shared_data("evo_test_data")
    assert main(["eval", "--est", str(d / "KITTI_00_ORB.txt"), "--ref", str(d / "KITTI_00_gt.txt"),
                 "--align", "se3", "--rpe", "10m", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert round(data["ate_m"]["rmse"], 5) == 1.30345
    assert data["poses"]["matched"] == 4541


def test_nees_from_a_covariance_file(tmp_path: Path, capsys: Any) -> None:
    rng = np.random.default_rng(7)
    t = np.arange(0, 2000) * 10_000_000
    ref = Trajectory(t, np.stack([np.cos(t / 1e9), np.sin(t / 1e9), 0 * t], axis=1), np.tile([0, 0, 0, 1.0], (2000, 1)))
    est = Trajectory(t, ref.p_m + rng.normal(0, 0.1, ref.p_m.shape), ref.quat_xyzw)
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "est.tum", est)
    rows = [f"{ti / 1e9:.9f}," + ",".join(str(v) for v in (0.01 * np.eye(3)).ravel()) for ti in t]
    (tmp_path / "cov.csv").write_text("# t_s, 3x3 position covariance row-major\n" + "\n".join(rows) + "\n")
    assert main(["eval", "--est", str(tmp_path / "est.tum"), "--ref", str(tmp_path / "ref.tum"), "--align", "none",
                 "--cov", str(tmp_path / "cov.csv"), "-o", str(tmp_path / "rep")]) == 0
    data = json.loads((tmp_path / "rep" / "eval.json").read_text())
    assert data["nees_pos"]["mean"] == pytest.approx(3.0, rel=0.1)
    assert (tmp_path / "rep" / "eval_nees.png").is_file()
    (tmp_path / "cov.csv").write_text("0.0,1,2\n")
    assert main(["eval", "--est", str(tmp_path / "est.tum"), "--ref", str(tmp_path / "ref.tum"),
                 "--cov", str(tmp_path / "cov.csv")]) == 2
    assert "cov.csv:1: expected t_s and 9 or 36 covariance entries" in _one_line_error(capsys)


def test_bad_input_gives_one_line_errors(run_dir: Path, tmp_path: Path, capsys: Any) -> None:
    ref = str(run_dir / "truth.tum")
    assert main(["eval", "--est", str(tmp_path / "missing.tum"), "--ref", ref]) == 2
    assert "missing.tum: no such file" in _one_line_error(capsys)

    bad = tmp_path / "bad.tum"
    bad.write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 x 0 0 0 1\n")
    assert main(["eval", "--est", str(bad), "--ref", ref]) == 2
    assert "bad.tum:2: expected numbers" in _one_line_error(capsys)

    late = read_trajectory(run_dir / "trajectory.tum")
    write_tum(tmp_path / "late.tum", Trajectory(late.t_ns + 10**12, late.p_m, late.quat_xyzw))
    assert main(["eval", "--est", str(tmp_path / "late.tum"), "--ref", ref]) == 2
    assert "no overlapping time" in _one_line_error(capsys)

    write_tum(tmp_path / "two.tum", Trajectory(late.t_ns[:2], late.p_m[:2], late.quat_xyzw[:2]))
    assert main(["eval", "--est", str(tmp_path / "two.tum"), "--ref", ref]) == 2
    assert "se3 alignment needs at least 3 associated poses, got 2" in _one_line_error(capsys)

    assert main(["eval", "--est", str(run_dir / "trajectory.tum")]) == 2
    assert "needs --ref" in _one_line_error(capsys)

    assert main(["eval", "--est", str(run_dir), "--rpe", "10km"]) == 2
    assert "RPE delta '10km'" in _one_line_error(capsys)

    assert main(["eval", "--est", str(run_dir), "--ref", "nowhere/at/all"]) == 2
    assert "nowhere/at/all: no such file" in _one_line_error(capsys)

