"""Golden run: configs/sim_truth_scale.yaml on a simulated square walk, end to end through the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from evo.core import sync
from evo.core.metrics import APE, PoseRelation, StatisticsType
from evo.tools import file_interface

from fusionkit.cli import main

REPO = Path(__file__).resolve().parents[3]


def test_square_walk_metric_from_the_imu(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["run", str(REPO / "configs" / "sim_truth_scale.yaml"), "-q", "--output", str(out), "--input",
               "synthetic:room?pattern=square_cw&camera.enabled=false&lidar.enabled=false"])
    assert rc == 0
    ref = file_interface.read_tum_trajectory_file(str(out / "truth.tum"))
    est = file_interface.read_tum_trajectory_file(str(out / "trajectory.tum"))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.003)
    _, _, s = est.align(ref, correct_scale=True)  # only for the scale error, not for the ATE
    est2 = file_interface.read_tum_trajectory_file(str(out / "trajectory.tum"))
    ref2 = file_interface.read_tum_trajectory_file(str(out / "truth.tum"))
    ref2, est2 = sync.associate_trajectories(ref2, est2, max_diff=0.003)
    est2.align(ref2, correct_scale=False)
    ape = APE(PoseRelation.translation_part)
    ape.process_data((ref2, est2))
    ate = float(ape.get_statistic(StatisticsType.rmse))
    # measured 0.027 m and a Sim(3) scale of 1.008 (see the issue-8 note)
    assert ate < 0.035, ate
    assert abs(s - 1.0) < 0.015, s
    assert np.all(np.diff(est2.timestamps) < 0.06)  # no gap in the output after the start
