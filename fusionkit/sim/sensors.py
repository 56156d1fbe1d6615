"""Sensor error models: IMU, INS attitude, motion capture, 2D LIDAR, GPS.

Each model takes the exact motion (:class:`~fusionkit.sim.motion.Motion`, body = IMU frame in the
z-up world) and a seeded generator and returns arrays; nothing here writes files.

IMU model (per axis, Kalibr/EuRoC conventions for the densities)::

    w_meas = clip((1 + s_g) * w_true + b_g(t) + n_g, -gyro_limit, +gyro_limit)
    a_meas = clip((1 + s_a) * f_true + b_a(t) + n_a, -accel_limit, +accel_limit)
    b(t)   = b_turn_on + random walk (sigma_rw * sqrt(dt) per sample)
    n      ~ N(0, density^2 / dt)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_ZUP_YUP
from fusionkit.sim.camera import SceneLike
from fusionkit.sim.motion import Motion

__all__ = [
    "GpsData",
    "ImuData",
    "InsData",
    "LaserData",
    "MocapData",
    "enu_to_geodetic",
    "simulate_gps",
    "simulate_imu",
    "simulate_ins",
    "simulate_laser",
    "simulate_mocap",
]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]


def sample_times_ns(seconds: float, rate_hz: float, offset_s: float = 0.0) -> I64:
    """Sample times ``offset + k / rate`` within ``[0, seconds]`` as integer nanoseconds."""
    n = int(np.floor((seconds - offset_s) * rate_hz + 1e-9)) + 1
    return np.round((offset_s + np.arange(n) / rate_hz) * 1e9).astype(np.int64)


@dataclass(frozen=True)
class ImuData:
    """IMU samples (body frame) with the truth that produced them."""

    t_ns: I64
    gyro_rad_s: F64
    accel_m_s2: F64
    gyro_true_rad_s: F64
    accel_true_m_s2: F64
    gyro_bias_rad_s: F64
    accel_bias_m_s2: F64
    gyro_scale: F64
    accel_scale: F64


def simulate_imu(motion: Motion, t_ns: I64, rng: np.random.Generator, *, gyro_noise_density: float,
                 accel_noise_density: float, gyro_random_walk: float, accel_random_walk: float,
                 gyro_turn_on_bias: float, accel_turn_on_bias: float, gyro_scale_error: float,
                 accel_scale_error: float, gyro_limit_rad_s: float | None,
                 accel_limit_m_s2: float | None) -> ImuData:
    """Sample the IMU at ``t_ns``; the error terms' sizes are 1-sigma values (see the module doc)."""
    t = t_ns / 1e9
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.005
    w = motion.gyro(t).reshape(n, 3)
    f = motion.specific_force(t).reshape(n, 3)
    bg0 = rng.normal(0, gyro_turn_on_bias, 3)
    ba0 = rng.normal(0, accel_turn_on_bias, 3)
    sg = rng.normal(0, gyro_scale_error, 3)
    sa = rng.normal(0, accel_scale_error, 3)
    bg = bg0 + np.cumsum(rng.normal(0, gyro_random_walk * np.sqrt(dt), (n, 3)), axis=0)
    ba = ba0 + np.cumsum(rng.normal(0, accel_random_walk * np.sqrt(dt), (n, 3)), axis=0)
    wm = (1 + sg) * w + bg + rng.normal(0, gyro_noise_density / np.sqrt(dt), (n, 3))
    am = (1 + sa) * f + ba + rng.normal(0, accel_noise_density / np.sqrt(dt), (n, 3))
    if gyro_limit_rad_s is not None:
        wm = np.clip(wm, -gyro_limit_rad_s, gyro_limit_rad_s)
    if accel_limit_m_s2 is not None:
        am = np.clip(am, -accel_limit_m_s2, accel_limit_m_s2)
    return ImuData(t_ns, wm, am, w, f, bg, ba, sg, sa)


