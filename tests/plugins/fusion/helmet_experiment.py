"""The helmet VIO pipeline (configs/helmet_vio.yaml) on a simulated walk, taken apart (not collected by pytest).

Render a walk once, then track and fuse it as often as needed::

    fusionkit simulate --pattern square_cw --output runs/vio/square_cw --set lidar.enabled=false
    .venv/bin/python tests/plugins/fusion/helmet_experiment.py track runs/vio/square_cw runs/vio/sq.pkl
    .venv/bin/python tests/plugins/fusion/helmet_experiment.py fuse runs/vio/square_cw runs/vio/sq.pkl
    .venv/bin/python tests/plugins/fusion/helmet_experiment.py tracker runs/vio/square_cw runs/vio/sq.pkl

``track`` runs the config's ``tracker`` node alone over the camera frames (no feedback) and pickles its
poses; ``fuse`` runs the config's ``fusion`` node over the IMU and those poses (seconds, not minutes)
and prints ATE (SE3 only), the Sim(3) scale error, the largest output gap, and when the scale state
came within 1 % of the map's true scale; ``tracker`` prints the tracker's own Sim(3) error, states and
map epochs.  ``--set key=value`` overrides a node parameter (dotted, YAML values).
"""

from __future__ import annotations

import argparse
import heapq
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import TransformTree
from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate
from fusionkit.eval.align import umeyama
from fusionkit.plugins.euroc.config import EurocConfig
from fusionkit.plugins.euroc.reader import EurocReader
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.node import OrbTracker

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "helmet_vio.yaml"


def _params(node: str, sets: list[str]) -> dict[str, Any]:
    doc = yaml.safe_load(CONFIG.read_text())
    params: dict[str, Any] = doc["nodes"][node]["params"]
    for s in sets:
        key, _, val = s.partition("=")
        who, _, dotted = key.partition(":")
        if who != node:
            continue
        d = params
        *head, last = dotted.split(".")
        for k in head:
            d = d.setdefault(k, {})
        d[last] = yaml.safe_load(val)
    return params


def _reader(folder: str) -> tuple[EurocReader, TransformTree]:
    rd = EurocReader(folder, EurocConfig())
    tree = TransformTree()
    for parent, child, T in rd.frames():
        tree.set_static(parent, child, T)
    return rd, tree


def _truth(rd: EurocReader) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tr = list(rd.iter_stream("truth"))
    t = np.array([r.t_ns for r in tr], dtype=np.int64)
    p = np.array([r.p_m for r in tr])
    R = Rotation.from_quat(np.array([r.quat_xyzw for r in tr])).as_matrix()
    return t, p, R


def _at(t_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_ref, t), 0, len(t_ref) - 1)
    return i


def track(folder: str, out: str, sets: list[str], truth_prior: bool = False) -> None:
    """The tracker alone; ``truth_prior``: the true body poses on its ``prior`` port (an ideal motion prior)."""
    rd, tree = _reader(folder)
    poses: list[PoseEstimate] = []
    ctx = NodeContext("tracker", lambda port, r: poses.append(r) if port == "pose" else None, tree)
    params = _params("tracker", sets)
    truth = iter(list(rd.iter_stream("truth")) if truth_prior else [])
    if truth_prior:
        params["T_body_cam"] = np.asarray(tree.lookup("base_link", "cam0")).tolist()
    node = OrbTracker("tracker", OrbTrackerConfig.model_validate(params), ctx)
    pending = next(truth, None)
    for k, rec in enumerate(rd.iter_stream("cam0")):
        while pending is not None and pending.t_ns <= rec.t_ns:
            node.process("prior", pending)
            pending = next(truth, None)
        node.process("camera", rec)
        if k % 100 == 0:
            print(f"frame {k}: {poses[-1].status}", file=sys.stderr)
    node.close()
    print(ctx.counters, file=sys.stderr)
    with open(out, "wb") as f:
        pickle.dump(poses, f)


