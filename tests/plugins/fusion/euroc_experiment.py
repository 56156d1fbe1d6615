"""The scale experiment on real EuRoC V1_01: real 200 Hz IMU + OpenVINS truth poses x 0.37 + 1 cm noise.

Shared by the test and the note; run it from the repo root to print the figures::

    .venv/bin/python tests/plugins/fusion/euroc_experiment.py ../shared/data/euroc_v101_micro 40 [ekf|ukf] [seeds] [vi]

``seeds`` is a comma list (default 0); ``vi`` turns the visual-inertial alignment on (``VI_SETTINGS``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf

MEASURES: list[str] = ["x", "y", "z", "roll", "pitch", "yaw"]
STILL_S = 1.0  #: visual stillness window, s
GYRO_N = 1.6968e-4  #: EuRoC imu0/sensor.yaml
SIGMA: list[float] = []  #: sqrt(P) of the scale after each visual update (diagnostics)
AVG_N = 10  #: IMU moving average, samples
#: accelerometer white noise used by the filter, m/s^2/sqrt(Hz): the rotors shake the IMU (accel-norm std 0.3
#: m/s^2 on the ground, 1.4-2.2 in flight, at 200 Hz, far above the datasheet's 2e-3), but the shaking
#: integrates away: the IMU's velocity increments against the OpenVINS truth (its biases removed) differ by
#: 0.010 m/s^2/sqrt(Hz) over 1 s windows and 0.005 over 5 s (truth errors included).  0.005 makes the scale
#: converge a little sooner (19-26 s after motion over seeds 0-3) but drift to +1.7 % by 145 s; 0.02 keeps
#: the whole flight within 0.6 %
ACC_N = 0.02
BASELINE_M: float | None = None  #: init.scale_baseline_m (None: tie the map at its first pose)
SCALE_RW = 1e-4  #: scale random walk, (visual units per metre)/sqrt(s)
SCALE = 0.37  #: visual units per metre of the stand-in tracker
ACC_RW = 3.0e-3  #: accelerometer bias random walk used by the filter, m/s^3/sqrt(Hz)
ITER = 1  #: EKF iterations per update (1: plain EKF)
S0 = 1.0  #: initial scale, visual units per metre
S0_STD = 1.0  #: its sigma
BA0_STD = 0.1  #: initial accelerometer-bias sigma, m/s^2
STILL_MODEL = "velocity"  #: init.visual_still_model ("zupt": the older zero-velocity update)
#: init.visual_inertial (the visual-inertial alignment handed to the filter); None: the filter alone
VI: dict[str, object] | None = None
#: the alignment's settings tried (argv ``vi``): OpenVINS' own accel-bias walk in this folder (0.0133, see
#: euroc_alignment.py), accel noise 0.005, re-aligned and handed over every 0.5 s for the first 20 s
VI_SETTINGS: dict[str, object] = {"accel_bias_walk": 0.0133, "accel_noise_density": 0.005, "max_window_s": 20.0}
ROT_STD = 0.03  #: rotation sigma given to the filter for the visual poses, rad (0.01 is added; the truth's own
#: rotation error comes on top: orientation NEES 56 even at 0.03)


@dataclass
class EurocResult:
    t_s: np.ndarray  # time since the first IMU sample, s
    scale: np.ndarray  # estimated scale (visual units per metre) after each visual update
    t_motion_s: float  # truth speed first above 0.1 m/s
    t_first_visual_s: float
    t_converged_s: float  # scale within 1 % from then on
    ba_est: np.ndarray
    bg_est: np.ndarray
    ba_truth: np.ndarray
    bg_truth: np.ndarray
    counters: dict[str, int]


def run(root: Path, seconds: float = 40.0, filter_kind: str = "ekf", seed: int = 0) -> EurocResult:
    """The experiment on ``seconds`` of the flight with the stand-in's noise drawn from ``seed``."""
    imu = np.loadtxt(root / "mav0/imu0/data.csv", delimiter=",", comments="#")
    gt = np.loadtxt(root / "groundtruth_openvins/V1_01_easy.csv", delimiter=",", comments="#")
    t0 = int(imu[0, 0])
    t_end = t0 + int(seconds * 1e9)
    rng = np.random.default_rng(seed)
    cfg = FusionConfig.model_validate({
        "filter": filter_kind,
        # EuRoC imu0/sensor.yaml noise figures, except the accelerometer's white noise (see ACC_N)
        "accel_noise_density": ACC_N, "gyro_noise_density": GYRO_N,
        "accel_random_walk": ACC_RW, "gyro_random_walk": 1.9393e-5,
        "max_visual_maps": 1, "imu_average_samples": AVG_N, "scale_random_walk": SCALE_RW,
        "init": {"mode": "static", "static_samples": 200, "visual_still_window_s": STILL_S,
                 "scale": S0, "scale_std": S0_STD, "gyro_bias_std_rad_s": 0.001, "tilt_std_rad": 0.01,
                 "accel_bias_std_m_s2": BA0_STD,
                 "scale_baseline_m": BASELINE_M, "visual_still_model": STILL_MODEL, "visual_inertial": VI},
        "sources": {"pose_vis": {"model": "visual_pose", "measures": MEASURES,
                                 "position_std_m": 0.01, "rotation_std_rad": ROT_STD}},
    })
    out: list[tuple[str, Record]] = []
    ctx = NodeContext("fusion", lambda port, rec: out.append((port, rec)))
    node = FusionEkf("fusion", cfg, ctx)
    vis = []
    for row in gt:
        t = int(row[0])
        if t > t_end:
            break
        p = SCALE * row[1:4] + rng.normal(scale=0.01, size=3)
        noise = Rotation.from_rotvec(rng.normal(scale=0.01, size=3))
        R = Rotation.from_quat([row[5], row[6], row[7], row[4]]) * noise
        vis.append((t, PoseEstimate(t, p, R.as_quat(), "vmap_euroc", "imu")))
    i_vis = 0
    t_s, scale = [], []
    for row in imu:
        t = int(row[0])
        if t > t_end:
            break
        while i_vis < len(vis) and vis[i_vis][0] <= t:
            node.process("pose_vis", vis[i_vis][1])
            if node.engine is not None:
                t_s.append((vis[i_vis][0] - t0) * 1e-9)
                scale.append(float(node.engine.flt.x["scale"][0]))
                SIGMA.append(float(np.sqrt(node.engine.flt.P[15, 15])))
            i_vis += 1
        node.process("imu", ImuSample(t, row[1:4].copy(), row[4:7].copy()))
        if node.engine is not None and ITER > 1:
            node.engine.flt.iterations = ITER  # type: ignore[attr-defined]
    node.close()
    ts, sc = np.array(t_s), np.array(scale)
    bad = np.nonzero(np.abs(sc / SCALE - 1.0) > 0.01)[0]
    t_conv = float(ts[bad[-1] + 1]) if len(bad) and bad[-1] + 1 < len(ts) else (float(ts[0]) if not len(bad)
                                                                                else float("inf"))
    speed = np.linalg.norm(gt[:, 8:11], axis=1)
    t_motion = (gt[np.argmax(speed > 0.1), 0] - t0) * 1e-9
    assert node.engine is not None
    x = node.engine.flt.x
    k = int(np.argmin(np.abs(gt[:, 0] - min(t_end, gt[-1, 0]))))
    return EurocResult(ts, sc, float(t_motion), float(ts[0]), t_conv, x["ba"].copy(), x["bg"].copy(),
                       gt[k, 14:17].copy(), gt[k, 11:14].copy(), dict(ctx.counters))


