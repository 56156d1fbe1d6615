"""The runner: stream mapping against the recording, truth kept from estimators, run.json on failure."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fusionkit.core.config import parse_pipeline
from fusionkit.errors import GraphError, InputError
from fusionkit.runner import run_pipeline

BASE = {
    "input": {"reader": "synthetic", "streams": {"imu": {"type": "imu"}}},
    "nodes": {"dr": {"plugin": "imu_deadreckoning", "inputs": {"imu": "imu"}, "outputs": {"pose": "p"}}},
    "output": {"trajectory": "p"},
}


def cfg(**streams: dict[str, object]):  # type: ignore[no-untyped-def]
    doc = json.loads(json.dumps(BASE))
    doc["input"]["streams"].update(streams)
    return parse_pipeline(doc, source="t.yaml")


def test_missing_recording_stream_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"pipeline stream 'cam' wants 'cam0', which the recording does not have "
                                         r"\(it has: imu, truth\)"):
        run_pipeline(cfg(cam={"type": "camera", "source": "cam0"}), "synthetic:walk?seconds=1", tmp_path)


def test_wrong_record_type_for_recording_stream(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"stream 'truth' carries 'pose' records, pipeline stream 'g' expects 'gps'"):
        run_pipeline(cfg(g={"type": "gps", "source": "truth"}), "synthetic:walk?seconds=1", tmp_path)


def test_truth_is_hidden_from_estimators_unless_allowed(tmp_path: Path) -> None:
    with pytest.raises(GraphError, match="is ground truth; estimators never see it unless"):
        run_pipeline(cfg(truth={"type": "pose"}), "synthetic:walk?seconds=1", tmp_path / "a")
    res = run_pipeline(cfg(truth={"type": "pose", "allow_truth": True}), "synthetic:walk?seconds=1", tmp_path / "b")
    assert res.summary["streams"]["truth"]["delivered"] == 101


def test_run_json_is_written_when_a_run_fails(tmp_path: Path) -> None:
    with pytest.raises(InputError):
        run_pipeline(cfg(cam={"type": "camera", "source": "cam0"}), "synthetic:walk?seconds=1", tmp_path)
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["status"] == "error"
    assert "cam0" in summary["error"]


def test_bad_reader_query_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="synthetic:walk\\?seconds=-3: bad query parameter"):
        run_pipeline(cfg(), "synthetic:walk?seconds=-3", tmp_path)
