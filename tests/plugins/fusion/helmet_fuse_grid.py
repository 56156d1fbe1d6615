"""The fusion's turn protections swept offline on recorded tracker poses (not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/helmet_fuse_grid.py FOLDER PKL

FOLDER is a simulated walk (``fusionkit simulate ... -o FOLDER``), PKL the tracker's poses of a closed-loop
run on it (``helmet_loop_experiment.py FOLDER OUT`` keeps them in OUT/tracker_poses.pkl).  Each row fuses
them with configs/helmet_vio.yaml plus one combination of ``turn_skip_rad_s``, ``scale_turn_std``,
``reanchor_rotation_rad`` and ``reanchor_after_rejections`` of the pose_orb source, and prints the ATE
(SE3 only), |Sim(3) scale - 1| and the largest output gap (``helmet_experiment.fuse``).  The tracker does
not see the changed fusion (open loop): confirm a choice closed loop.
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from helmet_experiment import fuse

P = "fusion:sources.pose_orb."
GRID = {"turn_skip_rad_s": ["1.0", "2.0", "3.0", "4.0", "5.0", "6.0", "8.0", "null"],
        "scale_turn_std": ["null", "0.01", "0.05"],
        "reanchor_rotation_rad": ["null", "0.5"],
        "reanchor_after_rejections": ["null", "5"]}


def main(folder: str, pkl: str) -> None:
    for combo in itertools.product(*GRID.values()):
        sets = [f"{P}{k}={v}" for k, v in zip(GRID, combo, strict=True)]
        r = fuse(folder, pkl, sets, quiet=True)
        name = " ".join(f"{k}={v}" for k, v in zip(GRID, combo, strict=True))
        print(f"{name}: ATE {r['ate_se3_m']:.4f} m, Sim3 scale error {r['sim3_scale_err'] * 100:.2f} %, "
              f"largest gap {r['largest_gap_s']:.3f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