if __name__ == "__main__":
    import sys
    import time

    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("../shared/data/euroc_v101_micro")
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 40.0
    kind = sys.argv[3] if len(sys.argv) > 3 else "ekf"
    seeds = [int(k) for k in sys.argv[4].split(",")] if len(sys.argv) > 4 else [0]
    if len(sys.argv) > 5 and sys.argv[5] == "vi":
        VI = VI_SETTINGS
    for seed in seeds:
        w0 = time.perf_counter()
        r = run(root, seconds, kind, seed=seed)
        k10 = min(int(np.searchsorted(r.t_s, r.t_motion_s + 10.0)), len(r.t_s) - 1)
        print(f"{kind}, seed {seed}{', visual-inertial alignment' if VI else ''}: {seconds:.0f} s of V1_01 in "
              f"{time.perf_counter() - w0:.1f} s wall")
        print(f"motion starts at {r.t_motion_s:.2f} s; first visual update at {r.t_first_visual_s:.2f} s")
        print(f"scale within 1% of {SCALE:.5f} units/m from {r.t_converged_s:.2f} s on "
              f"({r.t_converged_s - r.t_motion_s:.2f} s after motion starts); after 10 s of motion "
              f"{100 * (r.scale[k10] / SCALE - 1):+.2f} %; final {r.scale[-1]:.5f} "
              f"(error {100 * (r.scale[-1] / SCALE - 1):+.3f} %)")
        print(f"accel bias est {np.round(r.ba_est, 4)} truth {np.round(r.ba_truth, 4)} "
              f"|diff| {np.linalg.norm(r.ba_est - r.ba_truth):.4f} m/s^2")
        print(f"gyro bias  est {np.round(r.bg_est, 5)} truth {np.round(r.bg_truth, 5)} "
              f"|diff| {np.linalg.norm(r.bg_est - r.bg_truth):.5f} rad/s")
        print(f"counters {r.counters}")
