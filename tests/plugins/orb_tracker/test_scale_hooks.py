"""Scale hooks: a metric baseline between the first two keyframes makes the map metric (as the 2016
study did with IMU dead reckoning); a later correction rescales the whole map without losing track."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from fusionkit.core.frames import inv_se3
from fusionkit.eval.align import umeyama
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.tracking import Tracker


def _tracker(kitti: Any, **params: Any) -> Tracker:
    cfg = OrbTrackerConfig.model_validate({"camera": kitti.camera, "mapping": "inline", "n_features": 1500,
                                           **params})
    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    return Tracker(cfg, cam)


@pytest.mark.parametrize("mapping", ["inline", "pipelined"])  # pipelined: the pending BA result is scaled too
def test_metric_baseline_and_rescale(kitti: Any, mapping: str) -> None:
    truth = {p.t_ns: p.p_m for p in kitti.truth}
    probe = _tracker(kitti)
    for f in kitti.frames[:5]:
        probe.track(f.t_ns, f.image)
        if probe.init_t_ns is not None:
            break
    probe.close()
    assert probe.init_t_ns is not None
    t0, t1 = probe.init_t_ns
    baseline = float(np.linalg.norm(truth[t1] - truth[t0]))

    tr = _tracker(kitti, init_baseline_m=baseline, mapping=mapping)
    est, ref = [], []
    for k, f in enumerate(kitti.frames[:31]):
        if k == 20:
            tr.rescale_map(2.0)  # a correction: from now on the map is twice as large
        state, T = tr.track(f.t_ns, f.image)
        if state == "ok":
            est.append(inv_se3(T)[:3, 3] / (2.0 if k >= 20 else 1.0))
            ref.append(truth[f.t_ns])
    tr.close()
    assert tr.counters["metric_initializations"] == 1 and tr.counters["map_rescales"] == 1
    assert len(est) >= 28  # every frame after initialization, across the rescale
    S = umeyama(np.array(est), np.array(ref), with_scale=True)
    assert abs(S.s - 1.0) < 0.1, f"the map is metric to {abs(S.s - 1) * 100:.1f} %"
    err = S.apply(np.array(est)) - np.array(ref)
    assert np.sqrt((err**2).sum(1).mean()) < 0.15


def test_map_rescale_on_the_control_input(kitti: Any, run_orb: Any) -> None:
    """The fusion's MapRescale of the node's current map multiplies the map from then on; one of
    another map is ignored."""
    from fusionkit.core.types import MapRescale

    frames = kitti.frames[:31]
    recs: list[Any] = []
    for k, f in enumerate(frames):
        if k == 20:
            recs.append(("control", MapRescale(f.t_ns, "map_7", 5.0)))  # not this node's map
            recs.append(("control", MapRescale(f.t_ns, "map", 2.0)))
        recs.append(f)
    poses, ctx = run_orb(recs, camera=kitti.camera, mapping="inline", n_features=1500, world_frame="map")
    assert ctx.counters["control_map_rescales"] == 1 and ctx.counters["map_rescales"] == 1
    assert ctx.counters["control_rescales_other_map"] == 1
    t20 = frames[20].t_ns
    truth = {p.t_ns: p.p_m for p in kitti.truth}
    ok = [p for p in poses if p.status == "ok"]
    assert sum(p.t_ns >= t20 for p in ok) >= 10  # tracking goes on across the rescale
    est = np.array([p.p_m / (2.0 if p.t_ns >= t20 else 1.0) for p in ok])
    ref = np.array([truth[p.t_ns] for p in ok])
    S = umeyama(est, ref, with_scale=True)
    assert np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean()) < 0.15  # one map, twice as large after frame 20
    raw = np.array([p.p_m for p in ok])
    S_raw = umeyama(raw, ref, with_scale=True)
    assert np.sqrt(((S_raw.apply(raw) - ref) ** 2).sum(1).mean()) > 0.3  # (not undone: the rescale happened)
