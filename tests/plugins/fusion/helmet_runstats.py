"""Figures of a helmet_vio run directory beyond `fusionkit eval` (not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/helmet_runstats.py runs/vio/hv_square_cw

The output's Sim(3) scale error in 3 s windows from the start of motion (is the scale metric 3 s after
the wearer starts walking?), the largest output gap, and the tracker's and the fusion's counters.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from fusionkit.eval.align import umeyama


def _tum(path: Path) -> tuple[np.ndarray, np.ndarray]:
    a = np.loadtxt(path, comments="#")
    return np.round(a[:, 0] * 1e9).astype(np.int64), a[:, 1:4]


def main(run: Path, window_s: float = 3.0) -> None:
    t_est, p_est = _tum(run / "trajectory.tum")
    t_ref, p_ref = _tum(run / "truth.tum")
    i = np.clip(np.searchsorted(t_ref, t_est), 0, len(t_ref) - 1)
    e = np.linalg.norm(umeyama(p_est, p_ref[i], with_scale=False).apply(p_est) - p_ref[i], axis=1)
    print(f"ATE (SE3 only) {np.sqrt(np.mean(e**2)):.4f} m, Sim3 scale error "
          f"{(umeyama(p_est, p_ref[i], with_scale=True).s - 1) * 100:+.2f} %")
    gaps = np.diff(np.concatenate([[t_ref[0]], t_est, [t_ref[-1]]])) * 1e-9
    k = max(int(np.argmax(gaps)) - 1, 0)
    print(f"largest output gap {gaps.max():.3f} s (after {(t_est[k] - t_ref[0]) * 1e-9:.2f} s)")
    speed = np.linalg.norm(np.diff(p_ref, axis=0), axis=1) / np.diff(t_ref * 1e-9)
    t_motion = t_ref[int(np.argmax(speed > 0.1))]
    print(f"motion starts at {(t_motion - t_ref[0]) * 1e-9:.2f} s")
    w0 = t_motion
    while w0 + window_s * 1e9 <= t_est[-1]:
        sel = (t_est >= w0) & (t_est < w0 + window_s * 1e9)
        S = umeyama(p_est[sel], p_ref[i[sel]], with_scale=True)
        print(f"  {(w0 - t_motion) * 1e-9:4.1f}-{(w0 - t_motion) * 1e-9 + window_s:4.1f} s after motion starts: "
              f"Sim3 scale error {(S.s - 1) * 100:+.2f} %")
        w0 += int(window_s * 1e9)
    doc = json.loads((run / "run.json").read_text())
    for name, node in doc.get("nodes", {}).items():
        print(name, json.dumps(node.get("counters", {})))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
