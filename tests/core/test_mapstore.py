"""Map sessions: save/load round trip, Umeyama alignment, merging ties, pointed load errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.frames import Sim3, exp_so3
from fusionkit.core.mapstore import (
    MapSession,
    MapTie,
    OccupancyGrid,
    align_points,
    load_grid,
    load_session,
    merge_ties,
    save_grid,
    save_session,
)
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


def test_occupancy_grid_roundtrip_through_a_session(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    prob = rng.uniform(0.0, 1.0, (30, 50)).astype(np.float32)
    grid = OccupancyGrid("map", 0.05, np.array([-1.25, 2.5]), prob)
    save_grid(tmp_path / "map_grid.npz", grid)
    save_session(tmp_path / "s.json", MapSession("world", {}, {}, {"map": "map_grid.npz"}))
    s = load_session(tmp_path / "s.json")
    back = load_grid(tmp_path / s.grids["map"])
    assert back.frame_id == "map" and back.resolution_m == 0.05
    np.testing.assert_array_equal(back.probability, prob)
    np.testing.assert_allclose(back.origin_xy_m, [-1.25, 2.5])
    # cell (row 3, col 7) spans x in [-0.9, -0.85), y in [2.65, 2.7)
    np.testing.assert_array_equal(back.cell_of([-0.87, 2.68]), [3, 7])


def test_session_without_grids_is_written_as_before(tmp_path: Path) -> None:
    save_session(tmp_path / "s.json", MapSession("world", {"vmap_a": _tie()}))
    assert "grids" not in json.loads((tmp_path / "s.json").read_text())
    assert load_session(tmp_path / "s.json").grids == {}


def test_grid_load_errors_name_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "g.npz"
    with pytest.raises(InputError, match="no such occupancy grid file"):
        load_grid(p)
    p.write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"g\.npz: not an occupancy grid \.npz"):
        load_grid(p)
    np.savez(p, format=np.array("fusionkit-occupancy-grid"), version=np.array(1), frame_id=np.array("map"),
             resolution_m=np.array(-1.0), origin_xy_m=np.zeros(2), probability=np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"g\.npz: resolution_m: expected a positive number"):
        load_grid(p)
    with pytest.raises(ValueError, match=r"within 0\.\.1"):
        save_grid(p, OccupancyGrid("map", 0.1, np.zeros(2), np.full((2, 2), 1.5, np.float32)))
    s = tmp_path / "s.json"
    save_session(s, MapSession("world"))
    doc = json.loads(s.read_text())
    doc["grids"] = ["map_grid.npz"]
    s.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"s\.json: grids: expected a mapping"):
        load_session(s)
