"""Throughput of the inertial sources, samples per second on one core, side by side in one run.

    .venv/bin/python benchmarks/bench_inertial.py

Dead reckoning (the EuRoC V1_01 IMU log, 29120 samples at 200 Hz, or a simulated walk when
../shared/data is absent):

* baseline: a bare per-sample numpy strapdown loop (Rodrigues, gravity, trapezoid; no ZUPT, no
  tilt filter, no covariance), the shape of the plugin before this rewrite;
* ours, model: ``DeadReckoner.integrate`` on arrays (batches of 50 and 1000 samples);
* ours, node: ``ImuDeadReckoning.process`` per ``ImuSample`` record (records built beforehand),
  with everything on, and with ZUPT/re-biasing off.

Pedometer (the Oxford user1 hand walk, 19405 samples, or a synthetic walk):

* baseline: ``scipy.signal.find_peaks`` with a distance limit on the whole magnitude signal (offline,
  one call: a library lower bound for the work);
* ours, detector on arrays (blocks of 64 and 4096), and the node per record.

Each figure is the best of 3 repetitions; ratios are against the baseline of the same table.

``--accuracy PLOT.png`` prints the accuracy figures of issue 6 instead (simulated drift standing
and walking, EuRoC tilt and yaw drift, Oxford step-count errors) and saves a drift-over-time plot.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy import signal

from fusionkit.core.frames import exp_so3
from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample
from fusionkit.plugins.imu_deadreckoning.config import DeadReckoningConfig
from fusionkit.plugins.imu_deadreckoning.model import DeadReckoner
from fusionkit.plugins.imu_deadreckoning.node import ImuDeadReckoning, params_from_config
from fusionkit.plugins.pedometer.config import PedometerConfig
from fusionkit.plugins.pedometer.detector import StepDetector
from fusionkit.plugins.pedometer.node import Pedometer, detector_params
from fusionkit.testing.pytest_plugin import shared_data_root

with contextlib.suppress(AttributeError, OSError):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def best_of(fn: Callable[[], object], n: int = 3) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def imu_data() -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    f = shared_data_root() / "euroc_v101_micro" / "mav0" / "imu0" / "data.csv"
    if f.exists():
        d = np.loadtxt(f, delimiter=",", comments="#")
        return "EuRoC V1_01 imu0", d[:, 0].astype(np.int64), d[:, 1:4].copy(), d[:, 4:7].copy()
    from fusionkit.sim.motion import helmet_walk

    m = helmet_walk(145.0, still_s=3.0)
    t = np.arange(29120) / 200.0
    return "simulated walk", (t * 1e9).astype(np.int64), m.gyro(t), m.specific_force(t)


def baseline_strapdown(t_ns: np.ndarray, w: np.ndarray, f: np.ndarray) -> np.ndarray:
    R = np.eye(3)
    v = np.zeros(3)
    p = np.zeros(3)
    g = np.array([0.0, 0.0, -9.81])
    bg, ba = w[:100].mean(axis=0), np.zeros(3)
    a_prev = R @ (f[0] - ba) + g
    for k in range(1, len(t_ns)):
        dt = (t_ns[k] - t_ns[k - 1]) * 1e-9
        R = R @ exp_so3((w[k] - bg) * dt)
        a = R @ (f[k] - ba) + g
        v_new = v + 0.5 * (a + a_prev) * dt
        p = p + 0.5 * (v + v_new) * dt
        v, a_prev = v_new, a
    return p


def model_run(t_ns: np.ndarray, w: np.ndarray, f: np.ndarray, batch: int) -> None:
    dr = DeadReckoner(params_from_config(DeadReckoningConfig()))
    dr.initialize(int(t_ns[99]), w[:100].mean(axis=0), f[:100].mean(axis=0))
    for s in range(100, len(t_ns), batch):
        dr.integrate(t_ns[s:s + batch], w[s:s + batch], f[s:s + batch])
    dr.integrate(t_ns[:0], w[:0], f[:0], final=True)


def node_run(records: list[ImuSample], **params: object) -> None:
    ctx = NodeContext("dr", lambda port, rec: None)
    node = ImuDeadReckoning("dr", DeadReckoningConfig(**params), ctx)  # type: ignore[arg-type]
    proc = node.process
    for r in records:
        proc("imu", r)
    node.close()


def steps_data() -> tuple[str, np.ndarray, np.ndarray]:
    root = shared_data_root() / "oxford_step_counter" / "validation"
    files = sorted(root.glob("user1_hand_*.csv")) if root.exists() else []
    if files:
        d = np.loadtxt(files[0], delimiter=",")[1:]
        return "Oxford user1 hand", d[:, 0].astype(np.int64), d[:, 1:4].copy()
    t = np.arange(19405) * 0.01
    a = np.stack([np.zeros_like(t), np.zeros_like(t), 9.81 + 3 * np.sin(2 * np.pi * 1.8 * t)], axis=1)
    return "synthetic walk", (t * 1e9).astype(np.int64), a


def detector_run(t_ns: np.ndarray, a: np.ndarray, block: int) -> int:
    det = StepDetector(detector_params(PedometerConfig()))
    n = 0
    for s in range(0, len(t_ns), block):
        n += len(det.process(t_ns[s:s + block], a[s:s + block]))
    return n + len(det.finish())


def baseline_find_peaks(t_ns: np.ndarray, a: np.ndarray) -> int:
    m = np.linalg.norm(a, axis=1)
    y = signal.sosfilt(signal.butter(2, [0.01, 0.06], btype="band", output="sos"), m)
    peaks, _ = signal.find_peaks(y, height=0.3, distance=30)
    return len(peaks)


def pedometer_node_run(records: list[ImuSample]) -> None:
    ctx = NodeContext("ped", lambda port, rec: None)
    node = Pedometer("ped", PedometerConfig(), ctx)
    proc = node.process
    for r in records:
        proc("imu", r)
    node.close()


def table(title: str, n: int, rows: list[tuple[str, float]]) -> None:
    print(f"\n{title}: {n} samples, one core, best of 3")
    base = rows[0][1]
    print(f"  {'':52s} {'samples/s':>12s} {'x baseline':>11s}")
    for name, sec in rows:
        print(f"  {name:52s} {n / sec:12,.0f} {base / sec:11.2f}")


def main() -> None:
    name, t_ns, w, f = imu_data()
    records = [ImuSample(int(t_ns[k]), w[k], f[k]) for k in range(len(t_ns))]
    rows = [
        ("baseline: bare per-sample numpy strapdown loop", best_of(lambda: baseline_strapdown(t_ns, w, f))),
        ("ours, model arrays, batches of 50", best_of(lambda: model_run(t_ns, w, f, 50))),
        ("ours, model arrays, batches of 1000", best_of(lambda: model_run(t_ns, w, f, 1000))),
        ("ours, node per record (defaults: batch 50, ZUPT on)", best_of(lambda: node_run(records))),
        ("ours, node per record, batch 200", best_of(lambda: node_run(records, batch_samples=200))),
        ("ours, node per record, ZUPT and re-biasing off", best_of(
            lambda: node_run(records, zupt=False, rebias_while_still=False))),
    ]
    table(f"imu_deadreckoning on {name}", len(t_ns), rows)

    name, t_ns, a = steps_data()
    precs = [ImuSample(int(t_ns[k]), np.full(3, np.nan), a[k]) for k in range(len(t_ns))]
    rows = [
        ("baseline: scipy find_peaks on the whole signal", best_of(lambda: baseline_find_peaks(t_ns, a))),
        ("ours, detector arrays, blocks of 64", best_of(lambda: detector_run(t_ns, a, 64))),
        ("ours, detector arrays, blocks of 4096", best_of(lambda: detector_run(t_ns, a, 4096))),
        ("ours, node per record (default batch 64)", best_of(lambda: pedometer_node_run(precs))),
    ]
    table(f"pedometer on {name}", len(t_ns), rows)
    print(f"\nsteps: ours {detector_run(t_ns, a, 64)}, find_peaks baseline {baseline_find_peaks(t_ns, a)}")


def accuracy(plot_path: str) -> None:
    """The figures the tests assert on, printed with their values, and the drift plot."""
    import sys

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "plugins" / "imu_deadreckoning"))
    import test_deadreckoning as dr_tests

    m, t_ns, g, f = dr_tests.sim_imu(32.0, still_s=40.0)
    for label, kw in (("ZUPT on", {}), ("ZUPT off", {"zupt": False, "rebias_while_still": False})):
        _, err = dr_tests.drift(m, dr_tests.run_node(t_ns, g, f, **kw)[0])
        print(f"sim standing 2 s + 30 s, {label}: max drift {err.max():.4f} m, final {err[-1]:.4f} m")
    m, t_ns, g, f = dr_tests.sim_imu(27.0, still_s=2.0)
    fig, ax = plt.subplots(figsize=(7, 4))
    variants = (("defaults (tilt tau 60 s, ZUPT on)", {}),
                ("gyro-only attitude in motion", {"tilt_time_constant_s": 1e9}),
                ("tilt tau 10 s (the EuRoC setting)", {"tilt_time_constant_s": 10.0}))
    for label, kw in variants:
        ts, err = dr_tests.drift(m, dr_tests.run_node(t_ns, g, f, **kw)[0])
        print(f"sim walk 25 s after 2 s still, {label}: drift at 25 s walking {err[-1]:.2f} m "
              f"(at 12.5 s: {err[np.searchsorted(ts, 14.5)]:.2f} m)")
        ax.plot(ts - 2.0, err, label=label)
    ax.plot([25], [5.8], "kx", ms=8, label="2016 study: 5.8 m after 25 s back-and-forth")
    ax.plot([25], [0.6], "k+", ms=10, label="2016 study: 0.6 m after 25 s rotating in place")
    ax.set_xlabel("time since the walk started, s")
    ax.set_ylabel("position error, m")
    ax.set_title("Dead reckoning, simulated helmet walk (ADIS16448-class noise, biases)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(plot_path, dpi=120)
    print(f"plot: {plot_path}")

    root = shared_data_root()
    eu = root / "euroc_v101_micro"
    if eu.exists():
        from scipy.spatial.transform import Rotation

        imu = np.loadtxt(eu / "mav0/imu0/data.csv", delimiter=",", comments="#")
        gt = np.loadtxt(eu / "groundtruth_openvins/V1_01_easy.csv", delimiter=",", comments="#")
        for label, kw in (("configs/imu_only.yaml settings", {"init_static_samples": 800,
                                                               "still_accel_std_m_s2": 0.4,
                                                               "tilt_time_constant_s": 10.0}),
                          ("plugin defaults", {})):
            poses = [p for p in dr_tests.run_node(imu[:, 0].astype(np.int64), imu[:, 1:4], imu[:, 4:7], **kw)[0]
                     if p.status == "ok"]
            t = np.array([p.t_ns for p in poses])
            j = np.clip(np.searchsorted(gt[:, 0], t), 1, len(gt) - 1)
            j = np.where(np.abs(gt[j - 1, 0] - t) < np.abs(gt[j, 0] - t), j - 1, j)
            sel = np.abs(gt[j, 0] - t) < 5e6
            Rt = Rotation.from_quat(gt[j[sel]][:, [5, 6, 7, 4]])
            Re = Rotation.from_quat(np.array([p.quat_xyzw for p in poses])[sel])
            ut, ue = Rt.inv().apply([0, 0, 1]), Re.inv().apply([0, 0, 1])
            tilt = np.degrees(np.arccos(np.clip((ut * ue).sum(axis=1), -1, 1)))
            M = Re * Rt.inv()
            yaw = np.degrees((M[0].inv() * M).as_rotvec()[:, 2])
            print(f"EuRoC V1_01, {label}: tilt (roll+pitch) RMS {np.sqrt(np.mean(tilt**2)):.2f} deg, "
                  f"max {tilt.max():.2f} deg over {len(tilt)} truth states; yaw drift at the end "
                  f"{yaw[-1]:+.2f} deg, RMS {np.sqrt(np.mean(yaw**2)):.2f} deg")
    ox = root / "oxford_step_counter" / "validation"
    if ox.exists():
        errs = []
        for fpath in sorted(ox.glob("user1_*.csv")):
            d = np.loadtxt(fpath, delimiter=",")
            d = d[1:] if d[0, 0] == 0 else d
            n = detector_run(d[:, 0].astype(np.int64), d[:, 1:4], 64)
            truth, app = int(d[-1, 5]), int(d[-1, 4])
            errs.append(100.0 * (n - truth) / truth)
            print(f"Oxford {fpath.name.split('_')[1]:12s}: ours {n}, truth {truth} ({errs[-1]:+.2f} %), "
                  f"the app's algorithm {app} ({100.0 * (app - truth) / truth:+.2f} %)")
        a = np.abs(errs)
        print(f"Oxford: mean |error| {a.mean():.2f} %, worst {a.max():.2f} %")


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--accuracy":
        accuracy(sys.argv[2])
    else:
        main()
