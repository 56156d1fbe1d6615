"""configs/helmet_vio.yaml with the real ORB tracker on a simulated walk, for the map figures of the issue-8
note (not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/maps_experiment.py rescale runs/maps/rs 12
    .venv/bin/python tests/plugins/fusion/maps_experiment.py roundtrip runs/maps/rt 5 1.5

``rescale``: the square walk of that many seconds through ``fusionkit run``, with ``map_rescale`` off and
on: ATE (SE3 only), Sim(3) scale error, largest output gap, rescales sent and applied.  ``roundtrip``: run 1
saves the tracker map and the map session; run 2 (its own world: ``init.yaw_rad`` 1 rad) loads both, the
tracker in localization mode; and run 2 again without the session.  Prints each run 2's distance to run 1's
output at the same times, without any alignment, second by second.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fusionkit.cli import main
from fusionkit.eval.align import umeyama

REPO = Path(__file__).resolve().parents[3]
RESCALE = {"settled_std_frac": 0.02, "deadband_frac": 0.05, "min_interval_s": 5.0, "min_poses": 20}


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4]


def _run(out: Path, name: str, inp: str, tracker: dict[str, Any], fusion: dict[str, Any]) -> dict[str, Any]:
    doc = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())
    doc["nodes"]["tracker"]["params"].update(tracker)
    for k, v in fusion.items():
        if isinstance(v, dict) and isinstance(doc["nodes"]["fusion"]["params"].get(k), dict):
            doc["nodes"]["fusion"]["params"][k].update(v)
        else:
            doc["nodes"]["fusion"]["params"][k] = v
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / f"{name}.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    t0 = time.process_time()
    rc = main(["run", str(cfg), "--input", inp, "--output", str(out / name), "-q"])
    nodes = json.loads((out / name / "run.json").read_text())["nodes"]
    return {"rc": rc, "cpu_s": time.process_time() - t0, "fusion": nodes["fusion"]["counters"],
            "tracker": nodes["tracker"]["counters"]}


def rescale(out: Path, seconds: str) -> None:
    inp = f"synthetic:room?pattern=square_cw&seconds={seconds}&lidar.enabled=false"
    for name, rc in (("off", None), ("rescale", RESCALE)):
        r = _run(out, name, inp, {}, {"map_rescale": rc})
        te, pe = _tum(out / name / "trajectory.tum")
        tr, pr = _tum(out / name / "truth.tum")
        i = np.clip(np.searchsorted(tr, te), 0, len(tr) - 1)
        e = np.linalg.norm(umeyama(pe, pr[i], with_scale=False).apply(pe) - pr[i], axis=1)
        s = umeyama(pe, pr[i], with_scale=True).s
        gap = float(np.diff(np.concatenate([[tr[0]], te, [tr[-1]]])).max()) * 1e-9
        print(f"{name:8s} ATE {np.sqrt(np.mean(e**2)):.4f} m  Sim3 scale {100 * (s - 1):+.2f} %  gap {gap:.3f} s  "
              f"CPU {r['cpu_s']:.1f} s  rescales sent {r['fusion'].get('map_rescales_sent', 0)} applied "
              f"{r['tracker'].get('control_map_rescales', 0)}  poses fused {r['fusion'].get('pose_orb_accepted', 0)}")


def roundtrip(out: Path, seconds: str, still_s: str) -> None:
    inp = f"synthetic:room?pattern=square_cw&seconds={seconds}&still_s={still_s}&lidar.enabled=false"
    r1 = _run(out, "run1", inp, {"map_save": str(out / "run1" / "orb_map.npz")}, {})
    t1, p1 = _tum(out / "run1" / "trajectory.tum")
    tr, pr = _tum(out / "run1" / "truth.tum")
    i = np.clip(np.searchsorted(tr, t1), 0, len(tr) - 1)
    e1 = np.linalg.norm(umeyama(p1, pr[i], with_scale=False).apply(p1) - pr[i], axis=1)
    print(f"run1: ATE {np.sqrt(np.mean(e1**2)):.4f} m, CPU {r1['cpu_s']:.1f} s")
    loc = {"map_load": str(out / "run1" / "orb_map.npz"), "mode": "localization"}
    for name, sess in (("run2", {"map_session_in": str(out / "run1" / "map_session.json")}),
                       ("run2_no_session", {})):
        r = _run(out, name, inp, loc, {**sess, "init": {"yaw_rad": 1.0}})
        t2, p2 = _tum(out / name / "trajectory.tum")
        common, a, b = np.intersect1d(t1, t2, return_indices=True)
        d = np.linalg.norm(p1[a] - p2[b], axis=1)
        ts = (common - common[0]) * 1e-9
        by_s = [round(float(np.median(d[(ts >= k) & (ts < k + 1)])), 3) for k in range(int(ts[-1]) + 1)]
        gap = float(np.diff(t2).max()) * 1e-9
        print(f"{name}: |run2 - run1| median by second {by_s} m, last second "
              f"{float(np.median(d[ts > ts[-1] - 1])):.3f} m, gap {gap:.3f} s, CPU {r['cpu_s']:.1f} s, "
              f"relocalizations {r['tracker'].get('relocalizations', 0)}, from session "
              f"{r['fusion'].get('visual_maps_from_session', 0)}")


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "rescale":
        rescale(Path(sys.argv[2]), sys.argv[3])
    elif len(sys.argv) >= 5 and sys.argv[1] == "roundtrip":
        roundtrip(Path(sys.argv[2]), sys.argv[3], sys.argv[4])
    else:
        sys.exit(__doc__)
