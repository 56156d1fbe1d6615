"""Visual maps in configs/helmet_vio.yaml's fusion node: one scale block per map, map merging when the
tracker relocalizes in an older map, and whole-map scale corrections fed back to the tracker.

The tracker is simulated (no rendering): camera poses from the simulator's truth on the 22 s square walk,
each map with its own origin (the camera at the map's first pose) and its own unit (map units per
metre), lost when the plan says so; it applies the fusion's ``MapRescale`` records to its current map as
orb_tracker does.  Run as a script for the figures of the issue-8 note::

    .venv/bin/python tests/plugins/fusion/test_fusion_maps.py
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import TransformTree
from fusionkit.core.mapstore import load_session
from fusionkit.core.node import NodeContext
from fusionkit.core.types import MapRescale, PoseEstimate, PosePrior, Record
from fusionkit.eval.align import umeyama
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader

REPO = Path(__file__).resolve().parents[3]
SECONDS = 22.0  # still 3 s, then the square walk through its corners at 5.8, 9.9, 13.9 and 18.0 s


def load_walk() -> dict[str, Any]:
    rd = SyntheticReader(f"synthetic:room?pattern=square_cw&seconds={SECONDS}&camera.enabled=false"
                         "&lidar.enabled=false", SyntheticConfig())
    tree = TransformTree()
    for parent, child, T in rd.frames():
        tree.set_static(parent, child, T)
    truth = list(rd.iter_stream("truth"))
    return {"tree": tree, "imu": list(rd.iter_stream("imu")), "t": np.array([r.t_ns for r in truth]),
            "p": np.array([r.p_m for r in truth]),
            "R": Rotation.from_quat(np.array([r.quat_xyzw for r in truth])).as_matrix(),
            "T_b_c": np.asarray(tree.lookup("base_link", "cam0"))}


@pytest.fixture(scope="module")
def walk() -> dict[str, Any]:
    return load_walk()


class SimTracker:
    """20 Hz camera poses in the map ``plan(t_s)`` names (None: lost; before ``start_s``: initializing).
    A map's origin and rotation are the camera's at its first pose; its positions grow by the camera's
    displacements times its unit (``units[frame]`` map units per metre, times ``1 + drift[frame] * (t_s -
    the map's start)``: a monocular map's scale drift); a map seen again goes on from where it was left
    (a relocalization).  ``MapRescale`` of the current map multiplies it, positions and unit."""

    def __init__(self, w: dict[str, Any], plan: Callable[[float], str | None], units: dict[str, float],
                 drift: dict[str, float] | None = None, start_s: float = 3.9, noise_m: float = 0.003) -> None:
        self.w, self.plan, self.units, self.start_s, self.noise_m = w, plan, dict(units), start_s, noise_m
        self.drift = drift or {}
        self.maps: dict[str, dict[str, Any]] = {}
        self.current = "map"
        self.rescales: list[tuple[int, str, float]] = []
        self.rng = np.random.default_rng(1)

    def unit(self, f: str, t_s: float) -> float:
        return self.units[f] * (1.0 + self.drift.get(f, 0.0) * (t_s - self.maps[f]["t0"]))

    def control(self, rec: Record) -> None:
        if isinstance(rec, MapRescale) and rec.frame_id == self.current:
            self.units[rec.frame_id] *= rec.factor
            self.maps[rec.frame_id]["z"] = self.maps[rec.frame_id]["z"] * rec.factor
            self.rescales.append((rec.t_ns, rec.frame_id, rec.factor))

    def pose(self, k: int) -> PoseEstimate:
        w = self.w
        t_ns = int(w["t"][k])
        t_s = (t_ns - w["t"][0]) * 1e-9
        c = w["p"][k] + w["R"][k] @ w["T_b_c"][:3, 3]
        Rc = w["R"][k] @ w["T_b_c"][:3, :3]
        f = self.plan(t_s) if t_s >= self.start_s else None
        if f is None:
            return PoseEstimate(t_ns, np.zeros(3), np.array([0, 0, 0, 1.0]), self.current, "cam0", None,
                                "initializing" if t_s < self.start_s else "lost")
        self.current = f
        m = self.maps.setdefault(f, {"R0": Rc, "z": np.zeros(3), "c": c, "t0": t_s})
        m["z"] = m["z"] + self.unit(f, t_s) * (m["R0"].T @ (c - m["c"]))
        m["c"] = c
        z = m["z"] + self.rng.normal(0.0, self.noise_m * self.unit(f, t_s), 3)
        return PoseEstimate(t_ns, z, Rotation.from_matrix(m["R0"].T @ Rc).as_quat(), f, "cam0", None, "ok")


def run(w: dict[str, Any], tracker: SimTracker, out_dir: Path | None = None, source: dict[str, Any] | None = None,
        **params_over: Any) -> dict[str, Any]:
    """The config's fusion node over the IMU and the simulated tracker (its feedback wired)."""
    params = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())["nodes"]["fusion"]["params"]
    params.update(params_over)
    params["sources"]["pose_orb"].update(source or {})
    outs: dict[str, list[Record]] = {"map": [], "odom": []}

    def emit(port: str, r: Record) -> None:
        if port in outs:
            outs[port].append(r)
        elif port == "tracker_prior" and not isinstance(r, PosePrior):
            tracker.control(r)

    ctx = NodeContext("fusion", emit, w["tree"], output_dir=out_dir)
    node = FusionEkf("fusion", FusionConfig.model_validate(params), ctx)
    imu = ((r.t_ns, 0, "imu", r) for r in w["imu"])
    cam = ((int(w["t"][k]), 1, "pose_orb", k) for k in range(0, len(w["t"]), 10))
    for _, _, port, r in heapq.merge(imu, cam, key=lambda x: (x[0], x[1])):
        node.process(port, tracker.pose(r) if port == "pose_orb" else r)
    node.close()
    m = outs["map"]
    t = np.array([r.t_ns for r in m])
    p = np.array([r.p_m for r in m])
    i = np.clip(np.searchsorted(w["t"], t), 0, len(w["t"]) - 1)
    S = umeyama(p, w["p"][i], with_scale=False)
    e = np.linalg.norm(S.apply(p) - w["p"][i], axis=1)
    gaps = np.diff(np.concatenate([[w["t"][0]], t])) * 1e-9
    assert node.engine is not None
    x = node.engine.flt.x
    return {"ate": float(np.sqrt(np.mean(e**2))), "gap": float(gaps.max()), "counters": dict(ctx.counters),
            "t_s": (t - w["t"][0]) * 1e-9, "err": S.apply(p) - w["p"][i], "node": node,
            "scales": {fid: float(x[vm.scale_block][0]) for fid, vm in node.sources.vmaps.items()}}


