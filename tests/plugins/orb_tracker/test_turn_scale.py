"""The map scale carried through a fast turn by the walking speed (``turn_speed_rad_s``).

The state machine on made-up tracks, then the tracker through the fourth corner of the simulated
square walk: a 90 degree turn at up to 3.5 rad/s in which, without it, the monocular map's scale
falls to about a quarter (benchmarks/bench_orb_loop.py, notes in turn_scale.py)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fusionkit.core.types import CameraFrame
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.turn_scale import TurnScaleKeeper
from fusionkit.sim import simulate

DT_NS = 50_000_000  # 20 Hz


def _walk(keeper: TurnScaleKeeper, speeds: list[float], rates: list[float]) -> list[Any]:
    """Feed a straight-line track with these per-step speeds (map units/s) and turn rates; one keyframe
    and ten points per frame.  Returns what each step returned."""
    out = []
    c = np.zeros(3)
    for k, (v, w) in enumerate(zip(speeds, rates, strict=True)):
        c = c + np.array([v * DT_NS * 1e-9, 0.0, 0.0])
        out.append(keeper.step(k * DT_NS, c.copy(), w, next_kf_id=k + 1, n_points=10 * (k + 1)))
    return out


def test_a_turn_that_shrinks_the_speed_is_scaled_back_from_where_it_shrank() -> None:
    keeper = TurnScaleKeeper(1.5, settle_frames=4, tolerance=1.15, follow_ups=0)
    speeds = [1.0] * 10 + [1.0, 1.0, 0.9, 0.3, 0.25] + [0.25] * 4
    rates = [0.2] * 10 + [3.0] * 5 + [0.2] * 4
    out = _walk(keeper, speeds, rates)
    got = [(k, c) for k, c in enumerate(out) if c is not None]
    assert len(got) == 1 and got[0][0] == len(speeds) - 1  # after the 4 settle frames, not before
    corr = got[0][1]
    assert corr.s == pytest.approx(4.0)
    # the first step under the midpoint speed (0.5) is step 13: the pivot is the centre before it
    assert corr.pivot_w[0] == pytest.approx(0.05 * (10 + 2) + 0.05 * 0.9)
    assert corr.first_kf == 13 and corr.first_point == 100  # kf ids / points at the frames before


@pytest.mark.parametrize("case", ["same speed", "slow turn", "no straight frames before"])
def test_no_correction_without_a_fast_turn_that_changed_the_speed(case: str) -> None:
    keeper = TurnScaleKeeper(1.5, settle_frames=4, tolerance=1.15)
    before = 2 if case == "no straight frames before" else 10
    speeds = [1.0] * before + [1.0] * 5 + ([1.0] * 6 if case == "same speed" else [0.25] * 6)
    rates = [0.2] * before + [1.0 if case == "slow turn" else 3.0] * 5 + [0.2] * 6
    assert all(c is None for c in _walk(keeper, speeds, rates))


def test_a_lost_frame_forgets_the_turn() -> None:
    keeper = TurnScaleKeeper(1.5, settle_frames=4)
    _walk(keeper, [1.0] * 10 + [1.0] * 3, [0.2] * 10 + [3.0] * 3)
    keeper.reset()
    assert all(c is None for c in _walk(keeper, [0.25] * 6, [0.2] * 6))


def _scale(poses: list[Any], truth: dict[int, Any], a: int, b: int) -> float:
    """Map units per metre between the poses at frame times ``a`` and ``b``."""
    pa, pb = poses[a].p_m, poses[b].p_m
    return float(np.linalg.norm(pb - pa) / np.linalg.norm(truth[b] - truth[a]))


def test_square_walk_fourth_corner_keeps_its_scale(run_orb: Any) -> None:
    """Without ``turn_speed_rad_s`` the same run ends the corner at 0.25 of its scale before it and
    this test fails (measured)."""
    rec = simulate("room", "square_cw", seconds=21.0, seed=0, still_s=3.0, **{"lidar.enabled": False})
    idx = list(range(340, 396))  # straight, then the corner at frames 361-370 (up to 3.5 rad/s), straight
    frames = [CameraFrame(int(rec.camera_t_ns[i]), "cam0", rec.image(i)) for i in idx]
    truth = {k: rec.T_world_cam(f.t_ns)[:3, 3] for k, f in enumerate(frames)}
    cam = CameraModel.from_calibration(rec.calibration().cameras["cam0"])
    poses, _ = run_orb(frames, camera=cam.config(), mapping="inline", n_features=1000, loop_closing=False,
                       turn_speed_rad_s=1.5)
    states = [p.status for p in poses]
    first_ok = states.index("ok")
    assert first_ok < 10, states
    assert all(s == "ok" for s in states[first_ok:]), states
    before = _scale(poses, truth, first_ok + 2, 360 - 340)
    after = _scale(poses, truth, 385 - 340, 395 - 340)
    assert after / before == pytest.approx(1.0, abs=0.15), (before, after)
