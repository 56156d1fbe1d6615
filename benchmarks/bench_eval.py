"""Trajectory evaluation time: fusionkit's against evo's on evo's TUM fr2_desk files, side by side.

Each case reads both files, associates them (max 0.01 s), aligns (SE(3) Umeyama), and computes the
translation ATE and the 1-frame RPE (translation), as ``evo_ape tum REF EST -a`` / ``evo_rpe`` do.
Cases: the 20,957-pose ground truth against the 2,893-pose ORB-SLAM estimate, and against itself
(20,957 matched poses).  Library calls run in this process (best of N); the command lines run as
subprocesses (best of 3), ``fusionkit eval --no-plots`` (ATE and RPE in one process) against
``evo_ape`` + ``evo_rpe``, and against ``evo_ape`` alone (ATE only).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from fusionkit.testing.pytest_plugin import shared_data_root


def best_of(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def ours(ref: Path, est: Path) -> float:
    from fusionkit.eval import DeltaSpec, EvalOptions, evaluate
    from fusionkit.io.trajectory import read_trajectory

    res = evaluate(read_trajectory(est, "tum"), read_trajectory(ref, "tum"),
                   EvalOptions(align="se3", max_diff_s=0.01, deltas=(DeltaSpec(1, "f"),)))
    return res.ate.rmse


def evos(ref: Path, est: Path) -> float:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    r = file_interface.read_tum_trajectory_file(str(ref))
    e = file_interface.read_tum_trajectory_file(str(est))
    r, e = sync.associate_trajectories(r, e, max_diff=0.01)
    e.align(r)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames)
    rpe.process_data((r, e))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def run_all(cmds: list[list[str]], env: dict[str, str], cwd: str) -> None:
    for cmd in cmds:
        subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=cwd)


def main() -> None:
    d = shared_data_root() / "evo_test_data"
    gt = d / "fr2_desk_groundtruth.txt"
    if not gt.is_file():
        print(f"bench_eval: skipped, {gt} not found")
        return
    bindir = Path(sys.executable).parent
    print("fusionkit eval vs evo (lower is faster; ratio = ours / evo)")
    for name, est in (("fr2_desk GT vs ORB (2,893 est poses)", d / "fr2_desk_ORB.txt"),
                      ("fr2_desk GT vs GT (20,957 matched)", gt)):
        a, b = ours(gt, est), evos(gt, est)
        assert abs(a - b) < 1e-6, (a, b)
        t_ours = best_of(lambda est=est: ours(gt, est), 5)  # type: ignore[misc]
        t_evo = best_of(lambda est=est: evos(gt, est), 5)  # type: ignore[misc]
        print(f"  library  {name}: ours {t_ours * 1e3:7.1f} ms, evo {t_evo * 1e3:7.1f} ms, "
              f"ratio {t_ours / t_evo:.2f}  (ATE RMSE {a:.6f} m both)")
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "MPLBACKEND": "Agg"}
            fk = [str(bindir / "fusionkit"), "eval", "--est", str(est), "--ref", str(gt), "--align", "se3",
                  "--rpe", "1f", "--no-plots", "--json"]
            ev = [[str(bindir / "evo_ape"), "tum", str(gt), str(est), "-a", "--no_warnings"],
                  [str(bindir / "evo_rpe"), "tum", str(gt), str(est), "-a", "--delta", "1", "--delta_unit", "f",
                   "--no_warnings"]]

            c_ours = best_of(lambda: run_all([fk], env, tmp), 3)  # noqa: B023 (called right here)
            c_evo = best_of(lambda: run_all(ev, env, tmp), 3)  # noqa: B023
            c_ape = best_of(lambda: run_all(ev[:1], env, tmp), 3)  # noqa: B023
        print(f"  command  {name}: ours {c_ours:6.3f} s, evo_ape+evo_rpe {c_evo:6.3f} s, "
              f"ratio {c_ours / c_evo:.2f}; evo_ape alone {c_ape:6.3f} s, ratio {c_ours / c_ape:.2f}")


if __name__ == "__main__":
    main()
