"""Map sessions: save/load round trip, Umeyama alignment, merging ties, pointed load errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.frames import Sim3, exp_so3
from fusionkit.core.mapstore import MapSession, MapTie, align_points, load_session, merge_ties, save_session
from fusionkit.errors import InputError


def _tie(fid: str = "vmap_a") -> MapTie:
    rng = np.random.default_rng(0)
    return MapTie(fid, np.array([1.0, -2.0, 0.5]), exp_so3([0.1, -0.3, 1.2]), 0.37,
                  np.diag(rng.uniform(0.1, 1.0, 7)), rng.normal(size=(5, 3)))


def test_roundtrip(tmp_path: Path) -> None:
    s = MapSession("world", {"vmap_a": _tie()}, {"vmap_old": "vmap_a"})
    save_session(tmp_path / "s.json", s)
    r = load_session(tmp_path / "s.json")
    t0, t1 = s.maps["vmap_a"], r.maps["vmap_a"]
    np.testing.assert_allclose(t1.p_world_map, t0.p_world_map)
    np.testing.assert_allclose(t1.R_world_map, t0.R_world_map, atol=1e-12)
    np.testing.assert_allclose(t1.covariance, t0.covariance)
    np.testing.assert_allclose(t1.keyframes_map, t0.keyframes_map)
    assert t1.scale == 0.37 and r.tie("vmap_old") is not None


def test_align_points_recovers_a_similarity() -> None:
    rng = np.random.default_rng(1)
    B = rng.normal(size=(50, 3)) * 2.0
    truth = Sim3(2.5, exp_so3([0.3, 0.2, -0.9]), np.array([0.4, -1.0, 3.0]))
    A = truth.apply(B) + rng.normal(scale=1e-3, size=B.shape)
    est = align_points(A, B)
    assert est.s == pytest.approx(2.5, rel=1e-3)
    np.testing.assert_allclose(est.R, truth.R, atol=1e-3)
    np.testing.assert_allclose(est.t, truth.t, atol=1e-2)


def test_merged_tie_puts_both_maps_in_one_world() -> None:
    rng = np.random.default_rng(2)
    tie_a = _tie()
    sim_a_b = Sim3(0.8, exp_so3([0.0, 0.1, 0.5]), np.array([0.2, 0.3, -0.1]))
    p_b = rng.normal(size=(10, 3))
    tie_b = merge_ties(tie_a, sim_a_b, "vmap_b")
    np.testing.assert_allclose(tie_b.to_world(p_b), tie_a.to_world(sim_a_b.apply(p_b)), atol=1e-12)


def test_load_errors_name_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    with pytest.raises(InputError, match="no such map session file"):
        load_session(p)
    p.write_text("{nope")
    with pytest.raises(InputError, match="not a JSON map session"):
        load_session(p)
    save_session(p, MapSession("world", {"vmap_a": _tie()}))
    doc = json.loads(p.read_text())
    doc["maps"]["vmap_a"]["quat_xyzw_world_map"] = [0, 0, 0, 2.0]
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"s\.json: maps\.vmap_a\.quat_xyzw_world_map: norm 2\.0000, expected 1"):
        load_session(p)
    del doc["maps"]["vmap_a"]["scale_units_per_m"]
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"maps\.vmap_a\.scale_units_per_m: missing"):
        load_session(p)
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match="format: expected 'fusionkit-map-session'"):
        load_session(p)
