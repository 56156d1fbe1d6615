"""The ``csv_imu`` reader on an Oxford step-counter phone walk, and on broken CSV files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.types import ImuSample, StepEvent
from fusionkit.errors import InputError
from fusionkit.plugins.csv_imu.config import CsvImuConfig
from fusionkit.plugins.csv_imu.reader import CsvImuReader

OXFORD = {"columns": {"t": 0, "accel_x": 1, "accel_y": 2, "accel_z": 3},
          "steps": {"steps_truth": {"column": 5}, "steps_app": {"column": 4, "truth": False}}}


def test_oxford_walk(shared_data) -> None:  # type: ignore[no-untyped-def]
    f = shared_data("oxford_step_counter") / "validation" / "user1_hand_1506421989895.csv"
    assert CsvImuReader.probe(str(f))
    r = CsvImuReader(str(f), CsvImuConfig.model_validate(OXFORD))
    raw = np.loadtxt(f, delimiter=",", dtype=np.float64)
    t_raw = [int(ln.split(",")[0]) for ln in f.read_text().splitlines() if ln]
    st = r.streams()
    assert st["imu"].count == len(raw) == 19405  # SOURCE.md table
    assert st["steps_truth"].is_truth and not st["steps_app"].is_truth
    imu = list(r.iter_stream("imu"))
    assert len(imu) == len(raw) and isinstance(imu[0], ImuSample)
    assert imu[-1].t_ns == t_raw[-1] and imu[100].t_ns == t_raw[100]
    np.testing.assert_array_equal(imu[-1].accel_m_s2, raw[-1, 1:4])
    assert np.isnan(imu[0].gyro_rad_s).all() and "gyro_rad_s is NaN" in st["imu"].description
    steps = list(r.iter_stream("steps_truth"))
    assert len(steps) == st["steps_truth"].count == int(raw[-1, 5]) == 326
    assert isinstance(steps[0], StepEvent)
    k = int(np.argmax(raw[:, 5] >= 1))  # the row where the device counted its first step
    assert steps[0].t_ns == t_raw[k]
    assert sum(1 for _ in r.iter_stream("steps_app")) == int(raw[-1, 4]) == 311
    assert r.span_ns() == (t_raw[0], t_raw[-1])


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "walk.csv"
    p.write_text(text)
    return p


HEADER = "time_ms,ax,ay,az,gx,gy,gz\n"
ROWS = "".join(f"{10 * k},0.1,0.2,{1.0 + k / 100},0.0,0.0,{k}\n" for k in range(10))


def test_named_columns_units_and_gyro(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER + ROWS)
    cfg = CsvImuConfig.model_validate({"columns": {"t": "time_ms", "accel_x": "ax", "accel_y": "ay", "accel_z": "az",
                                                   "gyro_x": "gx", "gyro_y": "gy", "gyro_z": "gz"},
                                       "time_unit": "ms", "accel_unit": "g", "gyro_unit": "deg/s"})
    imu = list(CsvImuReader(str(p), cfg).iter_stream("imu"))
    assert len(imu) == 10 and imu[3].t_ns == 30_000_000
    assert imu[3].accel_m_s2[2] == pytest.approx(1.03 * 9.80665)
    assert imu[3].gyro_rad_s[2] == pytest.approx(np.deg2rad(3.0))


def test_wrong_columns_are_errors(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER + ROWS)
    cfg = {"columns": {"t": "time", "accel_x": "ax", "accel_y": "ay", "accel_z": "az"}}
    with pytest.raises(InputError, match=r"walk\.csv:1: input\.params\.columns\.t = 'time' is not a column "
                                         r"\(columns: 'time_ms', 'ax'"):
        CsvImuReader(str(p), CsvImuConfig.model_validate(cfg))
    q = _write(tmp_path, ROWS.replace("0.0,0.0,4\n", "\n"))  # a short row
    cfg2 = {"columns": {"t": 0, "accel_x": 1, "accel_y": 2, "accel_z": 3, "gyro_x": 4, "gyro_y": 5, "gyro_z": 6}}
    with pytest.raises(InputError, match=r"walk\.csv:5: expected at least 7 columns .* got 5"):
        CsvImuReader(str(q), CsvImuConfig.model_validate(cfg2))
    bad = _write(tmp_path, ROWS.replace("30,0.1,0.2", "30,0.1,abc", 1))
    with pytest.raises(InputError, match=r"walk\.csv:4: expected numbers"):
        CsvImuReader(str(bad), CsvImuConfig.model_validate(cfg2))
    with pytest.raises(ValueError, match="give all three gyro columns"):
        CsvImuConfig.model_validate({"columns": {"t": 0, "accel_x": 1, "accel_y": 2, "accel_z": 3, "gyro_x": 4}})


def test_nan_and_backwards_rows(tmp_path: Path) -> None:
    rows = ROWS.splitlines()
    rows[2] = "20,nan,0.2,1.0,0,0,0"
    rows[6] = "5,0.1,0.2,1.0,0,0,0"
    p = _write(tmp_path, "\n".join(rows) + "\n")
    cfg = CsvImuConfig.model_validate({"columns": {"t": 0, "accel_x": 1, "accel_y": 2, "accel_z": 3}})
    r = CsvImuReader(str(p), cfg)
    assert len(list(r.iter_stream("imu"))) == 8
    assert r.skipped == {"imu": {"nonfinite": 1, "backwards": 1}}
    strict = CsvImuReader(str(p), cfg.model_copy(update={"on_bad_record": "error"}))
    with pytest.raises(InputError, match=r"walk\.csv:3: accel_m_s2 is not finite"):
        list(strict.iter_stream("imu"))
