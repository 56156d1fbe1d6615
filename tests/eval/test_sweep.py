"""Frame-rate sweep on the demo pipeline (IMU dead reckoning on synthetic:walk), decimating its IMU."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from fusionkit.cli import main
from fusionkit.commands.pipeline import demo_config_path
from fusionkit.errors import InputError
from fusionkit.eval.sweep import decimating_reader, lost_at, sweep
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader

SOURCE = "synthetic:walk?seconds=8"


def test_decimating_reader_keeps_every_kth_record_of_one_stream_only() -> None:
    seen: list[int] = []
    cls = decimating_reader(SyntheticReader, "imu", 3, seen)
    r = cls(SOURCE, SyntheticConfig())
    full = SyntheticReader(SOURCE, SyntheticConfig())
    imu = [x.t_ns for x in r.iter_stream("imu")]
    assert imu == [x.t_ns for x in full.iter_stream("imu")][::3]
    assert seen == imu
    assert r.streams()["imu"].count == len(imu) == 534  # ceil(1601 / 3)
    assert len(list(r.iter_stream("truth"))) == len(list(full.iter_stream("truth")))
    assert cls.reader_name == "synthetic" and cls.probe(SOURCE)


def test_sweep_finds_where_dead_reckoning_loses_track(tmp_path: Path) -> None:
    rows = sweep(demo_config_path(), SOURCE, "imu", [1, 8], output_dir=tmp_path)
    full, slow = rows
    assert full.rate_hz == pytest.approx(200.0) and slow.rate_hz == pytest.approx(25.0)
    assert full.records_kept == 1601 and slow.records_kept == 201
    assert slow.rot_median_deg == pytest.approx(8 * full.rot_median_deg, rel=0.1)
    assert full.tracking and full.ate_rmse_m < slow.ate_rmse_m
    assert not slow.tracking and "poses not ok" in slow.reason
    assert lost_at(rows) is slow
    assert (tmp_path / "keep_8" / "trajectory.tum").is_file()


def test_cli_sweep_writes_table_and_verdict(tmp_path: Path, capsys: Any) -> None:
    assert main(["sweep", str(demo_config_path()), "-i", SOURCE, "--stream", "imu", "--keep", "1,4",
                 "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # at 50 Hz the dead reckoning's 100-sample start-up calibration eats 2 s of the 8 s walk
    assert "tracking lost at 50.00 Hz (keep every 4" in out and "poses not ok" in out
    lines = (tmp_path / "sweep.csv").read_text().splitlines()
    assert lines[0].startswith("keep_every,records_kept,rate_hz") and len(lines) == 3
    assert "| 4 | 50.00 |" in (tmp_path / "sweep.md").read_text()


def test_sweep_bad_stream_and_keep(tmp_path: Path, capsys: Any) -> None:
    with pytest.raises(InputError, match="no input stream 'camera'"):
        sweep(demo_config_path(), SOURCE, "camera", [1])
    assert main(["sweep", str(demo_config_path()), "-i", SOURCE, "--stream", "imu", "--keep", "1,x",
                 "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--keep" in err[0]
    assert main(["sweep", str(demo_config_path()), "-i", SOURCE, "--stream", "imu", "--keep", "0",
                 "-o", str(tmp_path)]) == 2
    assert "whole numbers >= 1" in capsys.readouterr().err
