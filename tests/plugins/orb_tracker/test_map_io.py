"""Map storage (map_io.py): a save/load round trip, refused files, and localization-only mode on KITTI 06."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from fusionkit.errors import InputError
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.map_io import VERSION, load_map, read_header, save_map
from tests.plugins.orb_tracker.test_loop_closing import synthetic_loop


def test_round_trip_keeps_keyframes_points_observations_and_covisibility(tmp_path: Path) -> None:
    smap, _, _ = synthetic_loop(n_kf=20, laps=0.4, drift=False)
    smap.set_bad(smap.keyframes[5])  # culled keyframes are not written
    smap.erase_point(3)  # nor erased points
    path = tmp_path / "map.npz"
    header = save_map(smap, path, camera={"model": "pinhole", "intrinsics": [450.0, 450.0, 376.0, 240.0]})
    assert read_header(path) == json.loads(json.dumps(header))
    assert header["version"] == VERSION and header["n_keyframes"] == 19
    back, _ = load_map(path)
    assert sorted(back.keyframes) == sorted(k.id for k in smap.good_keyframes())
    assert back.n == int(smap.valid[: smap.n].sum())
    for kid, kf in back.keyframes.items():
        orig = smap.keyframes[kid]
        assert np.array_equal(kf.T_c_w, orig.T_c_w) and kf.t_ns == orig.t_ns
        assert np.array_equal(kf.feats.desc, orig.feats.desc) and np.array_equal(kf.feats.un, orig.feats.un)
        assert kf.covis == {k: w for k, w in orig.covis.items() if k != 5}
        # each keypoint names the same point (renumbered): same position and the same observers
        for i in np.flatnonzero(orig.point_ids >= 0).tolist():
            p_old, p_new = int(orig.point_ids[i]), int(kf.point_ids[i])
            assert p_new >= 0
            assert np.array_equal(back.pos[p_new], smap.pos[p_old])
            assert back.obs[p_new] == smap.obs[p_old]
        assert int((kf.point_ids >= 0).sum()) == int((orig.point_ids >= 0).sum())
    assert back.new_keyframe_id() == max(smap.keyframes) + 1


def test_bad_map_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="map file not found"):
        load_map(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, header=np.array(json.dumps({"format": "something-else", "version": 1})))
    with pytest.raises(InputError, match=r"header\.format is 'something-else'"):
        load_map(other)
    newer = tmp_path / "newer.npz"
    np.savez(newer, header=np.array(json.dumps({"format": "fusionkit-orb-map", "version": 99})))
    with pytest.raises(InputError, match=r"header\.version is 99"):
        load_map(newer)
    smap, _, _ = synthetic_loop(n_kf=6, laps=0.1, drift=False)
    good = tmp_path / "good.npz"
    save_map(smap, good)
    with np.load(good) as z:
        parts = {k: z[k] for k in z.files}
    parts["kp_point"] = parts["kp_point"][:-1]
    broken = tmp_path / "broken.npz"
    np.savez(broken, **parts)
    with pytest.raises(InputError, match="inconsistent map: kp_"):
        load_map(broken)
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(InputError, match="not a readable orb_tracker map"):
        load_map(tmp_path / "text.npz")


def test_localization_mode_needs_a_map() -> None:
    with pytest.raises(ValidationError, match="needs a map"):
        OrbTrackerConfig.model_validate({"mode": "localization"})


def test_localization_on_a_saved_map(kitti: Any, run_orb: Any, tmp_path: Path) -> None:
    """Map KITTI 06 frames 0-19, save it; then track frames 4-17 against it without adding keyframes."""
    path = tmp_path / "kitti06.npz"
    f = kitti.frames
    slam, _ = run_orb(f[:20], camera=kitti.camera, mapping="inline", n_features=1500, map_save=str(path))
    n_kf = read_header(path)["n_keyframes"]
    assert n_kf >= 5
    loc, lctx = run_orb(f[4:18], camera=kitti.camera, mapping="inline", n_features=1500, mode="localization",
                        map_load=str(path))
    states = [p.status for p in loc]
    assert "initializing" not in states  # it never starts a map of its own
    first = states.index("ok")
    assert first <= 2 and all(s == "ok" for s in states[first:]), states
    assert lctx.counters.get("relocalizations", 0) >= 1
    assert lctx.counters.get("keyframes", 0) == 0
    # the same frames get the same poses in the stored map's frame (map units; the path is ~1.5 units)
    by_t = {p.t_ns: np.asarray(p.p_m) for p in slam if p.status == "ok"}
    err = [np.linalg.norm(np.asarray(p.p_m) - by_t[p.t_ns]) for p in loc if p.status == "ok" and p.t_ns in by_t]
    span = np.linalg.norm(by_t[max(by_t)] - by_t[min(by_t)])
    assert len(err) >= 10
    assert float(np.median(err)) < 0.02 * span, (np.median(err), span)
