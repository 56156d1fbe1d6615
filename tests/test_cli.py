"""The CLI contract: run, validate, plugins, schema; one-line errors with exit code 2; a killed run
keeps every pose it wrote."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from fusionkit.cli import main
from fusionkit.io.trajectory import read_tum

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "configs").glob("*.yaml"))


def fk(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fusionkit", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_every_config_validates() -> None:
    assert CONFIGS, "configs/ is empty"
    r = fk("validate", *map(str, CONFIGS))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(": ok") == len(CONFIGS)


def test_misspelled_key_exits_2_with_did_you_mean(tmp_path: Path) -> None:
    text = (REPO / "configs" / "synthetic_walk_dr.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("output_decimation:", "output_decimaton:"))
    r = fk("validate", str(bad))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "nodes.dr.params.output_decimaton: unknown key (did you mean 'output_decimation'?)" in lines[0]
    assert "bad.yaml:" in lines[0]


def test_user_mistakes_are_one_line(tmp_path: Path) -> None:
    r = fk("validate", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "cannot read" in r.stderr
    auto = tmp_path / "auto.yaml"
    doc = yaml.safe_load((REPO / "configs" / "synthetic_walk_dr.yaml").read_text())
    doc["input"].update(reader="auto", params={})
    auto.write_text(yaml.safe_dump(doc))
    r = fk("run", str(auto), "--input", "nowhere:at-all", "--output", str(tmp_path / "o"))
    assert r.returncode == 2 and "no reader recognises this input" in r.stderr
    assert "Traceback" not in r.stderr
    r = fk("schema", "imu_deadrekoning")
    assert r.returncode == 2 and "did you mean 'imu_deadreckoning'" in r.stderr


def test_plugins_lists_builtins_and_contributed() -> None:
    r = fk("plugins", "--json")
    assert r.returncode == 0, r.stderr
    rows = {row["name"]: row for row in json.loads(r.stdout)}
    assert rows["imu_deadreckoning"]["origin"] == "built-in"
    assert rows["synthetic"]["kind"] == "reader"
    assert rows["wheel_odometry"]["origin"].startswith("fusionkit-wheelodom")
    assert rows["wheel_odometry"]["kind"] == "source"


def test_schema_is_json_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schema", "imu_deadreckoning"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["type"] == "object"
    assert schema["additionalProperties"] is False
    assert "description" in schema["properties"]["gyro_noise_density"]


def test_run_writes_trajectory_and_run_json(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", str(REPO / "configs" / "synthetic_walk_dr.yaml"), "--input",
                 "synthetic:walk?seconds=5", "--output", str(out), "-q"]) == 0
    traj = read_tum(out / "trajectory.tum")
    summary = json.loads((out / "run.json").read_text())
    assert summary["status"] == "ok"
    assert summary["streams"]["imu"]["delivered"] == 1001
    assert summary["poses_written"] == len(traj) > 0
    assert summary["nodes"]["dr"]["calls"] == 1001
    assert summary["nodes"]["dr"]["time_s"] > 0
    assert (out / "truth.tum").exists()
    assert list(traj.t_ns) == sorted(traj.t_ns)
    rows = [ln.split(",") for ln in (out / "trajectory_cov.csv").read_text().splitlines() if not ln.startswith("#")]
    assert rows and all(len(r) == 37 for r in rows)
    assert {r[0] for r in rows} <= {ln.split()[0] for ln in (out / "trajectory.tum").read_text().splitlines()[1:]}


def test_killed_run_keeps_every_pose(tmp_path: Path) -> None:
    """A live-paced run killed with SIGKILL leaves a valid file: a prefix of the complete run."""
    cfg = tmp_path / "live.yaml"
    text = (REPO / "configs" / "synthetic_walk_dr.yaml").read_text().replace("mode: offline", "mode: live")
    cfg.write_text(text)
    full = tmp_path / "full"
    assert main(["run", str(REPO / "configs" / "synthetic_walk_dr.yaml"), "-i", "synthetic:walk?seconds=20",
                 "-o", str(full), "-q"]) == 0
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "fusionkit", "run", str(cfg), "-i", "synthetic:walk?seconds=20",
                             "-o", str(out), "-q"], cwd=REPO)
    deadline = time.monotonic() + 60
    traj_file = out / "trajectory.tum"
    while time.monotonic() < deadline:
        if traj_file.exists() and traj_file.read_text().count("\n") > 20:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    text = traj_file.read_text()
    assert text.endswith("\n"), "a kill between writes must never leave half a line"
    killed = read_tum(traj_file)
    complete = read_tum(full / "trajectory.tum")
    assert 20 <= len(killed) < len(complete)
    full_lines = (full / "trajectory.tum").read_text().splitlines()
    assert text.splitlines() == full_lines[: len(text.splitlines())]
    assert not (out / "run.json").exists()  # never half-written: run.json appears only at the end


def test_demo_runs(tmp_path: Path) -> None:
    r = fk("demo", "--seconds", "5", "--output", str(tmp_path / "demo"))
    assert r.returncode == 0, r.stderr
    assert "poses written" in r.stdout
    assert "ATE RMSE" in r.stdout and "no scale fitted" in r.stdout
    assert read_tum(tmp_path / "demo" / "trajectory.tum").t_ns.size > 0
