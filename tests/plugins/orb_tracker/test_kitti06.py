"""The issue's real-data figure: KITTI 06 frames 0-50, Sim3-aligned ATE <= 0.15 m, every frame after
initialization tracked (a chain of frame-to-frame essential matrices with unit steps gets 0.50 m)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

FEATURES = 1500


@pytest.fixture(scope="module")
def inline_run(kitti: Any, run_orb: Any) -> Any:
    return run_orb(kitti.frames, profile=True, camera=kitti.camera, mapping="inline", n_features=FEATURES)


def test_kitti06_ate_and_every_frame_tracked(kitti: Any, inline_run: Any, ate: Any) -> None:
    poses, ctx = inline_run
    assert len(poses) == len(kitti.frames) == 51  # a pose for every frame, never a gap
    states = [p.status for p in poses]
    first_ok = states.index("ok")
    assert first_ok <= 3, states[:6]
    assert all(s == "ok" for s in states[first_ok:]), states
    assert all(s == "initializing" for s in states[:first_ok])
    rmse, n = ate(poses, kitti.truth)
    assert n == 51 - first_ok
    assert rmse <= 0.15, f"Sim3 ATE {rmse:.3f} m"
    assert ctx.counters["initializations"] == 1
    assert ctx.counters["keyframes"] >= 10


def test_kitti06_profiling_tasks(inline_run: Any) -> None:
    _, ctx = inline_run
    paths = {r.path for r in ctx.profiler.records}
    for task in ("track/orb_extract", "track/track_motion_model", "track/track_local_map", "track/initialize",
                 "local_mapping/create_new_map_points", "local_mapping/local_ba",
                 "local_mapping/map_point_culling"):
        assert task in paths, sorted(paths)


def test_kitti06_thread_mode(kitti: Any, run_orb: Any, ate: Any) -> None:
    """The back end in its own thread: tracking still follows every frame and the map keeps one scale."""
    poses, ctx = run_orb(kitti.frames[:31], camera=kitti.camera, mapping="thread", n_features=FEATURES)
    states = [p.status for p in poses]
    first_ok = states.index("ok")
    assert all(s == "ok" for s in states[first_ok:]), states
    rmse, _ = ate(poses, kitti.truth)
    assert rmse <= 0.15, f"Sim3 ATE {rmse:.3f} m"
    assert ctx.counters["keyframes"] >= 5


def test_kitti06_external_prior(kitti: Any, run_orb: Any, ate: Any) -> None:
    """A relative-pose prior (here: truth poses on the 'prior' port) drives the motion model.

    Every second frame is dropped from frame 12 on, so the constant-velocity model alone predicts half
    the motion; with the prior the tracker keeps tracking every frame it gets.
    """
    frames = kitti.frames[:12] + kitti.frames[12:41:2]
    truth = {p.t_ns: p for p in kitti.truth}
    records: list[Any] = []
    for f in frames:
        records.append(("prior", truth[f.t_ns]))
        records.append(f)
    poses, ctx = run_orb(records, camera=kitti.camera, mapping="inline", n_features=FEATURES)
    states = [p.status for p in poses]
    first_ok = states.index("ok")
    assert all(s == "ok" for s in states[first_ok:]), states
    assert ctx.counters["prior_used"] >= len(frames) - first_ok - 2
    rmse, _ = ate(poses, kitti.truth)
    assert rmse <= 0.15, f"Sim3 ATE {rmse:.3f} m"
    assert np.isfinite(rmse)
