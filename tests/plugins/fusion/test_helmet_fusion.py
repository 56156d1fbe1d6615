"""configs/helmet_vio.yaml's fusion node on what the ORB tracker does to it on the simulated helmet walk,
without rendering: tracker poses made from the simulator's truth camera, in map units, with the
failure the real tracker shows (its scale collapses to a quarter in a fast corner turn, measured with
tests/plugins/fusion/helmet_experiment.py), a map reset with a new frame id, and the feedback loop."""

from __future__ import annotations

import heapq
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import TransformTree
from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate, PosePrior, Record
from fusionkit.eval.align import umeyama
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader

REPO = Path(__file__).resolve().parents[3]
SECONDS = 22.0  # still 3 s, then the square walk through its corners at 5.8, 9.9, 13.9 and 18.0 s


@pytest.fixture(scope="module")
def walk() -> dict[str, Any]:
    rd = SyntheticReader(f"synthetic:room?pattern=square_cw&seconds={SECONDS}&camera.enabled=false"
                         "&lidar.enabled=false", SyntheticConfig())
    tree = TransformTree()
    for parent, child, T in rd.frames():
        tree.set_static(parent, child, T)
    truth = list(rd.iter_stream("truth"))
    return {"tree": tree, "imu": list(rd.iter_stream("imu")), "truth": truth,
            "t": np.array([r.t_ns for r in truth]), "p": np.array([r.p_m for r in truth]),
            "R": Rotation.from_quat(np.array([r.quat_xyzw for r in truth])).as_matrix(),
            "T_b_c": np.asarray(tree.lookup("base_link", "cam0"))}


def _tracker_poses(w: dict[str, Any], scale_of_t: Any, frame_of_t: Any = lambda t: "map",
                   start_s: float = 3.9, noise_m: float = 0.003) -> list[PoseEstimate]:
    """20 Hz camera poses in a map that starts at ``start_s`` (a tracker initialises on parallax),
    in map units: displacements scaled by ``scale_of_t(t_s)`` (a drifting or collapsing scale)."""
    rng = np.random.default_rng(1)
    T_b_c = w["T_b_c"]
    out: list[PoseEstimate] = []
    frame, z, c_prev, R0 = None, np.zeros(3), None, None
    for k in range(0, len(w["t"]), 10):
        t_s = (w["t"][k] - w["t"][0]) * 1e-9
        c = w["p"][k] + w["R"][k] @ T_b_c[:3, 3]
        Rc = w["R"][k] @ T_b_c[:3, :3]
        if t_s < start_s:
            out.append(PoseEstimate(int(w["t"][k]), np.zeros(3), np.array([0, 0, 0, 1.0]), "map", "cam0", None,
                                    "initializing"))
            continue
        f = frame_of_t(t_s)
        if f is None:
            out.append(PoseEstimate(int(w["t"][k]), z, np.array([0, 0, 0, 1.0]), frame or "map", "cam0", None,
                                    "lost"))
            c_prev = None
            continue
        if f != frame:  # a new map: its origin is the camera here
            frame, z, R0 = f, np.zeros(3), Rc
        elif c_prev is not None:
            z = z + scale_of_t(t_s) * (R0.T @ (c - c_prev))
        c_prev = c
        zn = z + rng.normal(0.0, noise_m * scale_of_t(t_s), 3)
        out.append(PoseEstimate(int(w["t"][k]), zn, Rotation.from_matrix(R0.T @ Rc).as_quat(), frame, "cam0",
                                None, "ok"))
    return out


def _fuse(w: dict[str, Any], poses: list[PoseEstimate], **over: Any) -> tuple[dict[str, Any], list[Record]]:
    params = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())["nodes"]["fusion"]["params"]
    for k, v in over.items():
        params["sources"]["pose_orb"][k] = v
    outs: dict[str, list[Record]] = {"map": [], "tracker_prior": []}
    ctx = NodeContext("fusion", lambda port, r: outs[port].append(r) if port in outs else None, w["tree"])
    node = FusionEkf("fusion", FusionConfig.model_validate(params), ctx)
    imu = ((r.t_ns, 0, "imu", r) for r in w["imu"])
    vis = ((r.t_ns, 1, "pose_orb", r) for r in poses)
    for _, _, port, r in heapq.merge(imu, vis, key=lambda x: (x[0], x[1])):
        node.process(port, r)
    node.close()
    m = outs["map"]
    t = np.array([r.t_ns for r in m])
    p = np.array([r.p_m for r in m])
    i = np.clip(np.searchsorted(w["t"], t), 0, len(w["t"]) - 1)
    S = umeyama(p, w["p"][i], with_scale=False)
    e = np.linalg.norm(S.apply(p) - w["p"][i], axis=1)
    gaps = np.diff(np.concatenate([[w["t"][0]], t])) * 1e-9
    res = {"ate": float(np.sqrt(np.mean(e**2))), "gap": float(gaps.max()),
           "scale_err": abs(umeyama(p, w["p"][i], with_scale=True).s - 1.0), "counters": dict(ctx.counters)}
    return res, outs["tracker_prior"]


def _collapse(t_s: float) -> float:
    return 0.25 if t_s < 18.3 else 0.06


def test_scale_collapse_in_a_turn_is_tied_again(walk: dict[str, Any]) -> None:
    res, _ = _fuse(walk, _tracker_poses(walk, _collapse))
    assert res["counters"].get("pose_orb_scale_resets", 0) + res["counters"].get("pose_orb_anchors_after_turn", 0) >= 1
    assert res["ate"] < 0.045, res  # measured 0.028 m (0.64 m tied once, below)
    assert res["gap"] <= 0.1, res
    # the same poses tied once (the previous behaviour) go far off
    once, _ = _fuse(walk, _tracker_poses(walk, _collapse), reanchor_rotation_rad=None, turn_skip_rad_s=None,
                    reanchor_after_rejections=None, scale_turn_std=None)
    assert once["ate"] > 3 * res["ate"], (once, res)


def test_new_map_after_a_loss_gets_its_own_tie(walk: dict[str, Any]) -> None:
    def frame(t_s: float) -> str | None:
        return "map" if t_s < 10.0 else None if t_s < 11.0 else "map_1"

    def scale(t_s: float) -> float:
        return 0.25 if t_s < 10.0 else 0.8  # the new map has another unit

    res, _ = _fuse(walk, _tracker_poses(walk, scale, frame))
    assert res["counters"]["visual_maps"] == 2
    assert res["gap"] <= 0.1, res  # the IMU carries the output through the loss and the new map's baseline
    assert res["ate"] < 0.045, res  # measured 0.025 m


def test_tracker_prior_is_the_camera_in_its_map(walk: dict[str, Any]) -> None:
    poses = _tracker_poses(walk, lambda t: 0.25)
    _, priors = _fuse(walk, poses)
    assert priors and all(isinstance(p, PosePrior) and p.frame_id == "map" for p in priors)
    by_t = {p.t_ns: p for p in priors}
    err = [np.linalg.norm(np.asarray(by_t[q.t_ns].p_m) - q.p_m) / 0.25 for q in poses
           if q.status == "ok" and q.t_ns in by_t and (q.t_ns - walk["t"][0]) * 1e-9 > 8.0]
    assert len(err) > 100
    assert float(np.median(err)) < 0.02, np.median(err)  # metres, once the scale is known
