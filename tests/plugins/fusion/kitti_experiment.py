"""Real KITTI IMU + GPS (GTSAM's KITTI 00 files) through ``fusion_ekf``, against the KITTI 00 truth.

The GPS file holds RTK-grade positions in a local level frame; the truth is KITTI_00_gt.txt (camera 0
poses, 10 Hz, times in KITTI_00_gt_times.txt from 0).  ATE: SE(3) Umeyama alignment only (no scale),
computed with evo.  Run from the repo root::

    .venv/bin/python tests/plugins/fusion/kitti_experiment.py [seconds] [gps_noise_m] [outage_start_s|-] [nhc|off]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from evo.core import sync
from evo.core.metrics import APE, PoseRelation, StatisticsType
from evo.core.trajectory import PoseTrajectory3D
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record, TwistEstimate
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf

#: GPS time minus truth time after removing the first GPS time (fitted once, see `time_shift`).
OUTAGE_S = 30.0
INTERP_TOL: float | None = 1e-9  #: flag linearly interpolated IMU samples (the file has 1127)
GPS_STD_MIN_M = 0.3  #: GPS sigma given to the filter when no noise is added (RTK fixes vs the truth: ~0.6 m)
#: KITTI's camera 0 in the IMU (OXTS) frame, m: KITTI raw 2011_10_03 calib_imu_to_velo.txt (T_velo_imu) and
#: odometry sequence 00 calib.txt ``Tr`` (T_cam0_velo), published calibration; the truth holds camera-0 poses
P_IMU_CAM0 = np.array([1.10224, -0.31907, 0.74607])
#: a car's non-holonomic constraint: the body's velocity across the direction of travel is zero up to this
#: sigma, m/s, fused at 10 Hz; None: off
NHC_STD_M_S: float | None = 0.1
#: with the constraint: learn the direction of travel in the IMU frame from the filter's own body velocity
#: (median over the first NHC_CAL_S s with GPS, above 3 m/s) and constrain only the velocity across it
NHC_CAL_S: float | None = 90.0
#: fuse the constraint only while no fix has come for this long, s (a fallback for GPS outages); None: always
NHC_WITHOUT_GPS_S: float | None = 1.5
GPS_DT_S = 0.0  #: added to each fix's time stamp before the filter sees it, s (a fix latency to compensate)
ACC_N = 0.05  #: m/s^2/sqrt(Hz)
GYR_N = 5e-4  #: rad/s/sqrt(Hz)


@dataclass
class KittiResult:
    ate_fused_m: float
    ate_gps_m: float
    n_fused: int
    n_gps: int
    outage_max_err_m: float | None
    time_shift_s: float
    counters: dict[str, int]
    ate_fused_imu_m: float = float("nan")  #: the fused IMU position against the camera-0 truth (lever arm ignored)
    shift_fused_s: float = float("nan")  #: clock offsets to the truth fitted for the fused camera-0 track, s
    shift_gps_s: float = float("nan")  #: and for the raw fixes, s
    t_s: np.ndarray | None = None  #: fused map poses: times (filter clock, s), IMU positions, R_world_imu
    p_m: np.ndarray | None = None
    R: np.ndarray | None = None


def _traj(t_s: np.ndarray, p: np.ndarray) -> PoseTrajectory3D:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t_s), 1))  # evo: quat_wxyz
    return PoseTrajectory3D(positions_xyz=p, orientations_quat_wxyz=q, timestamps=t_s)


def _ate(ref: PoseTrajectory3D, est: PoseTrajectory3D) -> tuple[float, int, PoseTrajectory3D, PoseTrajectory3D]:
    r, e = sync.associate_trajectories(ref, est, max_diff=0.051)
    e.align(r, correct_scale=False)
    ape = APE(PoseRelation.translation_part)
    ape.process_data((r, e))
    return float(ape.get_statistic(StatisticsType.rmse)), r.num_poses, r, e


def load(gtsam: Path, evo_data: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    imu = np.loadtxt(gtsam / "KittiEquivBiasedImu.txt", skiprows=1)
    gps = np.loadtxt(gtsam / "KittiGps_converted.txt", delimiter=",", skiprows=1)
    gt = np.loadtxt(evo_data / "KITTI_00_gt.txt").reshape(-1, 3, 4)
    gt_t = np.loadtxt(evo_data / "KITTI_00_gt_times.txt")
    return imu, gps, gt, gt_t


def time_shift(gps: np.ndarray, gt: np.ndarray, gt_t: np.ndarray) -> float:
    """The shift ``s`` (s) with GPS time - first GPS time + s = truth time that fits best (planar, no scale)."""
    best = (np.inf, 0.0)
    for s in np.arange(-2.0, 2.0001, 0.1):
        ref = _traj(gt_t, gt[:, :, 3])
        est = _traj(gps[:, 0] - gps[0, 0] + s, gps[:, 1:4])
        try:
            rmse = _ate(ref, est)[0]
        except Exception:  # evo: no matches for this shift
            continue
        best = min(best, (rmse, float(s)))
    return best[1]


def run(gtsam: Path, evo_data: Path, seconds: float = 470.0, gps_noise_m: float = 0.0,
        outage_start_s: float | None = None, seed: int = 0) -> KittiResult:
    imu, gps, gt, gt_t = load(gtsam, evo_data)
    shift = time_shift(gps, gt, gt_t)
    t0 = gps[0, 0]
    rng = np.random.default_rng(seed)
    gps_noisy = gps.copy()
    gps_noisy[:, 1:4] += rng.normal(scale=gps_noise_m, size=(len(gps), 3)) if gps_noise_m > 0 else 0.0
    std = max(gps_noise_m, GPS_STD_MIN_M)
    cfg = FusionConfig.model_validate({
        # GTSAM's KittiEquivBiasedImu_metadata.txt sigmas, read as continuous densities
        "accel_noise_density": ACC_N, "gyro_noise_density": GYR_N,
        "accel_random_walk": 1.67e-4, "gyro_random_walk": 2.91e-6,
        "max_visual_maps": 0, "zupt": {"enabled": False}, "interpolated_imu_tolerance": INTERP_TOL,
        "init": {"mode": "gps_track", "gps_source": "pose_gps", "min_track_m": 5.0, "position_std_m": std,
                 "velocity_std_m_s": 0.5, "tilt_std_rad": 0.02, "yaw_std_rad": 0.1,
                 "accel_bias_std_m_s2": 0.2, "gyro_bias_std_rad_s": 0.01},
        "sources": {"pose_gps": {"model": "position", "measures": ["x", "y", "z"], "position_std_m": std,
                                 "timeout_s": 2.5, "max_consecutive_rejections": 3},
                    **({} if NHC_STD_M_S is None else {"twist_nhc": {
                        "model": "velocity", "measures": ["vy", "vz"] if NHC_CAL_S is None else ["vx", "vy", "vz"],
                        "velocity_frame": "body", "velocity_std_m_s": NHC_STD_M_S, "gate_probability": 1.0,
                        "use_record_covariance": NHC_CAL_S is not None}})},
    })
    out: list[tuple[str, Record]] = []
    ctx = NodeContext("fusion", lambda port, rec: out.append((port, rec)))
    node = FusionEkf("fusion", cfg, ctx)
    ns = 1e9
    fwd: np.ndarray | None = None  # learnt direction of travel in the IMU frame (NHC_CAL_S)
    t_fix = -np.inf  # time of the last fix fed, s
    kept = []
    j = 0
    for k_imu, row in enumerate(imu[2:], start=1):  # the first two rows straddle a 1.9 s gap
        t = row[0]
        if t - t0 > seconds:
            break
        while j < len(gps) and gps[j, 0] <= t:
            tg = gps[j, 0] - t0
            if outage_start_s is None or not outage_start_s <= tg < outage_start_s + OUTAGE_S:
                node.process("pose_gps", PoseEstimate(round((gps[j, 0] - t0 + GPS_DT_S) * ns),
                                                      gps_noisy[j, 1:4].copy(), np.array([0, 0, 0, 1.0]), "enu",
                                                      "gps"))
                kept.append(j)
                t_fix = tg
            j += 1
        node.process("imu", ImuSample(round((t - t0) * ns), row[5:8].copy(), row[2:5].copy()))
        gps_gone = NHC_WITHOUT_GPS_S is None or t - t0 - t_fix > NHC_WITHOUT_GPS_S
        if NHC_STD_M_S is not None and k_imu % 10 == 0 and (gps_gone or (NHC_CAL_S is not None and fwd is None)):
            if NHC_CAL_S is None:
                node.process("twist_nhc", TwistEstimate(round((t - t0) * ns), np.zeros(3), np.zeros(3), "imu",
                                                        "imu"))
            else:
                fwd = _nhc_step(node, out, t - t0, fwd, NHC_STD_M_S, NHC_CAL_S)
    node.close()
    fused = [(rec.t_ns / ns, rec.p_m, rec.quat_xyzw) for port, rec in out
             if port == "map" and isinstance(rec, PoseEstimate)]
    tf = np.array([f[0] for f in fused])
    pf = np.array([f[1] for f in fused])
    Rf = Rotation.from_quat([f[2] for f in fused]).as_matrix()
    pc = pf + Rf @ P_IMU_CAM0  # the fused pose carried to camera 0, where the truth is
    ref = _traj(gt_t, gt[:, :, 3])
    # each trajectory with its own clock offset to the truth (0.01 s steps around SOURCE.md's -0.6 s): the fixes
    # are 1.1 m behind camera 0, which at driving speed looks like a time shift of about 0.13 s
    ate_f, n_f, s_f, r_al, e_al = _best_ate(ref, tf, pc, shift)
    g_idx = np.array([k for k in range(len(gps)) if gps[k, 0] - t0 <= seconds])
    ate_g, n_g, s_g, *_ = _best_ate(ref, gps[g_idx, 0] - t0, gps_noisy[g_idx, 1:4], shift)
    ate_imu = _ate(ref, _traj(tf + s_g, pf))[0]  # the fused IMU point at the fixes' clock offset
    outage_err = None
    if outage_start_s is not None:
        err = np.linalg.norm(r_al.positions_xyz - e_al.positions_xyz, axis=1)
        tt = r_al.timestamps - s_f
        m = (tt >= outage_start_s) & (tt < outage_start_s + OUTAGE_S)
        outage_err = float(err[m].max()) if m.any() else None
    return KittiResult(ate_f, ate_g, n_f, n_g, outage_err, shift, dict(ctx.counters), ate_imu, s_f, s_g, tf, pf,
                       Rf)


def _nhc_step(node: FusionEkf, out: list[tuple[str, Record]], t_s: float, fwd: np.ndarray | None, std: float,
              cal_s: float) -> np.ndarray | None:
    """Learn the direction of travel ``f`` (IMU frame) until ``cal_s``, then fuse ``v ∥ f``: the measured
    body velocity is the estimate's component along ``f``, noise ``std`` across ``f`` and 100 m/s along it."""
    if t_s < cal_s or fwd is None:
        if t_s >= cal_s:
            v = np.array([rec.linear_m_s for port, rec in out
                          if port == "twist" and isinstance(rec, TwistEstimate) and rec.linear_m_s[0] > 3.0])
            if len(v):
                yaw = float(np.median(np.arctan2(v[:, 1], v[:, 0])))
                pitch = float(np.median(np.arctan2(v[:, 2], v[:, 0])))
                f = np.array([1.0, np.tan(yaw), np.tan(pitch)])
                return f / np.linalg.norm(f)
        return fwd
    twists = [rec for port, rec in out[-20:] if port == "twist" and isinstance(rec, TwistEstimate)]
    if not twists:
        return fwd
    v_b = np.asarray(twists[-1].linear_m_s)
    cov = 100.0**2 * np.outer(fwd, fwd) + std**2 * (np.eye(3) - np.outer(fwd, fwd))
    node.process("twist_nhc", TwistEstimate(round(t_s * 1e9), fwd * float(fwd @ v_b), np.zeros(3), "imu", "imu",
                                            cov))
    return fwd


