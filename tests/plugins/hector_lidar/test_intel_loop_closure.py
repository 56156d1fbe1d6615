"""The Intel lab log's loop-closure gain, on its first 200 scans (154 m, the first laps of the building).

configs/lidar_hector.yaml as it is, through ``run_pipeline``: the streamed Hector poses drift (0.80 m
ATE measured on these scans), the loop-closed graph (``trajectory_graph.tum``) must be much better, and
``trajectory_optimized.tum`` (what the truth-free map check chose) never worse than the streamed poses.
On these 200 scans the check keeps the streamed poses (measured: map conflict 0.0268 for the graph,
0.0222 streamed; a conservative miss, see the note in consistency.py); on the whole log it takes the
graph.  The whole log is benchmarks/bench_lidar.py's job.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from tests.plugins.hector_lidar.test_hector_lidar import _ate_2d

SCANS = 200


def _prefix_log(src: Path, dst: Path, scans: int) -> None:
    """The lines of a CARMEN log up to (not including) its ``scans + 1``-th FLASER line."""
    out, seen = [], 0
    with gzip.open(src, "rt") as f:
        for line in f:
            if line.startswith("FLASER"):
                seen += 1
                if seen > scans:
                    break
            out.append(line)
    dst.write_text("".join(out))


def _tum_xy_against_truth(run: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    truth = np.loadtxt(run / "truth.tum")
    est = np.loadtxt(run / name)
    t_idx = {round(t, 6): k for k, t in enumerate(truth[:, 0])}
    return est[:, 1:3], np.array([truth[t_idx[round(t, 6)], 1:3] for t in est[:, 0]])


def test_loop_closure_beats_the_streamed_poses_on_the_intel_lab_start(shared_data, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from fusionkit.runner import run_pipeline

    log = tmp_path / "intel-prefix-corrected.log"
    _prefix_log(shared_data("carmen_2d_laser") / "intel-corrected.log.gz", log, SCANS)
    out = tmp_path / "run"
    root = Path(__file__).resolve().parents[3]
    result = run_pipeline(root / "configs" / "lidar_hector.yaml", str(log), out)
    assert result.summary["status"] == "ok"
    streamed = _ate_2d(*_tum_xy_against_truth(out, "trajectory.tum"))
    graph = _ate_2d(*_tum_xy_against_truth(out, "trajectory_graph.tum"))
    chosen = _ate_2d(*_tum_xy_against_truth(out, "trajectory_optimized.tum"))
    counters = json.loads((out / "run.json").read_text())["nodes"]["hector"]["counters"]
    assert counters["scans_matched"] == SCANS
    assert counters["loop_closures"] >= 30
    assert streamed > 0.5  # the front end alone drifts here
    assert graph < 0.5 * streamed
    assert counters.get("loop_result_graph", 0) + counters.get("loop_result_streamed", 0) == 1
    assert chosen in (graph, streamed)
    assert chosen <= streamed  # the check never hands out a worse trajectory than the streamed one