def tracker_report(folder: str, pkl: str) -> None:
    rd, tree = _reader(folder)
    T_b_c = np.asarray(tree.lookup("base_link", "cam0"))
    t_ref, p_ref, R_ref = _truth(rd)
    poses: list[PoseEstimate] = pickle.loads(Path(pkl).read_bytes())
    states: dict[str, int] = {}
    for p in poses:
        states[p.status] = states.get(p.status, 0) + 1
    print("states", states)
    epochs: dict[str, list[PoseEstimate]] = {}
    for p in poses:
        if p.status == "ok":
            epochs.setdefault(p.frame_id, []).append(p)
    last = None
    for p in poses:
        if p.status != last:
            print(f"  {(p.t_ns - poses[0].t_ns) * 1e-9:7.2f} s {p.status} {p.frame_id}")
            last = p.status
    for fid, ps in epochs.items():
        t = np.array([p.t_ns for p in ps])
        i = _at(t_ref, t)
        c_ref = p_ref[i] + np.einsum("nij,j->ni", R_ref[i], T_b_c[:3, 3])
        est = np.array([p.p_m for p in ps])
        S = umeyama(est, c_ref, with_scale=True)
        e = np.linalg.norm(S.apply(est) - c_ref, axis=1)
        print(f"map {fid}: {len(ps)} ok poses, {(t[-1] - t[0]) * 1e-9:.1f} s, Sim3 ATE {np.sqrt(np.mean(e**2)):.4f} m,"
              f" max {e.max():.3f} m, map units per metre {1 / S.s:.4f}")
        # local scale: windows of 2 s, the map's units per metre there
        t0 = t[0]
        for w0 in np.arange(0, (t[-1] - t0) * 1e-9, 2.0):
            sel = (t - t0 >= w0 * 1e9) & (t - t0 < (w0 + 2) * 1e9)
            if sel.sum() < 10:
                continue
            d_est = np.linalg.norm(np.diff(est[sel], axis=0), axis=1).sum()
            d_ref = np.linalg.norm(np.diff(c_ref[sel], axis=0), axis=1).sum()
            print(f"    {(t0 - poses[0].t_ns) * 1e-9 + w0:5.1f}-{(t0 - poses[0].t_ns) * 1e-9 + w0 + 2:5.1f} s: "
                  f"path ratio {d_est / max(d_ref, 1e-9):.4f}, err {np.sqrt(np.mean(e[sel]**2)):.3f} m")