def jump_m(res: dict[str, Any], t0_s: float, t1_s: float) -> float:
    """The largest step of the map output's error (after the SE3 alignment) between two consecutive
    outputs in ``[t0_s, t1_s]``, m: how far the output jumps beyond the true motion."""
    k = (res["t_s"] >= t0_s) & (res["t_s"] <= t1_s)
    return float(np.linalg.norm(np.diff(res["err"][k], axis=0), axis=1).max())


def _reset(t_s: float) -> str | None:  # lost at 10 s, a new map from 11 s on
    return "map" if t_s < 10.0 else None if t_s < 11.0 else "map_1"


def _relocalized(t_s: float) -> str | None:  # ... and back in the first map (a relocalization) at 15 s
    return "map" if t_s < 10.0 or t_s >= 15.0 else None if t_s < 11.0 else "map_1"


UNITS = {"map": 0.25, "map_1": 0.8}  # the new map has another unit


# -- one scale block per map ------------------------------------------------------------------------------
def test_new_map_gets_its_own_scale_without_a_jump_or_gap(walk: dict[str, Any], tmp_path: Path) -> None:
    res = run(walk, SimTracker(walk, _reset, UNITS), tmp_path / "own", per_map_scale=True)
    assert res["counters"]["visual_maps"] == 2
    assert res["gap"] <= 0.1, res["gap"]  # the IMU carries the output through the loss
    assert jump_m(res, 9.5, 13.0) < 0.06, jump_m(res, 9.5, 13.0)  # measured 0.044 m (the new map's first poses)
    assert res["ate"] < 0.045, res["ate"]
    # each map keeps its own unit, in the filter and in the saved session
    assert abs(res["scales"]["map"] / 0.25 - 1) < 0.03 and abs(res["scales"]["map_1"] / 0.8 - 1) < 0.03, res["scales"]
    session = load_session(tmp_path / "own" / "map_session.json")
    assert abs(session.maps["map"].scale / 0.25 - 1) < 0.03, session.maps["map"].scale
    assert abs(session.maps["map_1"].scale / 0.8 - 1) < 0.03, session.maps["map_1"].scale
    # one shared scale (per_map_scale off): the first map's unit is lost with the new map
    run(walk, SimTracker(walk, _reset, UNITS), tmp_path / "shared", per_map_scale=False)
    old = load_session(tmp_path / "shared" / "map_session.json").maps["map"].scale
    assert abs(old / 0.25 - 1) > 0.5, old


