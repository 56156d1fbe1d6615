"""Filter throughput: predict + update cycles per second on one core, side by side in one run.

    .venv/bin/python benchmarks/bench_fusion.py

The full navigation state of ``fusion_ekf`` (p, v, R, ba, bg, scale, one visual-map pose: 22
tangent dimensions), driven by IMU samples of a simulated helmet walk:

* baseline: filterpy's ``KalmanFilter`` on a linear model of the same size (22 states, a 3-d
  position measurement), ``predict()`` + ``update()``;
* ours: ``ErrorStateEKF`` with the IMU process model (analytic F, Joseph update) and a position
  update every cycle; and with the scaled visual-pose update (6-d, analytic H);
* ours: ``ErrorStateUKF`` (filterpy sigma points, 45 of them) with the position update;
* ours, node: ``FusionEkf.process`` per record (IMU at 200 Hz, a visual pose every 10 samples), as
  records per second.

Each figure is the best of 5 repetitions in process CPU time (``time.process_time``: on a shared
machine wall time also counts the other processes); ratios are against the baseline.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import contextlib
import time
from collections.abc import Callable

import numpy as np
from filterpy.kalman import KalmanFilter

from fusionkit.core.filters import ErrorStateEKF, ErrorStateUKF
from fusionkit.core.filters.inertial import ImuInput, ImuNoise, ImuProcessModel
from fusionkit.core.filters.measurements import PositionMeasurement, VisualPoseMeasurement
from fusionkit.core.node import NodeContext
from fusionkit.core.state import State, imu_state_layout
from fusionkit.core.types import ImuSample, PoseEstimate
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.sim.motion import helmet_walk

with contextlib.suppress(AttributeError, OSError):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

N = 2000
DT = 0.005


def best_of(fn: Callable[[], object], n: int = 5) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    mo = helmet_walk(N * DT + 1.0, still_s=0.5)
    t = np.arange(N) * DT + 0.5
    gyro, acc, pos = mo.gyro(t), mo.specific_force(t), mo.position(t)
    rot = mo.rotation(t)
    inputs = [ImuInput(gyro[i], acc[i]) for i in range(N)]
    lay = imu_state_layout(1)
    n = lay.size
    P0 = np.eye(n) * 1e-2
    model = ImuProcessModel(lay, ImuNoise())

    def baseline() -> None:
        kf = KalmanFilter(dim_x=n, dim_z=3)
        kf.F = np.eye(n) + np.eye(n, k=3) * DT
        kf.Q = np.eye(n) * 1e-6
        kf.H = np.eye(3, n)
        kf.R = np.eye(3) * 1e-4
        kf.P = P0.copy()
        for i in range(N):
            kf.predict()
            kf.update(pos[i])

    def x0() -> State:
        return State(lay, {"R": rot[0].as_matrix(), "p": pos[0], "scale": [1.0]})

    def ekf_position() -> None:
        flt = ErrorStateEKF(x0(), P0)
        m = PositionMeasurement(lay)
        Rm = np.eye(3) * 1e-4
        for i in range(N):
            flt.predict(model, inputs[i], DT)
            flt.update(m, pos[i], Rm)

    def ekf_visual() -> None:
        flt = ErrorStateEKF(x0(), P0)
        m = VisualPoseMeasurement(lay)
        Rm = np.eye(6) * 1e-4
        R_all = rot.as_matrix()
        for i in range(N):
            flt.predict(model, inputs[i], DT)
            flt.update(m, (pos[i], R_all[i]), Rm)

    def ukf_position() -> None:
        flt = ErrorStateUKF(x0(), P0)
        m = PositionMeasurement(lay)
        Rm = np.eye(3) * 1e-4
        for i in range(N // 10):
            flt.predict(model, inputs[i], DT)
            flt.update(m, pos[i], Rm)

    q = rot.as_quat()
    recs = []
    for i in range(N):
        tn = round(t[i] * 1e9)
        if i % 10 == 0:
            recs.append(("pose_vis", PoseEstimate(tn, 0.37 * pos[i], q[i], "vm", "imu")))
        recs.append(("imu", ImuSample(tn, gyro[i], acc[i])))

    def node() -> None:
        cfg = FusionConfig.model_validate({"max_visual_maps": 1, "init": {"static_samples": 20}, "sources": {
            "pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z", "roll", "pitch", "yaw"]}}})
        nd = FusionEkf("f", cfg, NodeContext("f", lambda p, r: None))
        for port, rec in recs:
            nd.process(port, rec)

    tb = best_of(baseline)
    rows = [
        ("filterpy KalmanFilter, linear, 22 states (baseline)", N / tb, 1.0),
    ]
    for name, fn, count in [
        ("ErrorStateEKF, IMU predict + position update", ekf_position, N),
        ("ErrorStateEKF, IMU predict + visual pose update (scale, map)", ekf_visual, N),
        ("ErrorStateUKF, IMU predict + position update", ukf_position, N // 10),
    ]:
        dt = best_of(fn)
        rows.append((name, count / dt, (count / dt) / (N / tb)))
    dt = best_of(node)
    rows.append(("FusionEkf node, records (IMU 200 Hz + poses 20 Hz)", len(recs) / dt, (len(recs) / dt) / (N / tb)))
    print(f"{'':64s} {'cycles/s':>10s} {'vs baseline':>12s}")
    for name, rate, ratio in rows:
        print(f"{name:64s} {rate:10.0f} {ratio:11.2f}x")


if __name__ == "__main__":
    main()
