"""configs/helmet_vio.yaml runs unedited on a recorded EuRoC folder (as `fusionkit simulate` writes one), not
only on the synthetic reader: ``reader: auto`` and an IMU stream named ``imu`` or ``imu0``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fusionkit.core.config import StreamDecl
from fusionkit.runner import run_pipeline
from fusionkit.sim import simulate
from fusionkit.sim.euroc import write_euroc

REPO = Path(__file__).resolve().parents[3]


def test_stream_source_list_takes_the_first_the_recording_has() -> None:
    d = StreamDecl(type="imu", source=["imu", "imu0"])
    assert d.source_in({"imu0": 1, "cam0": 2}, "imu") == "imu0"
    assert d.source_in({"imu": 1, "imu0": 2}, "imu") == "imu"
    assert d.source_in({}, "imu") == "imu"  # none offered: the first, so the error names it
    assert StreamDecl(type="imu").source_in({}, "x") == "x"
    assert StreamDecl(type="imu", source="imu2").source_in({"imu": 1}, "x") == "imu2"


def test_helmet_vio_on_a_recorded_euroc_folder(tmp_path: Path) -> None:
    rec = simulate("room", "square_cw", 1.5, 0, **{"lidar.enabled": False})
    folder = write_euroc(rec, tmp_path / "walk")
    out = tmp_path / "run"
    run_pipeline(REPO / "configs" / "helmet_vio.yaml", str(folder), out, progress=False)
    summary = json.loads((out / "run.json").read_text())
    assert summary["input"]["reader"] == "euroc"
    a = np.loadtxt(out / "trajectory.tum", comments="#")
    truth = np.loadtxt(out / "truth.tum", comments="#")
    assert len(a) > 20
    gaps = np.diff(np.concatenate([[truth[0, 0]], a[:, 0], [truth[-1, 0]]]))
    assert gaps.max() <= 0.1, gaps.max()  # pose output from the IMU from the start, no gap
