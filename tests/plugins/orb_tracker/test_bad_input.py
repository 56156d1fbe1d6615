"""Bad input: black, white, blurred, repeated and out-of-order frames, a missing calibration.

The tracking state changes and recovers; nothing crashes; every accepted frame gets a pose.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np
import pytest

from fusionkit.core.types import CameraFrame


def _like(frame: CameraFrame, image: np.ndarray, t_ns: int | None = None) -> CameraFrame:
    return CameraFrame(frame.t_ns if t_ns is None else t_ns, frame.camera_id, image, frame.frame_id)


def test_black_white_blurred_repeated_out_of_order(kitti: Any, run_orb: Any, ate: Any,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    """Three bad frames (3.6 m of driving): lost, then back on the same map."""
    f = kitti.frames
    black = np.zeros_like(f[0].image)
    white = np.full_like(f[0].image, 255)
    stream = list(f[:15])
    stream += [_like(f[15], black), _like(f[16], white)]
    stream += [_like(f[17], cv2.GaussianBlur(f[17].image, (0, 0), 12.0))]
    stream += [f[18], _like(f[18], f[18].image, f[18].t_ns + 1_000_000)]  # the same image again
    stream += [_like(f[5], f[5].image)]  # out of order: an old frame arrives late
    stream += list(f[19:32])
    with caplog.at_level(logging.WARNING):
        poses, ctx = run_orb(stream, camera=kitti.camera, mapping="inline", n_features=1500)
    assert len(poses) == len(stream) - 1  # the late frame is dropped, every other gets a pose
    assert ctx.counters["frames_out_of_order"] == 1
    assert any("not after the previous one" in r.message for r in caplog.records)
    states = {p.t_ns: p.status for p in poses}
    assert states[f[14].t_ns] == "ok"
    assert states[f[15].t_ns] == "lost" and states[f[16].t_ns] == "lost", states
    assert ctx.counters.get("relocalizations", 0) + ctx.counters.get("recoveries_by_motion_model", 0) >= 1
    assert ctx.counters.get("map_resets", 0) == 0  # back on the same map
    after = [states[fr.t_ns] for fr in f[21:32]]
    assert all(s == "ok" for s in after), after
    # poses while lost repeat the last good one: the output never jumps to garbage
    lost = [p for p in poses if p.status == "lost"]
    assert np.allclose(lost[0].p_m, next(p for p in poses if p.t_ns == f[14].t_ns).p_m)
    good = [p for p in poses if p.t_ns in {fr.t_ns for fr in f[21:32]} | {fr.t_ns for fr in f[:15]}]
    rmse, _ = ate(good, kitti.truth)
    assert rmse < 0.3, f"after the recovery the map still fits the truth: {rmse:.3f} m"


def test_long_black_run_starts_a_new_map(kitti: Any, run_orb: Any) -> None:
    """Eight black frames (10 m of driving): the old map is out of reach; a new one is initialized."""
    f = kitti.frames
    black = np.zeros_like(f[0].image)
    stream = list(f[:10]) + [_like(fr, black) for fr in f[10:18]] + list(f[18:30])
    poses, ctx = run_orb(stream, camera=kitti.camera, mapping="inline", n_features=1500,
                         reset_after_lost_frames=8, reset_max_keyframes=1000)
    states = [p.status for p in poses]
    assert len(poses) == len(stream)
    assert states[9] == "ok" and states[10] == "lost"
    assert ctx.counters["map_resets"] == 1
    assert ctx.counters["initializations"] == 2
    assert "initializing" in states[17:20], states
    first_ok = states.index("ok", 18)
    assert first_ok <= 26, states
    assert all(s == "ok" for s in states[first_ok:]), states


def test_missing_calibration_reports_lost(kitti: Any, run_orb: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        poses, ctx = run_orb(kitti.frames[:3])
    assert [p.status for p in poses] == ["lost"] * 3
    assert ctx.counters["frames_without_calibration"] == 3
    assert any("camera.intrinsics is not set" in r.message for r in caplog.records)


def test_only_black_frames_never_initialize(kitti: Any, run_orb: Any) -> None:
    black = np.zeros_like(kitti.frames[0].image)
    poses, ctx = run_orb([_like(fr, black) for fr in kitti.frames[:4]], camera=kitti.camera, mapping="inline")
    assert [p.status for p in poses] == ["initializing"] * 4
    assert ctx.counters["init_too_few_features"] == 4


def test_unreadable_image(kitti: Any, run_orb: Any) -> None:
    frames = [kitti.frames[0], _like(kitti.frames[1], np.zeros((0, 0), np.uint8)), kitti.frames[2]]
    poses, ctx = run_orb(frames, camera=kitti.camera, mapping="inline")
    assert len(poses) == 3
    assert poses[1].status == "lost"
    assert ctx.counters["frames_unreadable"] == 1