@dataclass(frozen=True)
class InsData:
    """INS output: attitude of the IMU in the INS's own world (gravity-aligned, yaw offset)."""

    t_ns: I64
    quat_xyzw: F64
    gyro_rad_s: F64
    accel_m_s2: F64
    yaw_offset_rad: float


def simulate_ins(motion: Motion, t_ns: I64, rng: np.random.Generator, *, attitude_noise_rad: float,
                 yaw_drift_rad_s: float, gyro_noise_rad_s: float, accel_noise_m_s2: float) -> InsData:
    """An INS attitude solution: truth rotated by a fixed yaw offset, a random-walk heading drift
    and white attitude noise; rates and specific force with white noise."""
    t = t_ns / 1e9
    n = len(t)
    dt = float(np.median(np.diff(t))) if n > 1 else 1 / 53
    yaw0 = float(rng.uniform(-np.pi, np.pi))
    drift = np.cumsum(rng.normal(0, yaw_drift_rad_s * np.sqrt(dt), n))
    R_ins_world = Rotation.from_euler("z", (yaw0 + drift)[:, None])
    noise = Rotation.from_rotvec(rng.normal(0, attitude_noise_rad, (n, 3)))
    q = (R_ins_world * motion.rotation(t) * noise).as_quat()
    w = motion.gyro(t).reshape(n, 3) + rng.normal(0, gyro_noise_rad_s, (n, 3))
    f = motion.specific_force(t).reshape(n, 3) + rng.normal(0, accel_noise_m_s2, (n, 3))
    return InsData(t_ns, q, w, f, yaw0)


@dataclass(frozen=True)
class MocapData:
    """Motion-capture poses of the marker body in the mocap's y-up world."""

    t_ns: I64
    p_m: F64
    quat_xyzw: F64
    T_world_mocap: F64
    T_body_marker: F64


def simulate_mocap(motion: Motion, t_ns: I64, rng: np.random.Generator, *, jitter_m: float,
                   jitter_rad: float, T_body_marker: F64, origin_offset_m: F64) -> MocapData:
    """Mocap truth: ``T_mocap_marker = inv(T_world_mocap) T_world_body T_body_marker`` plus jitter.

    The mocap world is y-up (x, y up, z): ``R_world_mocap = R_ZUP_YUP``, its origin at
    ``origin_offset_m`` in the world.
    """
    t = t_ns / 1e9
    n = len(t)
    T_world_mocap = np.eye(4)
    T_world_mocap[:3, :3] = R_ZUP_YUP
    T_world_mocap[:3, 3] = origin_offset_m
    R_wb = motion.rotation(t)
    p_wb = motion.position(t).reshape(n, 3)
    p_w_marker = p_wb + R_wb.apply(T_body_marker[:3, 3])
    R_w_marker = R_wb * Rotation.from_matrix(T_body_marker[:3, :3])
    R_m_w = R_ZUP_YUP.T
    p = (p_w_marker - origin_offset_m) @ R_m_w.T + rng.normal(0, jitter_m, (n, 3))
    R = Rotation.from_matrix(R_m_w) * R_w_marker * Rotation.from_rotvec(rng.normal(0, jitter_rad, (n, 3)))
    return MocapData(t_ns, p, R.as_quat(), T_world_mocap, T_body_marker)


@dataclass(frozen=True)
class LaserData:
    """Planar scans: ``ranges_m`` (scans, beams; float32); ``inf`` where nothing is within range."""

    t_ns: I64
    angle_min_rad: float
    angle_increment_rad: float
    ranges_m: NDArray[np.float32]
    range_min_m: float
    range_max_m: float


