"""The pipelined back end (``mapping: pipelined``): the local mapping thread's results reach the map at
fixed points of the tracking, so a run does not depend on the thread's speed, and tracking goes on while
the thread solves the previous keyframe's bundle adjustment.  Also the vectorised keyframe-culling test
and BA set-up against the loops they replaced, on a real map.  A stretch of the simulated 'square_cw'
room walk (as test_sim_room.py), 34 frames."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest

from fusionkit.core.types import CameraFrame
from fusionkit.plugins.orb_tracker import mapping
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.culling import is_redundant
from fusionkit.plugins.orb_tracker.features import to_grey
from fusionkit.plugins.orb_tracker.mapping import ba_setup
from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap
from fusionkit.plugins.orb_tracker.tracking import OK, Tracker
from fusionkit.sim import simulate

N_FRAMES = 34


@pytest.fixture(scope="module")
def walk() -> tuple[list[CameraFrame], dict[str, Any]]:
    rec = simulate("room", "square_cw", seconds=3.0 + N_FRAMES / 20.0 + 1.0, seed=0, still_s=3.0,
                   **{"lidar.enabled": False})
    frames = [CameraFrame(int(rec.camera_t_ns[i]), "cam0", rec.image(i)) for i in range(60, 60 + N_FRAMES)]
    return frames, CameraModel.from_calibration(rec.calibration().cameras["cam0"]).config()


def _tracker(camera: dict[str, Any], mode: str, **params: Any) -> Tracker:
    cfg = OrbTrackerConfig.model_validate({"camera": camera, "mapping": mode, "n_features": 1000, **params})
    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    return Tracker(cfg, cam)


def _run(frames: list[CameraFrame], camera: dict[str, Any], mode: str,
         **params: Any) -> tuple[list[str], np.ndarray, Tracker]:
    tr = _tracker(camera, mode, **params)
    states, poses = [], []
    for f in frames:
        state, T = tr.track(f.t_ns, to_grey(np.asarray(f.image)))
        states.append(state)
        poses.append(T.copy())
    tr.close()
    return states, np.array(poses), tr


@pytest.fixture(scope="module")
def pipelined(walk: Any) -> tuple[list[str], np.ndarray, Tracker]:
    frames, camera = walk
    return _run(frames, camera, "pipelined")


def test_pipelined_runs_do_not_depend_on_the_back_ends_speed(walk: Any, pipelined: Any,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    frames, camera = walk
    states, poses, tr = pipelined
    assert states.count(OK) >= 12, states
    assert tr.counters["keyframes"] >= 5
    solve = mapping.solve_local_ba

    def slow(*args: Any, **kwargs: Any) -> Any:  # a back end 30 ms slower on every keyframe's BA
        if threading.current_thread().name == "orb_local_mapping":
            time.sleep(0.03)
        return solve(*args, **kwargs)

    monkeypatch.setattr(mapping, "solve_local_ba", slow)
    states2, poses2, tr2 = _run(frames, camera, "pipelined")
    assert states2 == states
    assert np.array_equal(poses2, poses)  # bit for bit: the same map at every frame
    timing = "waited_for_new_points"  # whether the tracker found the thread done is timing, nothing else is
    assert {k: v for k, v in tr2.counters.items() if k != timing} == {k: v for k, v in tr.counters.items()
                                                                       if k != timing}
    assert tr2.mapper.stats == tr.mapper.stats


def test_pipelined_with_every_keyframe_mapped_completely_is_inline(walk: Any) -> None:
    """``mapping_complete_turn_rad_s: 0``: every keyframe is mapped completely in the thread before the
    next frame, the steps and their order are inline's, and so are the poses, bit for bit."""
    frames, camera = walk
    states, poses, tr = _run(frames, camera, "inline")
    cfg = {"mapping_complete_turn_rad_s": 0.0}
    states2, poses2, tr2 = _run(frames, camera, "pipelined", **cfg)
    assert states2 == states
    assert np.array_equal(poses2, poses)
    assert tr2.counters["keyframes_mapped_completely"] == tr2.counters["keyframes"] == tr.counters["keyframes"]


