"""What a recording asks of an estimator: the 2016 study's Tables 6 and 7, and gyro saturation.

From the ground truth, resampled on a uniform grid and low-pass filtered (zero-phase Butterworth) so
that motion-capture jitter does not inflate the maxima: distance travelled, angular distance, maximum
and mean linear and angular speed, and the static periods.  From the IMU against the truth: where and
at what rate the gyro saturates (samples pinned at one magnitude while the truth turns faster).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from fusionkit.errors import InputError
from fusionkit.eval.sources import ImuData
from fusionkit.io.trajectory import Trajectory

__all__ = ["AxisSaturation", "Characterization", "MotionProfile", "characterize", "gyro_saturation",
           "motion_profile"]

Mat = NDArray[np.float64]


@dataclass(frozen=True)
class MotionProfile:
    """The truth on a uniform grid: times (s from start), filtered positions, speed and body rate."""

    t_s: Mat
    p_m: Mat
    speed_m_s: Mat
    rate_body_rad_s: Mat  # (N, 3), filtered
    raw_speed_m_s: Mat
    raw_rate_rad_s: Mat  # |omega| before filtering
    cutoff_hz: float | None
    t0_ns: int

    @property
    def rate_rad_s(self) -> Mat:
        return np.asarray(np.linalg.norm(self.rate_body_rad_s, axis=1))


def _lowpass(x: Mat, fs_hz: float, cutoff_hz: float | None) -> Mat:
    if cutoff_hz is None or cutoff_hz >= 0.45 * fs_hz or len(x) < 30:
        return x
    from scipy.signal import butter, sosfiltfilt  # heavy import: only when filtering

    sos = butter(4, cutoff_hz, fs=fs_hz, output="sos")
    # pad by three periods of the cutoff (odd extension keeps the slope at the ends)
    pad = min(len(x) - 1, int(3.0 * fs_hz / cutoff_hz))
    return np.asarray(sosfiltfilt(sos, x, axis=0, padlen=pad))


def motion_profile(truth: Trajectory, *, cutoff_hz: float | None = 5.0, rate_hz: float | None = None) -> MotionProfile:
    """Resample ``truth`` at its median rate (or ``rate_hz``) and differentiate the filtered signal."""
    order = np.argsort(truth.t_ns, kind="stable")
    t_ns = truth.t_ns[order]
    keep = np.concatenate([[True], np.diff(t_ns) > 0])
    t_ns, p, q = t_ns[keep], truth.p_m[order][keep], truth.quat_xyzw[order][keep]
    if len(t_ns) < 3:
        raise InputError(f"truth: {len(t_ns)} distinct poses; need at least 3 to characterize the motion")
    fs = rate_hz or 1e9 / float(np.median(np.diff(t_ns)))
    t = (t_ns - t_ns[0]) / 1e9
    n = int(np.floor(t[-1] * fs)) + 1
    tg = np.arange(n) / fs
    pg = np.stack([np.interp(tg, t, p[:, k]) for k in range(3)], axis=1)
    Rg = Slerp(t, Rotation.from_quat(q))(np.clip(tg, t[0], t[-1]))
    dt = 1.0 / fs
    # body rate from the relative rotation over two steps (central difference)
    rel = (Rg[:-2].inv() * Rg[2:]).as_rotvec() / (2 * dt)
    w = np.vstack([rel[:1], rel, rel[-1:]]) if n > 2 else np.zeros((n, 3))
    raw_speed = np.linalg.norm(np.gradient(pg, dt, axis=0), axis=1)
    pf = _lowpass(pg, fs, cutoff_hz)
    wf = _lowpass(w, fs, cutoff_hz)
    speed = np.linalg.norm(np.gradient(pf, dt, axis=0), axis=1)
    return MotionProfile(tg, pf, speed, wf, raw_speed, np.linalg.norm(w, axis=1), cutoff_hz, int(t_ns[0]))


@dataclass(frozen=True)
class AxisSaturation:
    """One gyro axis: its largest reading, how many samples sit there, and the truth's rate there."""

    axis: str
    max_measured_rad_s: float
    max_truth_rad_s: float
    pinned_samples: int
    episodes: list[tuple[float, float]]  # (start s from truth start, length s)
    truth_at_pinned_rad_s: float  # the truth's largest |rate| on this axis while pinned
    saturated: bool


