"""Maps saved with a run and loaded in a later run in the same place, through ``fusionkit run`` on
configs/helmet_vio.yaml and a short simulated walk (frames ray cast on the fly).

Run 1 builds the tracker's map (saved with the run, ``map_save``) and writes the fusion's map session
(``map_session.json``: the map's tie to the world and its scale).  Run 2 walks the same place with a
world of its own (``init.yaw_rad`` 1 rad: its start heading is not run 1's), loads the tracker map in
``localization`` mode and the session: once the tracker relocalizes in the stored map, the output moves
into run 1's world at run 1's scale."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fusionkit.cli import main

REPO = Path(__file__).resolve().parents[3]
# 1 s standing, then 3 s of the square walk
INPUT = "synthetic:room?pattern=square_cw&seconds=4&still_s=1.0&lidar.enabled=false"


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4]


def _config(tmp: Path, name: str, tracker: dict[str, Any], fusion: dict[str, Any]) -> Path:
    doc = yaml.safe_load((REPO / "configs" / "helmet_vio.yaml").read_text())
    doc["nodes"]["tracker"]["params"].update(tracker)
    for k, v in fusion.items():
        if isinstance(v, dict):
            doc["nodes"]["fusion"]["params"][k].update(v)
        else:
            doc["nodes"]["fusion"]["params"][k] = v
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_map_saved_then_loaded_to_localize_in_a_later_run(tmp_path: Path) -> None:
    run1, run2 = tmp_path / "run1", tmp_path / "run2"
    c1 = _config(tmp_path, "c1", {"map_save": str(run1 / "orb_map.npz")}, {})
    assert main(["run", str(c1), "--input", INPUT, "--output", str(run1), "-q"]) == 0
    assert (run1 / "orb_map.npz").is_file() and (run1 / "map_session.json").is_file()
    c2 = _config(tmp_path, "c2", {"map_load": str(run1 / "orb_map.npz"), "mode": "localization"},
                 {"map_session_in": str(run1 / "map_session.json"), "init": {"yaw_rad": 1.0}})
    assert main(["run", str(c2), "--input", INPUT, "--output", str(run2), "-q"]) == 0
    counters = json.loads((run2 / "run.json").read_text())["nodes"]
    assert counters["tracker"]["counters"].get("relocalizations", 0) >= 1
    assert counters["fusion"]["counters"]["visual_maps_from_session"] == 1
    assert counters["fusion"]["counters"].get("pose_orb_accepted", 0) > 30
    # run 2 in run 1's world, without any alignment: the same walk, the same place
    t1, p1 = _tum(run1 / "trajectory.tum")
    t2, p2 = _tum(run2 / "trajectory.tum")
    common, a, b = np.intersect1d(t1, t2, return_indices=True)
    d = np.linalg.norm(p1[a] - p2[b], axis=1)
    last = common > common[-1] - 1_000_000_000
    # measured 0.19 m over the last second (run 1's own ATE 0.057 m); 1.51 m without the session
    # (tests/plugins/fusion/maps_experiment.py roundtrip runs/maps/rt4 4 1.0)
    assert float(np.median(d[last])) < 0.5, float(np.median(d[last]))
    gaps = np.diff(t2) * 1e-9
    assert gaps.max() <= 0.1, gaps.max()