def test_a_new_map_tied_at_once_starts_its_own_scale(walk: dict[str, Any]) -> None:
    """No inertial baseline: a new map is tied at its first pose.  With its own scale block it starts at
    init.scale; with the shared one it starts at the old map's unit, is gated out and its scale reset."""
    init = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())["nodes"]["fusion"]["params"]["init"]
    init["scale_baseline_m"] = None
    own = run(walk, SimTracker(walk, _reset, UNITS), per_map_scale=True, init=init)
    shared = run(walk, SimTracker(walk, _reset, UNITS), init=init, per_map_scale=False)
    assert abs(own["scales"]["map_1"] / 0.8 - 1) < 0.03, own["scales"]
    assert own["counters"].get("updates_rejected", 0) == 0, own["counters"]
    assert shared["counters"].get("updates_rejected", 0) > 0, shared["counters"]  # measured 5, and a scale reset
    # measured: jump 0.053 m (shared 0.099 m), ATE 0.024 m (shared 0.038 m)
    assert jump_m(own, 10.0, 13.0) < 0.07 and jump_m(own, 10.0, 13.0) < jump_m(shared, 10.0, 13.0)
    assert own["ate"] < 0.035 and own["ate"] < shared["ate"], (own["ate"], shared["ate"])
    assert own["gap"] <= 0.1


# -- merging ----------------------------------------------------------------------------------------------
def test_relocalization_in_the_old_map_merges_the_maps(walk: dict[str, Any], tmp_path: Path) -> None:
    def plan(t_s: float) -> str | None:  # the merged map's id once more at 19-20 s: fused in the old map
        return "map_1" if 19.0 <= t_s < 20.0 else _relocalized(t_s)

    res = run(walk, SimTracker(walk, plan, UNITS), tmp_path, per_map_scale=True)
    c = res["counters"]
    assert c["visual_maps_merged"] == 1 and c["visual_maps"] == 2
    assert list(res["node"].sources.vmaps) == ["map"]  # map_1's block is free again
    assert c["visual_poses_of_merged_maps"] == 20  # map_1's poses after the merge update map's tie
    assert c.get("updates_rejected", 0) == 0
    assert res["gap"] <= 0.1
    assert jump_m(res, 14.9, 16.0) < 0.02, jump_m(res, 14.9, 16.0)  # measured 0.014 m (relocalized at 15 s)
    assert res["ate"] < 0.045, res["ate"]
    # the saved session ties map_1 through map: with its own unit
    session = load_session(tmp_path / "map_session.json")
    assert abs(session.maps["map_1"].scale / 0.8 - 1) < 0.03, session.maps["map_1"].scale
    # no merge: both blocks stay, map_1's stale tie is used again at 19 s
    off = run(walk, SimTracker(walk, plan, UNITS), per_map_scale=True, merge_returning_maps="off")
    assert "visual_maps_merged" not in off["counters"] and len(off["node"].sources.vmaps) == 2