def gyro_saturation(imu: ImuData, prof: MotionProfile, *, R_body_imu: Mat | None = None,
                    min_samples: int = 3, margin: float = 0.05) -> list[AxisSaturation]:
    """Per axis: saturated when at least ``min_samples`` readings share the largest magnitude (to 1e-6
    relative) and the truth turns more than ``margin`` (fraction) faster than that while they do."""
    R = np.eye(3) if R_body_imu is None else np.asarray(R_body_imu, dtype=float)
    t_imu = (imu.t_ns - prof.t0_ns) / 1e9
    inside = (t_imu >= prof.t_s[0]) & (t_imu <= prof.t_s[-1])
    if not inside.any():
        raise InputError("IMU and truth do not overlap in time; cannot compare their rates")
    t_imu, g = t_imu[inside], imu.gyro_rad_s[inside]
    w_body = np.stack([np.interp(t_imu, prof.t_s, prof.rate_body_rad_s[:, k]) for k in range(3)], axis=1)
    w_imu = w_body @ R  # R_body_imu^T w_body, row-wise
    out = []
    dt_imu = float(np.median(np.diff(t_imu))) if len(t_imu) > 1 else 0.0
    for k, name in enumerate("xyz"):
        a = np.abs(g[:, k])
        peak = float(a.max())
        pinned = np.isclose(a, peak, rtol=1e-6, atol=0.0) & (peak > 0)
        idx = np.nonzero(pinned)[0]
        episodes: list[tuple[float, float]] = []
        if len(idx):
            breaks = np.nonzero(np.diff(idx) > 1)[0]
            starts = np.concatenate([[idx[0]], idx[breaks + 1]])
            ends = np.concatenate([idx[breaks], [idx[-1]]])
            episodes = [(float(t_imu[a0]), float(t_imu[a1] - t_imu[a0] + dt_imu))
                        for a0, a1 in zip(starts, ends, strict=True)]
        truth_pinned = float(np.abs(w_imu[idx, k]).max()) if len(idx) else 0.0
        sat = len(idx) >= min_samples and truth_pinned > peak * (1.0 + margin)
        out.append(AxisSaturation(name, peak, float(np.abs(w_imu[:, k]).max()), len(idx), episodes,
                                  truth_pinned, bool(sat)))
    return out


@dataclass
class Characterization:
    """Tables 6 and 7 of the study for one recording, plus the gyro's saturation finding."""

    duration_s: float
    distance_m: float
    angular_distance_rad: float
    max_speed_m_s: float
    mean_speed_m_s: float
    max_rate_rad_s: float
    mean_rate_rad_s: float
    raw_max_speed_m_s: float
    raw_max_rate_rad_s: float
    static_periods: list[tuple[float, float]]
    cutoff_hz: float | None
    profile: MotionProfile
    saturation: list[AxisSaturation] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def static_s(self) -> float:
        return float(sum(d for _, d in self.static_periods))

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {k: getattr(self, k) for k in (
            "duration_s", "distance_m", "angular_distance_rad", "max_speed_m_s", "mean_speed_m_s",
            "max_rate_rad_s", "mean_rate_rad_s", "raw_max_speed_m_s", "raw_max_rate_rad_s", "cutoff_hz",
            "static_periods")}
        d["angular_distance_deg"] = float(np.degrees(self.angular_distance_rad))
        d["static_s"] = self.static_s
        d["notes"] = self.notes
        if self.saturation is not None:
            d["gyro"] = [s.__dict__ for s in self.saturation]
        return d


def _runs(mask: NDArray[np.bool_], t: Mat, min_s: float) -> list[tuple[float, float]]:
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    runs = [(float(t[s]), float(t[e] - t[s] + dt)) for s, e in zip(starts, ends, strict=True)]
    return [r for r in runs if r[1] >= min_s]


def characterize(truth: Trajectory, imu: ImuData | None = None, *, cutoff_hz: float | None = 5.0,
                 static_speed_m_s: float = 0.05, static_rate_rad_s: float = 0.1, min_static_s: float = 1.0,
                 R_body_imu: Mat | None = None) -> Characterization:
    """Characterize the motion of ``truth`` (and the gyro of ``imu`` against it)."""
    prof = motion_profile(truth, cutoff_hz=cutoff_hz)
    dt = float(prof.t_s[1] - prof.t_s[0])
    rate = prof.rate_rad_s
    still = (prof.speed_m_s < static_speed_m_s) & (rate < static_rate_rad_s)
    ch = Characterization(
        duration_s=float(prof.t_s[-1] - prof.t_s[0]),
        distance_m=float(np.sum(np.linalg.norm(np.diff(prof.p_m, axis=0), axis=1))),
        angular_distance_rad=float(np.sum(rate) * dt),
        max_speed_m_s=float(prof.speed_m_s.max()), mean_speed_m_s=float(prof.speed_m_s.mean()),
        max_rate_rad_s=float(rate.max()), mean_rate_rad_s=float(rate.mean()),
        raw_max_speed_m_s=float(prof.raw_speed_m_s.max()), raw_max_rate_rad_s=float(prof.raw_rate_rad_s.max()),
        static_periods=_runs(still, prof.t_s, min_static_s), cutoff_hz=cutoff_hz, profile=prof)
    if imu is not None:
        R = R_body_imu if R_body_imu is not None else imu.R_body_imu
        ch.saturation = gyro_saturation(imu, prof, R_body_imu=R)
    else:
        ch.notes.append("no IMU stream: gyro saturation not checked")
    return ch


