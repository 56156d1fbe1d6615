"""How soon the scale is metric on the simulated rig (configs/sim_truth_scale.yaml's nodes, run in-process).

    .venv/bin/python tests/plugins/fusion/sim_experiment.py square_cw

Prints when the truth starts moving, from when on the scale stays within 1 % of 0.37, and the final scale.
"""

from __future__ import annotations

import heapq
import sys
from pathlib import Path

import numpy as np
import yaml

from fusionkit.core.frames import TransformTree
from fusionkit.core.node import NodeContext
from fusionkit.plugins.fusion.config import FusionConfig, TruthScaledPoseConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.plugins.fusion.truth_source import TruthScaledPose
from fusionkit.plugins.synthetic.config import SyntheticConfig
from fusionkit.plugins.synthetic.reader import SyntheticReader

CONFIG = Path(__file__).resolve().parents[3] / "configs" / "sim_truth_scale.yaml"


def run(pattern: str) -> tuple[float, float, float]:
    """(motion start, time from which the scale stays within 1 %, final scale), seconds and units/m."""
    doc = yaml.safe_load(CONFIG.read_text())
    rd = SyntheticReader(f"synthetic:room?pattern={pattern}&camera.enabled=false&lidar.enabled=false",
                         SyntheticConfig())
    tree = TransformTree()
    for parent, child, T in rd.frames():
        tree.set_static(parent, child, T)
    node = FusionEkf("fusion", FusionConfig.model_validate(doc["nodes"]["fusion"]["params"]),
                     NodeContext("fusion", lambda p, r: None, tree))
    trk = TruthScaledPose("t", TruthScaledPoseConfig.model_validate(doc["nodes"]["tracker"]["params"]),
                          NodeContext("t", lambda p, r: node.process("pose_vis", r)))
    truth = list(rd.iter_stream("truth"))
    P = np.array([r.p_m for r in truth])
    T_s = np.array([r.t_ns for r in truth]) * 1e-9
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(T_s)
    t_motion = float(T_s[int(np.argmax(speed > 0.1))])
    imu = ((r.t_ns, 0, "imu", r) for r in rd.iter_stream("imu"))
    mocap = ((r.t_ns, 1, "mocap", r) for r in rd.iter_stream("mocap"))
    ts, ss = [], []
    for t, _, kind, r in heapq.merge(imu, mocap, key=lambda x: (x[0], x[1])):
        if kind == "imu":
            node.process("imu", r)
            continue
        trk.process("truth", r)
        if node.engine is not None:
            ts.append(t * 1e-9)
            ss.append(float(node.engine.flt.x["scale"][0]))
    t_arr, s_arr = np.array(ts), np.array(ss)
    bad = np.nonzero(np.abs(s_arr / 0.37 - 1) > 0.01)[0]
    if not len(bad):
        t_conv = float(t_arr[0])
    else:
        t_conv = float(t_arr[bad[-1] + 1]) if bad[-1] + 1 < len(t_arr) else float("inf")
    return t_motion, t_conv, float(s_arr[-1])


if __name__ == "__main__":
    for pattern in sys.argv[1:] or ["square_cw"]:
        t_motion, t_conv, s = run(pattern)
        print(f"{pattern}: motion starts {t_motion:.2f} s; scale within 1% from {t_conv:.2f} s on "
              f"({t_conv - t_motion:.2f} s after); final {s:.5f}")
