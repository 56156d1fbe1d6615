"""configs/helmet_vio.yaml closed loop (the tracker gets the fusion's prior), with the tracker's own poses
kept, so that its map scale can be followed through the turns (not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/helmet_loop_experiment.py INPUT OUT [node.key=value ...]

INPUT is what `fusionkit run --input` takes (a simulated folder, or "synthetic:room?pattern=..."); OUT a
run directory (the tracker's poses are kept in OUT/tracker_poses.pkl, for
``helmet_experiment.py fuse FOLDER OUT/tracker_poses.pkl``).  ``tracker.prior_rotation_std_rad=1e-3``
sets a tracker parameter (YAML values).  Prints
the fused ATE (SE3 only), the Sim(3) scale error, the largest output gap, and the tracker's map scale
(map units per metre, Sim(3) fits over 1 s windows of its ok poses against the true camera) over time.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.core.types import PoseEstimate
from fusionkit.eval.align import umeyama
from fusionkit.plugins.orb_tracker.node import OrbTracker
from fusionkit.runner import run_pipeline

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "helmet_vio.yaml"


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4], Rotation.from_quat(a[:, 4:8]).as_matrix()


def main(source: str, out: Path, sets: list[str]) -> dict[str, Any]:
    doc = yaml.safe_load(CONFIG.read_text())
    for s in sets:
        key, _, val = s.partition("=")
        node, _, dotted = key.partition(".")
        d = doc["nodes"][node]["params"]
        *path, last = dotted.split(".")
        for p in path:
            d = d.setdefault(p, {})
        d[last] = yaml.safe_load(val)
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / "config.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    poses: list[PoseEstimate] = []
    emit = OrbTracker._emit

    def keep(self: OrbTracker, t_ns: int, state: str) -> None:
        emit(self, t_ns, state)
        T = self._T_w_c_last
        poses.append(PoseEstimate(t_ns, T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat(),
                                  self.map_frame, "cam0", None, state))

    OrbTracker._emit = keep  # type: ignore[method-assign]
    try:
        res = run_pipeline(cfg, source, out)
    finally:
        OrbTracker._emit = emit  # type: ignore[method-assign]
    with open(out / "tracker_poses.pkl", "wb") as f:  # for helmet_experiment.py fuse (the fusion offline)
        pickle.dump(poses, f)
    t_est, p_est, _ = _tum(out / "trajectory.tum")
    t_ref, p_ref, R_ref = _tum(out / "truth.tum")
    i = np.clip(np.searchsorted(t_ref, t_est), 0, len(t_ref) - 1)
    e = np.linalg.norm(umeyama(p_est, p_ref[i], with_scale=False).apply(p_est) - p_ref[i], axis=1)
    s3 = umeyama(p_est, p_ref[i], with_scale=True).s
    gaps = np.diff(np.concatenate([[t_ref[0]], t_est, [t_ref[-1]]])) * 1e-9
    cover = (min(t_est[-1], t_ref[-1]) - max(t_est[0], t_ref[0])) / (t_ref[-1] - t_ref[0])
    print(f"ATE (SE3 only) {np.sqrt(np.mean(e**2)):.4f} m, max {e.max():.3f} m, Sim3 scale error "
          f"{(s3 - 1) * 100:+.2f} %, coverage {cover * 100:.1f} %, largest gap {gaps.max():.3f} s")
    # the tracker's map scale against the truth camera (the rig's cam0 lever arm from the truth's own frame)
    assert res.router is not None
    lever = np.asarray(res.router.tree.lookup("base_link", "cam0"))[:3, 3]
    ok = [p for p in poses if p.status == "ok"]
    tv = np.array([p.t_ns for p in ok])
    zv = np.array([p.p_m for p in ok])
    fv = np.array([p.frame_id for p in ok])
    iv = np.clip(np.searchsorted(t_ref, tv), 0, len(t_ref) - 1)
    cv = p_ref[iv] + np.einsum("nij,j->ni", R_ref[iv], lever)
    states: dict[str, int] = {}
    for p in poses:
        states[p.status] = states.get(p.status, 0) + 1
    print("tracker states", states, "maps", sorted(set(fv.tolist())))
    t0 = t_ref[0]
    line = []
    for w in np.arange(0.0, (t_ref[-1] - t0) * 1e-9, 1.0):
        sel = (tv >= t0 + w * 1e9) & (tv < t0 + (w + 1) * 1e9)
        if sel.sum() < 8 or len(set(fv[sel].tolist())) != 1:
            continue
        if np.linalg.norm(cv[sel].max(0) - cv[sel].min(0)) < 0.2:
            continue
        line.append(f"{w:.0f}:{1 / umeyama(zv[sel], cv[sel], with_scale=True).s:.4f}")
    print("map units per metre by 1 s window:", " ".join(line))
    doc_run = json.loads((out / "run.json").read_text())
    for name, node in doc_run.get("nodes", {}).items():
        c = node.get("counters", {})
        print(name, {k: v for k, v in c.items() if any(s in k for s in ("prior", "lost", "reset", "keyframes",
                                                                         "accepted", "rejected", "state_"))})
    return {"ate": float(np.sqrt(np.mean(e**2))), "scale_err": float(s3 - 1)}


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]), sys.argv[3:])
