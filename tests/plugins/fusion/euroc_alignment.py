"""How fast the scale *can* be known on EuRoC V1_01 (real 200 Hz IMU, OpenVINS truth x 0.37 + 1 cm noise as the
stand-in for unscaled visual poses): the visual-inertial alignment (fusion/vi_align.py, maximum likelihood
over every pose and IMU sample from the first pose on) after 5, 10, 15 and 20 s of motion, with its Fisher
sigma of the scale, for seeds 0-3 (not collected by pytest)::

    .venv/bin/python tests/plugins/fusion/euroc_alignment.py ../shared/data/euroc_v101_micro [bias_walk] [accel_noise]

``bias_walk`` (m/s^3/sqrt(Hz)) defaults to the walk of OpenVINS' own accelerometer-bias estimate in the same
folder, printed first (its rms change over 1 s windows); ``accel_noise`` (m/s^2/sqrt(Hz)) to 0.005.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fusionkit.plugins.fusion.node import tilt_from_gravity
from fusionkit.plugins.fusion.vi_align import VisualInertialWindow

SCALE = 0.37
STATIC = 200  #: IMU samples of the static start (as the filter's experiment)


def truth_bias_walk(gt: np.ndarray) -> float:
    """Mean over the axes of the rms 1 s change of OpenVINS' accelerometer bias, m/s^3/sqrt(Hz)."""
    d = gt[20:, 14:17] - gt[:-20, 14:17]  # 20 states = 1 s
    return float(np.mean(np.sqrt(np.mean(d**2, axis=0))))


def align_seed(root: Path, seed: int, motion_s: list[float], bias_walk: float,
               accel_noise: float) -> list[tuple[float, float, float]]:
    """``(s after motion, scale error, scale sigma)`` (fractions) at each of ``motion_s``."""
    imu = np.loadtxt(root / "mav0/imu0/data.csv", delimiter=",", comments="#")
    gt = np.loadtxt(root / "groundtruth_openvins/V1_01_easy.csv", delimiter=",", comments="#")
    speed = np.linalg.norm(gt[:, 8:11], axis=1)
    t_motion = int(gt[np.argmax(speed > 0.1), 0])
    rng = np.random.default_rng(seed)  # the same draws as euroc_experiment.run
    vis = []
    for row in gt:
        p = SCALE * row[1:4] + rng.normal(scale=0.01, size=3)
        R = Rotation.from_quat([row[5], row[6], row[7], row[4]]) * Rotation.from_rotvec(rng.normal(scale=0.01, size=3))
        vis.append((int(row[0]), p, R.as_matrix()))
    R0 = tilt_from_gravity(imu[:STATIC, 4:7].mean(axis=0))
    bg = imu[:STATIC, 1:4].mean(axis=0)
    win = VisualInertialWindow(R0, np.zeros(3), np.zeros(3), bg, np.eye(4), 9.81, accel_noise, 0.01, False,
                               0.1, 0.05, 0.01, bias_walk, 1.0)
    t_start = int(imu[STATIC, 0])
    iv = next(i for i, v in enumerate(vis) if v[0] >= t_start)
    ends = [t_motion + int(m * 1e9) for m in motion_s]
    out: list[tuple[float, float, float]] = []
    for row in imu[STATIC:]:
        t = int(row[0])
        while iv < len(vis) and vis[iv][0] <= t:
            win.pose(*vis[iv])
            iv += 1
        win.imu(t, row[1:4], row[4:7])
        if len(out) < len(ends) and t >= ends[len(out)]:
            a = win.align()
            assert a is not None
            out.append(((a.t_ns - t_motion) * 1e-9, a.scale / SCALE - 1.0, a.scale_std / a.scale))
            if len(out) == len(ends):
                break
    return out


if __name__ == "__main__":
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("../shared/data/euroc_v101_micro")
    gt = np.loadtxt(root / "groundtruth_openvins/V1_01_easy.csv", delimiter=",", comments="#")
    walk = float(sys.argv[2]) if len(sys.argv) > 2 else truth_bias_walk(gt)
    noise = float(sys.argv[3]) if len(sys.argv) > 3 else 0.005
    print(f"OpenVINS accel-bias walk {truth_bias_walk(gt):.4f} m/s^3/sqrt(Hz) (EuRoC sensor.yaml: 0.003); "
          f"alignment with bias walk {walk:.4f}, accel noise {noise:.4f} m/s^2/sqrt(Hz)")
    for seed in range(4):
        rows = align_seed(root, seed, [5.0, 10.0, 15.0, 20.0], walk, noise)
        print(f"seed {seed}: " + "; ".join(f"{m:4.1f} s: {100 * e:+.2f} % (sigma {100 * s:.2f} %)" for m, e, s in rows),
              flush=True)