def _best_ate(ref: PoseTrajectory3D, t_s: np.ndarray, p: np.ndarray,
              around_s: float) -> tuple[float, int, float, PoseTrajectory3D, PoseTrajectory3D]:
    """The SE(3)-aligned ATE at the best clock offset within 0.25 s of ``around_s``: 0.05 s steps, then
    0.01 s steps around the best of those."""
    best: tuple[float, int, float, PoseTrajectory3D, PoseTrajectory3D] | None = None
    coarse = np.round(np.arange(around_s - 0.25, around_s + 0.2501, 0.05), 2)
    for grid in (coarse, None):
        if grid is None:
            assert best is not None
            grid = np.round(best[2] + np.arange(-0.04, 0.0401, 0.01), 2)
        for s in grid:
            rmse, n, r_al, e_al = _ate(ref, _traj(t_s + s, p))
            if best is None or rmse < best[0]:
                best = (rmse, n, float(s), r_al, e_al)
    assert best is not None
    return best

if __name__ == "__main__":
    import sys
    import time

    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 470.0
    noise = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0
    outage = float(sys.argv[3]) if len(sys.argv) > 3 and sys.argv[3] != "-" else None
    if len(sys.argv) > 4:  # sigma of the constraint, m/s, or "off"
        NHC_STD_M_S = None if sys.argv[4] == "off" else float(sys.argv[4])
    w0 = time.perf_counter()
    r = run(Path("../shared/data/kitti_imu_gps_gtsam"), Path("../shared/data/evo_test_data"), secs, noise, outage)
    print(f"{secs:.0f} s, GPS noise {noise} m, outage {outage}: {time.perf_counter() - w0:.1f} s wall; "
          f"time shift {r.time_shift_s:+.1f} s")
    print(f"ATE fused {r.ate_fused_m:.3f} m ({r.n_fused} poses, at camera 0, clock {r.shift_fused_s:+.2f} s)  "
          f"raw GPS {r.ate_gps_m:.3f} m ({r.n_gps} fixes, clock {r.shift_gps_s:+.2f} s)  "
          f"fused IMU point {r.ate_fused_imu_m:.3f} m")
    if r.outage_max_err_m is not None:
        print(f"max error during the {OUTAGE_S:.0f} s outage: {r.outage_max_err_m:.2f} m")
    print(r.counters)
