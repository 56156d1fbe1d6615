"""The global BA in its own thread (mapping: thread): tracking and local mapping go on while it runs,
and what they made meanwhile is carried into its result when it is merged (KITTI 06, frames 0-23)."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.global_ba import Solution, solve_global_ba
from fusionkit.plugins.orb_tracker.tracking import OK, Tracker


def test_tracking_goes_on_while_a_global_ba_runs(kitti: Any) -> None:
    cfg = OrbTrackerConfig.model_validate({"camera": kitti.camera, "mapping": "thread", "n_features": 1500,
                                           "loop_global_ba_iterations": 5})
    from fusionkit.plugins.orb_tracker.camera import CameraModel

    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    tracker = Tracker(cfg, cam)
    gba = tracker.loop_closer.global_ba if tracker.loop_closer is not None else None
    assert gba is not None
    # A global BA that takes as long as the test wants (one on a 400-keyframe map takes tens of
    # seconds here): the real solver, once released.
    release = threading.Event()
    solving = threading.Event()

    def slow_solve(prob: Any, K: Any, **kw: Any) -> Solution:
        solving.set()
        assert release.wait(60.0), "never released"
        return solve_global_ba(prob, K, **kw)

    gba._solve = slow_solve
    frames = [np.asarray(f.image) for f in kitti.frames[:24]]
    t_ns = [f.t_ns for f in kitti.frames[:24]]
    states = []
    for i in range(10):
        states.append(tracker.track(t_ns[i], frames[i])[0])
    assert states[-1] == OK
    tracker.mapper.wait_idle(30.0)
    n_kf_before = len(tracker.map.good_keyframes())
    gba.threaded = True
    gba.start()  # as the loop closer does after a correction
    assert solving.wait(10.0)
    during = []
    for i in range(10, 20):
        during.append(tracker.track(t_ns[i], frames[i])[0])
        assert gba.running()  # still solving: tracking did not wait for it
    tracker.mapper.wait_idle(30.0)
    n_kf_during = len(tracker.map.good_keyframes())
    assert all(s == OK for s in during), during
    assert n_kf_during > n_kf_before  # local mapping went on too
    release.set()
    assert gba.join(60.0)
    for i in range(20, 24):
        states.append(tracker.track(t_ns[i], frames[i])[0])
    tracker.close()
    assert all(s == OK for s in states[-4:]), states
    st = tracker.mapper.stats
    assert st.get("global_ba") == 1 and st.get("global_ba_merged") == 1, st
    assert st.get("global_ba_new_keyframes", 0) >= n_kf_during - n_kf_before  # carried into the result
    assert st.get("global_ba_new_points", 0) > 0
