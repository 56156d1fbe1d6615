"""fusionkit.testing as a plugin author uses it: fixtures, synthetic streams, an in-memory pipeline."""

from __future__ import annotations

import numpy as np

from fusionkit.core.graph import Router
from fusionkit.core.scheduler import Scheduler
from fusionkit.core.types import STREAM_TYPES, PoseEstimate
from fusionkit.runner import run_pipeline
from fusionkit.testing.streams import imu_at_rest, synthetic_records

PIPE = """
input: {streams: {imu: {type: imu}}}
nodes:
  dr: {plugin: imu_deadreckoning, inputs: {imu: imu}, outputs: {pose: pose}, params: {output_decimation: 20}}
output: {trajectory: pose}
"""


def test_plugin_manager_fixture_has_the_builtins(fk_plugin_manager) -> None:  # type: ignore[no-untyped-def]
    assert fk_plugin_manager.get_plugin("imu_deadreckoning") is not None
    assert fk_plugin_manager.hook.fusionkit_register_sources.get_hookimpls()


def test_in_memory_pipeline_from_yaml_text(fk_pipeline) -> None:  # type: ignore[no-untyped-def]
    graph = fk_pipeline(PIPE)
    router = Router(graph)
    poses: list[PoseEstimate] = []
    router.tap("pose", poses.append)  # type: ignore[arg-type]
    for name, rec in Scheduler([("imu", imu_at_rest(n=1000))]):
        router.publish(name, rec)
    router.close()
    assert len(poses) >= (1000 - 100) // 20  # one per 20 samples at least once calibrated
    # an IMU at rest, biases calibrated and zero-velocity updates on: the pose stays put
    assert np.linalg.norm(poses[-1].p_m) < 0.01


def test_synthetic_records_cover_every_builtin_type() -> None:
    for tname, cls in STREAM_TYPES.items():
        recs = synthetic_records(tname, 5)
        assert len(recs) == 5 and all(isinstance(r, cls) for r in recs)
        assert [r.t_ns for r in recs] == sorted(r.t_ns for r in recs)


def test_same_input_same_output(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from pathlib import Path

    cfg = Path(__file__).resolve().parents[1] / "configs" / "synthetic_walk_dr.yaml"
    a = run_pipeline(cfg, "synthetic:walk?seconds=4", tmp_path / "a")
    run_pipeline(cfg, "synthetic:walk?seconds=4", tmp_path / "b")
    assert a.summary["poses_written"] > 0
    assert (tmp_path / "a" / "trajectory.tum").read_bytes() == (tmp_path / "b" / "trajectory.tum").read_bytes()
