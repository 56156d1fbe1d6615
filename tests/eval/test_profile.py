"""Profiling reports: known answers from a written profile.csv, and a real run with named tasks."""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from pydantic import Field

from fusionkit.cli import main
from fusionkit.core.config import StrictModel, parse_pipeline
from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.eval.profile import summarize_profile
from fusionkit.hookspecs import hookimpl
from fusionkit.plugin import make_plugin_manager, make_registry
from fusionkit.runner import run_pipeline


def _write(path: Path, rows: list[tuple[str, str, float, float]]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["node", "path", "start_s", "duration_s"])
        w.writerows(rows)
    return path


def test_cycle_statistics_and_task_shares_from_known_records(tmp_path: Path) -> None:
    rows: list[tuple[str, str, float, float]] = []
    for k in range(100):  # node a: cycles of 1..100 ms, each half "work" of which 40 % "work/inner"
        d = (k + 1) * 1e-3
        t = 10.0 * k
        rows += [("a", "cycle", t, d), ("a", "work", t, d / 2), ("a", "work/inner", t, 0.2 * d)]
    # node b runs inside a's cycles 0..9 (a emits to b): 0.5 ms each
    rows += [("b", "cycle", 10.0 * k + 1e-4, 5e-4) for k in range(10)]
    prof = {p.node: p for p in summarize_profile(_write(tmp_path / "profile.csv", rows))}
    a, b = prof["a"], prof["b"]
    assert len(a.cycles_s) == 100
    own = np.array([(k + 1) * 1e-3 - (5e-4 if k < 10 else 0.0) for k in range(100)])
    np.testing.assert_allclose(np.sort(a.cycles_s), np.sort(own), atol=1e-12)
    assert a.mean_s == pytest.approx(own.mean())
    assert a.pct(5) == pytest.approx(np.percentile(own, 5))
    assert a.pct(95) == pytest.approx(np.percentile(own, 95))
    assert a.max_hz == pytest.approx(1.0 / own.mean())
    assert b.mean_s == pytest.approx(5e-4)
    assert [t.path for t in a.tasks] == ["work", "work/inner"]
    work, inner = a.tasks
    total = 5.05 - 0.005  # sum of 1..100 ms minus b's nested 10 x 0.5 ms
    assert work.total_s == pytest.approx(5.05 / 2)
    assert work.pct_of_cycle == pytest.approx(5.05 / 2 / total * 100)
    assert inner.pct_of_cycle == pytest.approx(0.2 * 5.05 / total * 100)
    assert inner.depth == 1 and work.calls == 100


class _Cfg(StrictModel):
    sleep_s: float = Field(0.0002, ge=0, description="Time spent in the inner task per sample, s")


class _Tasky:
    """A node that times two nested named tasks per sample."""

    plugin_name: ClassVar[str] = "tasky"
    kind: ClassVar[str] = "source"
    Config: ClassVar[type[_Cfg]] = _Cfg
    inputs: ClassVar[dict[str, str]] = {"imu": "imu"}
    outputs: ClassVar[dict[str, str]] = {"pose": "pose"}

    def __init__(self, name: str, config: _Cfg, ctx: NodeContext) -> None:
        self.c, self.ctx = config, ctx

    def process(self, port: str, record: Record) -> None:
        with self.ctx.task("step"):
            with self.ctx.task("wait"):
                time.sleep(self.c.sleep_s)
            self.ctx.emit("pose", PoseEstimate(record.t_ns, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])))

    def close(self) -> None:
        pass


class _Plugin:
    @hookimpl
    def fusionkit_register_sources(self) -> list[type]:
        return [_Tasky]


PIPE = """
name: tasks
input: {reader: synthetic, streams: {imu: {type: imu}}}
nodes:
  t: {plugin: tasky, inputs: {imu: imu}, outputs: {pose: p}}
output: {trajectory: p}
"""


def test_profile_of_a_real_run_with_nested_tasks(tmp_path: Path, capsys: Any) -> None:
    import yaml

    reg = make_registry(make_plugin_manager(plugins=[("tasky", _Plugin())]))
    cfg = parse_pipeline(yaml.safe_load(PIPE), source="<test>", text=PIPE)
    run_pipeline(cfg, "synthetic:walk?seconds=1", tmp_path, registry=reg, profile=True)
    prof = summarize_profile(tmp_path / "profile.csv")
    assert [p.node for p in prof] == ["t"]
    p = prof[0]
    assert len(p.cycles_s) == 201  # 1 s of 200 Hz IMU
    assert [t.path for t in p.tasks] == ["step", "step/wait"]
    step, wait = p.tasks
    assert wait.mean_s >= 2e-4  # the sleep
    assert wait.total_s <= step.total_s <= float(np.sum(p.cycles_s))
    assert 0 < wait.pct_of_cycle <= step.pct_of_cycle <= 100
    assert main(["profile", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "wait" in out and "max freq" in out
    rows = list(csv.DictReader((tmp_path / "profile_summary.csv").read_text().splitlines()))
    assert [r["path"] for r in rows] == ["cycle", "step", "step/wait"]
    assert (tmp_path / "profile_hist.png").stat().st_size > 1000


def test_profile_bad_input_is_one_line(tmp_path: Path, capsys: Any) -> None:
    assert main(["profile", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no profile.csv" in err[0] and "--profile" in err[0]
    (tmp_path / "profile.csv").write_text("node,path,start_s,duration_s\na,cycle,1.0,abc\n")
    assert main(["profile", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "profile.csv:2: expected numbers" in err[0]