def saturation_lines(ch: Characterization, rating_rad_s: float | None = None) -> list[str]:
    """The saturation finding in words, one line per axis that saturates (or one line saying none)."""
    if ch.saturation is None:
        return ["gyro saturation: no IMU stream"]
    lines = []
    for s in ch.saturation:
        if s.saturated:
            first = s.episodes[0][0] if s.episodes else float("nan")
            extra = ""
            if rating_rad_s is not None:
                side = "above" if s.max_measured_rad_s > rating_rad_s else "below"
                extra = f" (rated {rating_rad_s:g} rad/s: {side} the rating)"
            lines.append(f"gyro {s.axis} saturates at {s.max_measured_rad_s:.3f} rad/s{extra}: "
                         f"{s.pinned_samples} samples in {len(s.episodes)} episodes, first at {first:.2f} s; "
                         f"truth reaches {s.truth_at_pinned_rad_s:.3f} rad/s there")
    if not lines:
        peak = max(ch.saturation, key=lambda s: s.max_measured_rad_s)
        lines.append(f"gyro: no saturation found (largest reading {peak.max_measured_rad_s:.3f} rad/s on "
                     f"{peak.axis}; truth peak {max(s.max_truth_rad_s for s in ch.saturation):.3f} rad/s)")
    return lines


def characterization_plots(ch: Characterization, imu: ImuData | None, out: Any, prefix: str = "characterize",
                           R_body_imu: Mat | None = None) -> dict[str, Any]:
    """Speed and angular rate over time (static periods shaded) and, with an IMU, gyro against truth."""
    from pathlib import Path

    from fusionkit.eval.plots import figure, save_figure

    out = Path(out)
    files = {}
    p = ch.profile
    fig, axs = figure(2, 1, size=(9.0, 6.0), sharex=True)
    axs[0].plot(p.t_s, p.raw_speed_m_s, color="0.7", lw=0.6, label="unfiltered")
    axs[0].plot(p.t_s, p.speed_m_s, "k-", lw=1.0, label=f"low-pass {ch.cutoff_hz} Hz")
    axs[1].plot(p.t_s, p.raw_rate_rad_s, color="0.7", lw=0.6, label="unfiltered")
    axs[1].plot(p.t_s, p.rate_rad_s, "k-", lw=1.0, label=f"low-pass {ch.cutoff_hz} Hz")
    for ax in axs:
        for t_start, length in ch.static_periods:
            ax.axvspan(t_start, t_start + length, color="tab:green", alpha=0.15)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[0].set_ylabel("speed [m/s]")
    axs[1].set_ylabel("angular rate [rad/s]")
    axs[1].set_xlabel("time [s] (green: static)")
    files["motion"] = save_figure(fig, out / f"{prefix}_motion.png")
    if imu is not None and ch.saturation is not None:
        R_bi = R_body_imu if R_body_imu is not None else imu.R_body_imu
        R = np.eye(3) if R_bi is None else np.asarray(R_bi, dtype=float)
        t_imu = (imu.t_ns - p.t0_ns) / 1e9
        fig, axs = figure(3, 1, size=(9.0, 7.0), sharex=True)
        w_imu = p.rate_body_rad_s @ R
        for k, ax_sat in enumerate(ch.saturation):
            axs[k].plot(t_imu, imu.gyro_rad_s[:, k], color="tab:blue", lw=0.6, label="gyro")
            axs[k].plot(p.t_s, w_imu[:, k], "k-", lw=0.8, label="truth")
            if ax_sat.saturated:
                for lvl in (ax_sat.max_measured_rad_s, -ax_sat.max_measured_rad_s):
                    axs[k].axhline(lvl, color="tab:red", ls="--", lw=0.8)
            axs[k].set_ylabel(f"{ax_sat.axis} [rad/s]")
            axs[k].grid(True, alpha=0.3)
        axs[0].legend(loc="best", fontsize=8)
        axs[2].set_xlabel("time [s] (red: saturation level)")
        files["gyro"] = save_figure(fig, out / f"{prefix}_gyro.png")
    return files