def test_tracking_goes_on_while_the_back_end_solves(walk: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each keyframe's BA is held until a track() call has come back: tracking never waits for a BA
    (with 'thread' mapping this walk, a keyframe on every frame, would wait at the next keyframe)."""
    frames, camera = walk
    started, release, done = threading.Event(), threading.Event(), threading.Event()
    solve = mapping.solve_local_ba

    def held(*args: Any, **kwargs: Any) -> Any:
        if threading.current_thread().name != "orb_local_mapping":  # the initializer's BA
            return solve(*args, **kwargs)
        started.set()
        if not release.wait(20.0):
            raise RuntimeError("the test never released the BA")
        out = solve(*args, **kwargs)
        done.set()
        return out

    def let_go() -> None:
        release.set()
        assert done.wait(20.0)
        started.clear()
        release.clear()
        done.clear()

    monkeypatch.setattr(mapping, "solve_local_ba", held)
    tr = _tracker(camera, "pipelined")
    overlapped = 0
    try:
        for f in frames:
            state, _ = tr.track(f.t_ns, to_grey(np.asarray(f.image)))
            if started.is_set():  # this frame came back while a keyframe's BA was held
                solved = tr.mapper._solved
                assert solved is not None and solved[2] is None  # not solved yet
                assert tr.mapper.new_points_ready(solved[0].id)
                overlapped += state == OK
                let_go()
    finally:
        release.set()
        tr.close()
    assert overlapped >= 5, overlapped
    assert tr.mapper.error is None


def _is_redundant_loop(smap: SlamMap, kf: Keyframe, ratio: float, min_observers: int) -> bool:
    """The loop ``culling.is_redundant`` replaced (the reference)."""
    idx = np.flatnonzero(kf.point_ids >= 0)
    pids = kf.point_ids[idx]
    ok = smap.valid[pids]
    idx, pids = idx[ok], pids[ok]
    if len(idx) == 0:
        return False
    redundant = 0
    for i, pid in zip(idx.tolist(), pids.tolist(), strict=True):
        obs = smap.obs[pid]
        if len(obs) <= min_observers:
            continue
        level = int(kf.feats.octave[i])
        n = 0
        for kid, j in obs.items():
            if kid == kf.id:
                continue
            other = smap.keyframes.get(kid)
            if other is not None and not other.bad and int(other.feats.octave[j]) <= level + 1:
                n += 1
                if n >= min_observers:
                    redundant += 1
                    break
    return redundant > ratio * len(idx)


@pytest.fixture(scope="module")
def real_map(pipelined: Any) -> SlamMap:
    """The map of the pipelined run (keyframe culling is off by default: every keyframe is in it)."""
    return pipelined[2].map


def test_is_redundant_counts_as_the_loop(real_map: SlamMap) -> None:
    kfs = real_map.good_keyframes()
    assert len(kfs) >= 8
    answers = []
    for kf in kfs:
        for ratio in (0.3, 0.6, 0.9):
            for min_obs in (1, 2, 3, 5):
                got = is_redundant(real_map, kf, ratio, min_obs)
                assert got == _is_redundant_loop(real_map, kf, ratio, min_obs), (kf.id, ratio, min_obs)
                answers.append(got)
    assert any(answers) and not all(answers)  # both outcomes occur


def _ba_obs_loop(smap: SlamMap, opt: list[Keyframe]) -> tuple[list[int], list[int], list[int], list[int]]:
    """The observation gathering ``ba_setup`` replaced: keyframe ids by slot, (slot, point, keypoint)."""
    pids_all = np.unique(np.concatenate([kf.point_ids[kf.point_ids >= 0] for kf in opt]))
    pids_all = pids_all[smap.valid[pids_all]]
    kf_list = list(opt)
    slot_of = {kf.id: s for s, kf in enumerate(kf_list)}
    obs_kf, obs_pt, obs_i = [], [], []
    for j, pid in enumerate(pids_all.tolist()):
        for kid, i in smap.obs[pid].items():
            if kid not in slot_of:
                kf = smap.keyframes.get(kid)
                if kf is None or kf.bad:
                    continue
                slot_of[kid] = len(kf_list)
                kf_list.append(kf)
            obs_kf.append(slot_of[kid])
            obs_pt.append(j)
            obs_i.append(i)
    return [kf.id for kf in kf_list], obs_kf, obs_pt, obs_i


def test_ba_setup_gathers_as_the_loop(real_map: SlamMap) -> None:
    kfs = real_map.good_keyframes()
    kfs[len(kfs) // 2].bad = True  # a bad observer is skipped (and restored below)
    try:
        for newest in kfs[-6:]:
            window = [newest, *real_map.covisible(newest, 4)]
            window = [kf for kf in window if not kf.bad]
            setup = ba_setup(real_map, np.ones(8), window)
            assert setup is not None
            ids, okf, opt, oi = _ba_obs_loop(real_map, window)
            assert [kf.id for kf in setup.kf_list] == ids
            assert len(ids) > len(window)  # fixed observers were added
            assert setup.obs_kf.tolist() == okf and setup.obs_pt.tolist() == opt
            uv = np.array([setup.kf_list[s].feats.un[i] for s, i in zip(okf, oi, strict=True)])
            assert np.array_equal(setup.prob.uv, uv)
    finally:
        kfs[len(kfs) // 2].bad = False

