"""configs/helmet_vio.yaml's fusion node with and without init.visual_inertial, on ideal tracker poses (the
simulator's truth camera x 0.25 with 3 mm noise, the map starting 0.4 s after motion, as
test_helmet_fusion.py makes them; no rendering, not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/helmet_vi_experiment.py [seconds] [pattern] ['{"max_window_s": 5}']

Prints when the fused scale state comes within 1 % and 3 % of the map's scale for good, its error at a few
times after the start of motion, and the output's ATE (SE3 only) and Sim(3) scale error.
"""

from __future__ import annotations

import heapq
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import TransformTree
from fusionkit.core.node import NodeContext
from fusionkit.core.types import PoseEstimate
from fusionkit.eval.align import umeyama
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("test_helmet_fusion", HERE / "test_helmet_fusion.py")
assert _spec is not None and _spec.loader is not None
thf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(thf)
SECS = float(sys.argv[1]) if len(sys.argv) > 1 else 12.0
PAT = sys.argv[2] if len(sys.argv) > 2 else "square_cw"
S = 0.25  #: map units per metre of the ideal tracker


def main() -> None:
    rd = SyntheticReader(f"synthetic:room?pattern={PAT}&seconds={SECS}&camera.enabled=false&lidar.enabled=false",
                         SyntheticConfig())
    tree = TransformTree()
    for parent, child, T in rd.frames():
        tree.set_static(parent, child, T)
    truth = list(rd.iter_stream("truth"))
    w = {"tree": tree, "imu": list(rd.iter_stream("imu")), "truth": truth,
         "t": np.array([r.t_ns for r in truth]), "p": np.array([r.p_m for r in truth]),
         "R": Rotation.from_quat(np.array([r.quat_xyzw for r in truth])).as_matrix(),
         "T_b_c": np.asarray(tree.lookup("base_link", "cam0"))}
    poses = thf._tracker_poses(w, lambda t: S)
    params = yaml.safe_load((HERE.parents[2] / "configs" / "helmet_vio.yaml").read_text())["nodes"]["fusion"]["params"]
    params["init"]["visual_inertial"] = json.loads(sys.argv[3]) if len(sys.argv) > 3 else None
    out: list[PoseEstimate] = []
    ctx = NodeContext("fusion", lambda port, r: out.append(r) if port == "map" else None, w["tree"])
    node = FusionEkf("fusion", FusionConfig.model_validate(params), ctx)
    ts, ss = [], []
    imu = ((r.t_ns, 0, "imu", r) for r in w["imu"])
    vis = ((r.t_ns, 1, "pose_orb", r) for r in poses)
    for _, _, port, r in heapq.merge(imu, vis, key=lambda x: (x[0], x[1])):
        node.process(port, r)
        if port == "pose_orb" and node.engine is not None and node._vmaps:
            ts.append((r.t_ns - w["t"][0]) * 1e-9)
            ss.append(float(node.engine.flt.x["scale"][0]))
    node.close()
    t_s, sc = np.array(ts), np.array(ss)
    speed = np.linalg.norm(np.diff(w["p"], axis=0), axis=1) / np.diff(w["t"] * 1e-9)
    t_mot = (w["t"][np.argmax(speed > 0.1)] - w["t"][0]) * 1e-9
    for tol in (0.01, 0.03):
        bad = np.nonzero(np.abs(sc / S - 1) > tol)[0]
        tc = t_s[bad[-1] + 1] if len(bad) and bad[-1] + 1 < len(t_s) else (t_s[0] if not len(bad) else np.inf)
        print(f"scale within {tol * 100:.0f} % from {tc:.2f} s ({tc - t_mot:.2f} s after motion at {t_mot:.2f} s)")
    for tq in (t_mot + 1.5, t_mot + 2, t_mot + 3, t_mot + 5, t_s[-1]):
        k = min(int(np.searchsorted(t_s, tq)), len(t_s) - 1)
        print(f"  t {t_s[k]:.2f} s: scale error {100 * (sc[k] / S - 1):+.2f} %")
    t = np.array([r.t_ns for r in out])
    p = np.array([r.p_m for r in out])
    i = np.clip(np.searchsorted(w["t"], t), 0, len(w["t"]) - 1)
    e = np.linalg.norm(umeyama(p, w["p"][i], with_scale=False).apply(p) - w["p"][i], axis=1)
    s3 = umeyama(p, w["p"][i], with_scale=True).s
    print(f"ATE (SE3 only) {np.sqrt(np.mean(e**2)):.4f} m, Sim(3) scale error {100 * (s3 - 1):+.2f} %")
    print({k: v for k, v in ctx.counters.items() if "visual" in k or "anchor" in k or "reset" in k})


if __name__ == "__main__":
    main()