def fuse(folder: str, pkl: str, sets: list[str], quiet: bool = False) -> dict[str, float]:
    rd, tree = _reader(folder)
    t_ref, p_ref, R_ref = _truth(rd)
    T_b_c = np.asarray(tree.lookup("base_link", "cam0"))
    poses: list[PoseEstimate] = pickle.loads(Path(pkl).read_bytes())
    out: list[PoseEstimate] = []
    ctx = NodeContext("fusion", lambda port, r: out.append(r) if port == "map" else None, tree)
    node = FusionEkf("fusion", FusionConfig.model_validate(_params("fusion", sets)), ctx)
    imu = ((r.t_ns, 0, "imu", r) for r in rd.iter_stream("imu0"))
    vis = ((r.t_ns, 1, "pose", r) for r in poses)
    ts, ss = [], []
    for t, _, kind, r in heapq.merge(imu, vis, key=lambda x: (x[0], x[1])):
        if kind == "imu":
            node.process("imu", r)
            continue
        node.process("pose_orb", r)
        if node.engine is not None and node._vmaps:
            ts.append(t)
            ss.append(float(node.engine.flt.x["scale"][0]))
    node.close()
    t_est = np.array([r.t_ns for r in out], dtype=np.int64)
    p_est = np.array([r.p_m for r in out])
    i = _at(t_ref, t_est)
    S = umeyama(p_est, p_ref[i], with_scale=False)
    e = np.linalg.norm(S.apply(p_est) - p_ref[i], axis=1)
    S3 = umeyama(p_est, p_ref[i], with_scale=True)
    # drift from the start: the first output pose put on the truth's (both start standing still)
    R0 = R_ref[i[0]] @ Rotation.from_quat(out[0].quat_xyzw).as_matrix().T
    d_first = p_ref[i] - (p_est - p_est[0]) @ R0.T - p_ref[i[0]]
    gaps = np.diff(np.concatenate([[t_ref[0]], t_est, [t_ref[-1]]])) * 1e-9
    # the scale state against the map's true local scale (map units per metre from a Sim3 fit of the
    # tracker's ok poses against the truth camera over the 2 s around each instant, same map only)
    speed = np.linalg.norm(np.diff(p_ref, axis=0), axis=1) / np.diff(t_ref * 1e-9)
    t_motion = int(t_ref[int(np.argmax(speed > 0.1))])
    ok = [p for p in poses if p.status == "ok"]
    tv = np.array([p.t_ns for p in ok])
    zv = np.array([p.p_m for p in ok])
    fv = np.array([p.frame_id for p in ok])
    iv = _at(t_ref, tv)
    cv = p_ref[iv] + np.einsum("nij,j->ni", R_ref[iv], T_b_c[:3, 3])
    s_loc = np.full(len(tv), np.nan)
    for k in range(0, len(tv), 2):
        sel = (np.abs(tv - tv[k]) <= 1e9) & (fv == fv[k])
        if sel.sum() >= 10:
            s_loc[k] = 1.0 / umeyama(zv[sel], cv[sel], with_scale=True).s
    good = ~np.isnan(s_loc)
    ts_a, ss_a = np.array(ts), np.array(ss)
    j = np.clip(np.searchsorted(tv[good], ts_a), 0, good.sum() - 1)
    rel = ss_a / s_loc[good][j] - 1
    inside = np.abs(rel) <= 0.01
    first_in = ts_a[np.argmax(inside)] if inside.any() else np.inf
    s_true = float(np.median(s_loc[good]))
    t_conv = first_in
    res = {"ate_se3_m": float(np.sqrt(np.mean(e**2))), "ate_max_m": float(e.max()),
           "sim3_scale_err": float(abs(S3.s - 1)), "largest_gap_s": float(gaps.max()),
           "map_units_per_m": s_true, "final_scale": float(ss_a[-1]) if len(ss_a) else float("nan"),
           "scale_first_within_1pct_after_motion_s": float((t_conv - t_motion) * 1e-9),
           "scale_within_1pct_fraction": float(inside.mean()) if len(inside) else 0.0,
           "scale_rel_err_median": float(np.median(np.abs(rel))) if len(rel) else float("nan")}
    if not quiet:
        for k, v in res.items():
            print(f"{k}: {v:.4f}")
        print({k: v for k, v in ctx.counters.items()})
        for w0 in range(0, 30, 2):
            sel = (t_est - t_ref[0] >= w0 * 1e9) & (t_est - t_ref[0] < (w0 + 2) * 1e9)
            if sel.any():
                k = np.flatnonzero(sel)[0]
                R_e = Rotation.from_quat(out[k].quat_xyzw).as_matrix()
                yaw_err = Rotation.from_matrix(S.R @ R_e @ R_ref[i[k]].T).as_rotvec()
                d = S.apply(p_est[k:k + 1])[0] - p_ref[i[k]]
                print(f"  {w0:2d}-{w0 + 2:2d} s: drift from the start {np.round(d_first[k], 3)} m; "
                      f"ATE {np.sqrt(np.mean(e[sel]**2)):.3f} m; at {w0} s error "
                      f"{np.round(d, 3)} m, rotation error {np.round(np.degrees(yaw_err), 2)} deg")
        for k in range(0, len(ts_a), max(1, len(ts_a) // 15)):
            print(f"  t={(ts_a[k] - t_ref[0]) * 1e-9:6.2f} s scale {ss_a[k]:.4f} ({rel[k]:+.3%} of the local one)")
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["track", "fuse", "tracker"])
    ap.add_argument("folder")
    ap.add_argument("pkl")
    ap.add_argument("--set", action="append", default=[], help="node:dotted.key=value")
    ap.add_argument("--truth-prior", action="store_true", help="track: true body poses as the motion prior")
    a = ap.parse_args()
    if a.what == "track":
        track(a.folder, a.pkl, a.set, a.truth_prior)
    elif a.what == "fuse":
        fuse(a.folder, a.pkl, a.set)
    else:
        tracker_report(a.folder, a.pkl)


if __name__ == "__main__":
    main()
