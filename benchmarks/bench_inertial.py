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

    # the study's motion patterns from the simulator (issue 5), worn while walking, with its default
    # IMU errors (ADIS16448-like noise and random walks, 5 mrad/s and 0.05 m/s^2 turn-on biases,
    # 0.2 % scale errors, 8.5 rad/s gyro clipping)
    study = {"static": 0.0, "rotation": 0.6, "linear": 5.8}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for pattern, seconds in (("static", 32.0), ("rotation", 27.0), ("linear", 27.0)):
        for label, imu_kw in (("simulator defaults", {}), ("no accel turn-on bias", {"accel_turn_on_bias": 0.0})):
            finals, free = [], []
            for seed in range(3):
                m, t_ns, g, f = dr_tests.study_pattern(pattern, seconds, seed=seed, **imu_kw)
                ts, err = dr_tests.drift(m, dr_tests.run_node(t_ns, g, f)[0])
                finals.append(err[-1] if pattern != "static" else err.max())
                ts0, err0 = dr_tests.drift(m, dr_tests.run_node(t_ns, g, f, **dr_tests.PLAIN)[0])
                free.append(err0[-1])
                if seed == 0:
                    ax = axes[0] if label == "simulator defaults" else axes[1]
                    line, = ax.plot(ts - 2.0, err, label=f"{pattern}")
                    ax.plot(ts0 - 2.0, err0, ls=":", color=line.get_color(), label=f"{pattern}, plain integration")
            what = "max drift over 30 s standing" if pattern == "static" else "drift after 25 s"
            print(f"sim {pattern:8s} ({label}): {what}: {', '.join(f'{e:.3f}' for e in finals)} m "
                  f"(seeds 0-2); plain integration {', '.join(f'{e:.2f}' for e in free)} m")
    for ax, title in zip(axes, ("simulator's default IMU errors", "the same without accel turn-on bias"),
                         strict=True):
        ax.plot([25, 25], [0.6, 5.8], "kx", ms=8, label="2016 study: 0.6 m rotating, 5.8 m back-and-forth")
        ax.set_xlabel("time since the motion started, s")
        ax.set_ylabel("position error, m")
        ax.set_title(f"Dead reckoning (ZUPT on), study patterns: {title}", fontsize=9)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(plot_path, dpi=120)
    print(f"plot: {plot_path} (seed 0; the study's figures: {study})")

    # covariance honesty: NEES of the final position (3 when consistent), plain integration, 6 walks
    from scipy.spatial.transform import Rotation as _Rot

    nees = []
    for seed in range(6):
        m, t_ns, g, f = dr_tests.study_pattern("linear", 22.0, seed=seed, accel_turn_on_bias=0.0,
                                               gyro_scale_error=0.0, accel_scale_error=0.0)
        ok = [p for p in dr_tests.run_node(t_ns, g, f, **dr_tests.PLAIN)[0] if p.status == "ok"]
        yaw0 = float(m.rotation(0.0).as_euler("ZYX")[0]) - float(dr_tests.yaw_of(ok[0].quat_xyzw))
        e = _Rot.from_euler("z", yaw0).apply(ok[-1].p_m) - (m.position(ok[-1].t_ns / 1e9) - m.position(0.0))
        nees.append(float(e @ np.linalg.solve(ok[-1].covariance[:3, :3], e)))
    print(f"sim linear 20 s, plain integration: final-position NEES {', '.join(f'{x:.2f}' for x in nees)}; "
          f"mean {np.mean(nees):.2f} (3 = consistent)")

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
    bag = root / "robot_localization_bags" / "test1.bag"
    if bag.exists():
        from scipy.spatial.transform import Rotation

        from fusionkit.core.types import PoseEstimate
        from fusionkit.plugins.gps.config import GpsConfig
        from fusionkit.plugins.gps.geo import align_odom_to_enu
        from fusionkit.plugins.gps.node import GpsSource
        from fusionkit.plugins.rosbag.config import RosbagConfig
        from fusionkit.plugins.rosbag.reader import RosbagReader

        reader = RosbagReader(str(bag), RosbagConfig.model_validate(
            {"topics": {"imu": "/imu/data", "fix": "/fix", "odom": "/husky_velocity_controller/odom"}}))
        imu = list(reader.iter_stream("imu"))
        fixes = list(reader.iter_stream("fix"))
        odom = list(reader.iter_stream("odom"))
        reader.close()
        t_i = np.array([r.t_ns for r in imu])
        q_ins = np.array([r.orientation_quat_xyzw for r in imu])
        poses = [p for p in dr_tests.run_node(t_i, np.array([r.gyro_rad_s for r in imu]),
                                              np.array([r.accel_m_s2 for r in imu]),
                                              tilt_time_constant_s=10.0)[0] if p.status == "ok"]
        k = np.searchsorted(t_i, [p.t_ns for p in poses])
        Re, Ri = Rotation.from_quat(np.array([p.quat_xyzw for p in poses])), Rotation.from_quat(q_ins[k])
        tilt = np.degrees(np.arccos(np.clip((Re.inv().apply([0, 0, 1]) * Ri.inv().apply([0, 0, 1])).sum(1), -1, 1)))
        M = Re * Ri.inv()
        yaw = np.degrees((M[0].inv() * M).as_rotvec()[:, 2])
        print(f"Husky test1.bag IMU (30 Hz, 395 s), our filter (tilt tau 10 s) vs the Microstrain's EKF: tilt RMS "
              f"{np.sqrt(np.mean(tilt**2)):.2f} deg, max {tilt.max():.2f} deg; yaw difference at the end "
              f"{yaw[-1]:+.1f} deg")
        out: list[PoseEstimate] = []
        ctx = NodeContext("gps", lambda port, rec: out.append(rec))  # type: ignore[arg-type]
        gps = GpsSource("gps", GpsConfig(align_min_travel_m=20.0), ctx)
        merged = sorted([(r.t_ns, 1, "fix", r) for r in fixes] + [(r.t_ns, 0, "odom", r) for r in odom],
                        key=lambda x: (x[0], x[1]))
        for _, _, port, rec in merged:
            gps.process("gps" if port == "fix" else "odom", rec)
        al = gps.alignment
        t_o, P = np.array([o.t_ns for o in odom]), np.array([o.p_m for o in odom])
        t_f, E = np.array([p.t_ns for p in out]), np.array([p.p_m for p in out])
        m = (t_f >= t_o[0]) & (t_f <= t_o[-1])
        full = align_odom_to_enu(np.stack([np.interp(t_f[m], t_o, P[:, i]) for i in range(3)], axis=1), E[m])
        print(f"Husky test1.bag GPS: {len(out)} of {len(fixes)} fixes passed the gate, counters {ctx.counters}; "
              f"odom->ENU after 20 m: yaw {np.degrees(al.yaw_rad) if al else float('nan'):.1f} deg, fit RMS "
              f"{al.rms_m if al else float('nan'):.2f} m over {al.n if al else 0} fixes; whole drive: yaw "
              f"{np.degrees(full.yaw_rad):.1f} deg, RMS {full.rms_m:.1f} m (wheel odometry drifts)")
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