def simulate_laser(motion: Motion, scene: SceneLike, t_ns: I64, rng: np.random.Generator, *,
                   T_body_laser: F64, beams: int, fov_rad: float, range_min_m: float, range_max_m: float,
                   range_noise_m: float) -> LaserData:
    """Ray-cast a 2D scanner in the laser frame's x-y plane (beam 0 at ``-fov/2``, counter-clockwise).

    Each scan is cast from the pose at its time stamp (the sweep's own motion is neglected).
    """
    t = t_ns / 1e9
    inc = fov_rad / (beams - 1)
    ang = -fov_rad / 2 + inc * np.arange(beams)
    d_laser = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1)
    R_wb = motion.rotation(t)
    p_wb = motion.position(t).reshape(len(t), 3)
    out = np.empty((len(t), beams), np.float32)  # float32: 4 bytes a beam for long recordings
    for k in range(len(t)):
        R_wl = R_wb[k].as_matrix() @ T_body_laser[:3, :3]
        o = p_wb[k] + R_wb[k].apply(T_body_laser[:3, 3])
        D = (d_laser @ R_wl.T).astype(np.float32)
        hit = scene.intersect(o, D, max_range_m=range_max_m)
        r = np.asarray(hit.t_m, float) + rng.normal(0, range_noise_m, beams)
        r[~np.isfinite(hit.t_m) | (hit.t_m > range_max_m) | (hit.t_m < range_min_m)] = np.inf
        out[k] = r
    return LaserData(t_ns, float(ang[0]), float(inc), out, range_min_m, range_max_m)


@dataclass(frozen=True)
class GpsData:
    """GPS fixes of the antenna: geodetic degrees / metres, the ENU truth, and the fix noise."""

    t_ns: I64
    latitude_deg: F64
    longitude_deg: F64
    altitude_m: F64
    enu_true_m: F64
    sigma_m: float
    origin_lla: tuple[float, float, float]


def enu_to_geodetic(enu_m: F64, origin_lla: tuple[float, float, float]) -> tuple[F64, F64, F64]:
    """WGS-84 latitude, longitude (degrees) and ellipsoidal altitude of local ENU points (pymap3d)."""
    import pymap3d

    lat0, lon0, h0 = origin_lla
    lat, lon, h = pymap3d.enu2geodetic(enu_m[:, 0], enu_m[:, 1], enu_m[:, 2], lat0, lon0, h0)
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def simulate_gps(motion: Motion, t_ns: I64, rng: np.random.Generator, *, T_body_antenna: F64,
                 sigma_m: float, vertical_factor: float, dropout_rate_hz: float, dropout_mean_s: float,
                 origin_lla: tuple[float, float, float]) -> GpsData:
    """Fixes of the antenna with correlated metre-level error and outages (fixes missing).

    The error is a first-order Gauss-Markov process (60 s correlation) of ``sigma_m`` horizontally
    and ``vertical_factor * sigma_m`` vertically; outages start at ``dropout_rate_hz`` and last an
    exponentially distributed time of mean ``dropout_mean_s``.
    """
    t = t_ns / 1e9
    n = len(t)
    p = motion.position(t).reshape(n, 3) + motion.rotation(t).apply(T_body_antenna[:3, 3])
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    tau = 60.0
    phi = np.exp(-dt / tau)
    err = np.empty((n, 3))
    sig = sigma_m * np.array([1.0, 1.0, vertical_factor])
    e = rng.normal(0, 1, 3) * sig * 0.7
    for k in range(n):
        e = phi * e + np.sqrt(1 - phi * phi) * rng.normal(0, 1, 3) * sig * 0.7
        err[k] = e
    err += rng.normal(0, 1, (n, 3)) * sig * 0.7  # white part
    keep = np.ones(n, bool)
    if dropout_rate_hz > 0 and n:
        t_out = 0.0
        while True:
            t_out += rng.exponential(1.0 / dropout_rate_hz)
            if t_out > t[-1]:
                break
            length = rng.exponential(dropout_mean_s)
            keep &= ~((t >= t_out) & (t < t_out + length))
            t_out += length
    meas = p + err
    lat, lon, h = enu_to_geodetic(meas[keep], origin_lla)
    return GpsData(t_ns[keep], lat, lon, h, p[keep], sigma_m, origin_lla)