# -- whole-map scale corrections ---------------------------------------------------------------------------
RESCALE = {"settled_std_frac": 0.02, "deadband_frac": 0.05, "min_interval_s": 5.0, "min_poses": 20}


def test_scale_correction_makes_the_tracker_map_metric_once(walk: dict[str, Any]) -> None:
    tr = SimTracker(walk, lambda t: "map", {"map": 0.25})
    res = run(walk, tr, map_rescale=RESCALE, per_map_scale=True)
    assert len(tr.rescales) == 1, tr.rescales  # once: after it the scale is 1, inside the dead band
    assert res["counters"]["map_rescales_sent"] == 1
    assert abs(tr.units["map"] - 1.0) < 0.03, tr.units  # the tracker's map is metric
    assert abs(res["scales"]["map"] - 1.0) < 0.03, res["scales"]  # and the filter's scale block followed
    assert res["ate"] < 0.045, res["ate"]
    assert res["gap"] <= 0.1
    t_fix = (tr.rescales[0][0] - walk["t"][0]) * 1e-9
    assert jump_m(res, t_fix - 0.5, t_fix + 1.0) < 0.03  # the correction itself moves nothing
    # the filter's scale sigma scaled with it: relative sigma unchanged, below the settle threshold
    node = res["node"]
    i_s = node.layout.slice("scale").start
    assert np.sqrt(node.engine.flt.P[i_s, i_s]) < 0.02


def test_each_new_map_is_corrected_on_its_own(walk: dict[str, Any]) -> None:
    def plan(t_s: float) -> str | None:  # lost at 12 s, a new map from 13 s on
        return "map" if t_s < 12.0 else None if t_s < 13.0 else "map_1"

    tr = SimTracker(walk, plan, UNITS)
    res = run(walk, tr, map_rescale=RESCALE, per_map_scale=True)
    assert [f for _, f, _ in tr.rescales] == ["map", "map_1"], tr.rescales
    assert abs(tr.units["map_1"] - 1.0) < 0.04, tr.units
    assert res["ate"] < 0.045 and res["gap"] <= 0.1, res["ate"]


if __name__ == "__main__":  # figures for the note
    w = load_walk()
    no_baseline = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())["nodes"]["fusion"]["params"][
        "init"]
    no_baseline["scale_baseline_m"] = None
    for name, plan, kw, win in (
            ("reset, shared scale", _reset, {"per_map_scale": False}, (9.5, 13.0)),
            ("reset, per_map_scale", _reset, {"per_map_scale": True}, (9.5, 13.0)),
            ("reset, no baseline, shared", _reset, {"init": no_baseline, "per_map_scale": False}, (10.0, 13.0)),
            ("reset, no baseline, per_map", _reset, {"init": no_baseline, "per_map_scale": True}, (10.0, 13.0)),
            ("relocalized, merge off", _relocalized, {"per_map_scale": True, "merge_returning_maps": "off"},
             (14.9, 16.0)),
            ("relocalized, merge retie", _relocalized, {"per_map_scale": True}, (14.9, 16.0)),
            ("relocalized, merge correct", _relocalized, {"per_map_scale": True, "merge_returning_maps": "correct"},
             (14.9, 16.0)),
            ("one map, no rescale", lambda t: "map", {"per_map_scale": True}, (10.0, 12.0)),
            ("one map, map_rescale", lambda t: "map", {"per_map_scale": True, "map_rescale": RESCALE}, (10.0, 12.0))):
        tr = SimTracker(w, plan, UNITS)
        r = run(w, tr, **kw)
        print(f"{name:30s} ATE {r['ate']:.4f} m  gap {r['gap']:.3f} s  jump {win} s {jump_m(r, *win):.4f} m  "
              f"rejected {r['counters'].get('updates_rejected', 0)}  scales "
              f"{ {k: round(v, 4) for k, v in r['scales'].items()} }  tracker units "
              f"{ {k: round(v, 4) for k, v in tr.units.items()} }  rescales "
              f"{[(round((t - w['t'][0]) * 1e-9, 2), f, round(k, 4)) for t, f, k in tr.rescales]}")
