"""A simulated helmet-rig recording: exact truth, every sensor's data, and images rendered on demand.

Usage::

    from fusionkit.sim import simulate, write_euroc
    rec = simulate("room", "circle_in", seconds=20, seed=1)     # or simulate(config=sim_config(...))
    rec.imu.gyro_rad_s, rec.imu.accel_m_s2                        # (N, 3) at rec.imu.t_ns
    img = rec.image(0)                                            # 752 x 480 uint8, ray cast
    T = rec.T_world_body(rec.camera_t_ns[0])                      # exact 4x4 pose
    for r in rec.records("imu"): ...                              # fusionkit ImuSample records
    write_euroc(rec, "out/room_circle")                           # mav0/... + truth.tum

Frames (named as the EuRoC folders they are written to): ``world`` (z-up, gravity -z), ``base_link``
= the helmet IMU ``imu0``, ``cam0`` (optical frame), ``scan0`` (LIDAR), ``gps0`` (antenna), ``vicon0``
(mocap marker body; mocap world ``mocap``, y-up), ``ins0``; ``extrinsics[child]`` is ``T_base_link_child``.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_BODY_OPTICAL
from fusionkit.core.types import CameraFrame, GpsFix, ImuSample, LaserScan, PoseEstimate, Record
from fusionkit.errors import ConfigError, InputError
from fusionkit.io.calibration import Calibration, CameraModel, ImuNoise
from fusionkit.sim.camera import Exposure, Renderer, euroc_cam0, fisheye_cam0
from fusionkit.sim.config import SimConfig, sim_config
from fusionkit.sim.motion import Motion
from fusionkit.sim.patterns import make_motion
from fusionkit.sim.scene import RoomScene, TrailScene, room_scene, trail_scene
from fusionkit.sim.sensors import (
    GpsData,
    ImuData,
    InsData,
    LaserData,
    MocapData,
    sample_times_ns,
    simulate_gps,
    simulate_imu,
    simulate_ins,
    simulate_laser,
    simulate_mocap,
)

__all__ = ["STREAMS", "Recording", "simulate"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Stream name -> (record type name, frame id) of what a recording offers.
STREAMS: dict[str, tuple[str, str]] = {
    "imu": ("imu", "imu0"), "cam0": ("camera", "cam0"), "truth": ("pose", "base_link"),
    "ins": ("imu", "ins0"), "mocap": ("pose", "vicon0"), "scan": ("laser", "scan0"),
    "gps": ("gps", "gps0"),
}


def _se3(R: F64, p: F64 | tuple[float, ...]) -> F64:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


@dataclass
class Recording:
    """Everything one simulation produced.  Times are integer ns from ``config.start_time_ns``."""

    config: SimConfig
    motion: Motion
    scene: RoomScene | TrailScene
    camera: CameraModel
    extrinsics: dict[str, F64]
    imu: ImuData
    truth_t_ns: I64
    camera_t_ns: I64
    ins: InsData | None = None
    mocap: MocapData | None = None
    laser: LaserData | None = None
    gps: GpsData | None = None
    _renderer: Renderer | None = field(default=None, repr=False)

    # -- time and truth ---------------------------------------------------------------------------
    def t_s(self, t_ns: Any) -> Any:
        """Seconds since the start of the motion (the :class:`Motion` clock)."""
        return (np.asarray(t_ns, dtype=np.int64) - self.config.start_time_ns) / 1e9

    def T_world_body(self, t_ns: int) -> F64:
        """Exact pose of the body (IMU) in the world at ``t_ns``."""
        t = self.t_s(t_ns)
        return _se3(self.motion.rotation(t).as_matrix(), self.motion.position(t))

    def T_world_cam(self, t_ns: int) -> F64:
        """Exact pose of the camera optical frame in the world at ``t_ns``."""
        return self.T_world_body(t_ns) @ self.extrinsics["cam0"]

    def truth(self) -> tuple[I64, F64, F64, F64]:
        """Truth at ``truth_t_ns``: positions (N, 3), quaternions xyzw (N, 4), velocities (N, 3)."""
        t = self.t_s(self.truth_t_ns)
        return (self.truth_t_ns, self.motion.position(t), self.motion.rotation(t).as_quat(),
                self.motion.velocity(t))

    def calibration(self) -> Calibration:
        """The rig's calibration as the calibration readers give it: cam0, imu0 noise, extrinsics."""
        m = self.config.imu
        imu = ImuNoise("imu0", m.gyro_noise_density, m.gyro_random_walk, m.accel_noise_density,
                       m.accel_random_walk, m.rate_hz, self.extrinsics["imu0"])
        return Calibration({"cam0": self.camera}, {"imu0": imu},
                           [("base_link", child, T) for child, T in self.extrinsics.items()])

    def streams(self) -> list[str]:
        """Names of the streams this recording has (keys of :data:`STREAMS`)."""
        have = {"imu": True, "truth": True, "cam0": self.config.camera.enabled, "ins": self.ins is not None,
                "mocap": self.mocap is not None, "scan": self.laser is not None, "gps": self.gps is not None}
        return [k for k in STREAMS if have[k]]

    # -- images -------------------------------------------------------------------------------------
    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            c = self.config.camera
            ex = Exposure(c.exposure_s, c.blur_samples, c.noise_sigma, c.gain_variation, c.gain_period_s, c.glare,
                          supersample=c.supersample)
            light = (0.0, 0.0, self.scene.room.hi[2] - 0.1) if isinstance(self.scene, RoomScene) else None
            self._renderer = Renderer(self.scene, self.camera, ex, light)
        return self._renderer

    def image(self, i: int) -> NDArray[np.uint8]:
        """Camera frame ``i`` (deterministic: its noise is seeded by the seed and the index)."""
        if not 0 <= i < len(self.camera_t_ns):
            raise InputError(f"camera frame {i} out of range 0..{len(self.camera_t_ns) - 1}")
        t_ns = int(self.camera_t_ns[i])
        c = self.config.camera
        half = round(c.exposure_s / 2 * 1e9)
        T_end = self.T_world_cam(t_ns + half) if c.blur_samples > 1 and half > 0 else None
        rng = np.random.default_rng([self.config.seed, 7, i])
        return self.renderer.render(self.T_world_cam(t_ns), T_world_cam_end=T_end,
                                    t_s=float(self.t_s(t_ns)), rng=rng)

    def iter_images(self) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        for i, t in enumerate(self.camera_t_ns):
            yield int(t), self.image(i)

    # -- fusionkit records --------------------------------------------------------------------------
    def records(self, stream: str) -> Iterator[Record]:
        """The records of one stream, in time order (images rendered as they are reached)."""
        if stream not in self.streams():
            raise InputError(f"simulated recording has no stream {stream!r} (streams: {', '.join(self.streams())})")
        return getattr(self, f"_rec_{stream}")()

    def _rec_imu(self) -> Iterator[Record]:
        d = self.imu
        for k in range(len(d.t_ns)):
            yield ImuSample(int(d.t_ns[k]), d.gyro_rad_s[k], d.accel_m_s2[k], "imu0")

    def _rec_cam0(self) -> Iterator[Record]:
        for t, img in self.iter_images():
            yield CameraFrame(t, "cam0", img, "cam0")

    def _rec_truth(self) -> Iterator[Record]:
        t_ns, p, q, _ = self.truth()
        for k in range(len(t_ns)):
            yield PoseEstimate(int(t_ns[k]), p[k], q[k], "world", "base_link")

    def _rec_ins(self) -> Iterator[Record]:
        d = self.ins
        assert d is not None
        for k in range(len(d.t_ns)):
            yield ImuSample(int(d.t_ns[k]), d.gyro_rad_s[k], d.accel_m_s2[k], "ins0", d.quat_xyzw[k])

    def _rec_mocap(self) -> Iterator[Record]:
        d = self.mocap
        assert d is not None
        for k in range(len(d.t_ns)):
            yield PoseEstimate(int(d.t_ns[k]), d.p_m[k], d.quat_xyzw[k], "mocap", "vicon0")

    def _rec_scan(self) -> Iterator[Record]:
        d = self.laser
        assert d is not None
        for k in range(len(d.t_ns)):
            yield LaserScan(int(d.t_ns[k]), d.angle_min_rad, d.angle_increment_rad, d.ranges_m[k].astype(float),
                            d.range_min_m, d.range_max_m, "scan0")

    def _rec_gps(self) -> Iterator[Record]:
        d = self.gps
        assert d is not None
        s2 = d.sigma_m**2
        cov = np.diag([s2, s2, (self.config.gps.vertical_factor**2) * s2])
        for k in range(len(d.t_ns)):
            yield GpsFix(int(d.t_ns[k]), float(d.latitude_deg[k]), float(d.longitude_deg[k]),
                         float(d.altitude_m[k]), cov, 0, "gps0")


def helmet_extrinsics(cfg: SimConfig) -> dict[str, F64]:
    """``T_base_link_child`` of every sensor on the helmet."""
    c = cfg.camera
    R_cam = Rotation.from_euler("y", np.radians(c.pitch_down_deg)).as_matrix() @ R_BODY_OPTICAL
    # a small mounting misalignment, as a real rig has
    R_cam = Rotation.from_euler("xyz", [0.004, -0.003, 0.006]).as_matrix() @ R_cam
    R_laser = Rotation.from_euler("y", np.radians(cfg.lidar.tilt_deg)).as_matrix()
    return {
        "imu0": np.eye(4),
        "cam0": _se3(R_cam, c.translation_m),
        "scan0": _se3(R_laser, cfg.lidar.translation_m),
        "gps0": _se3(np.eye(3), cfg.gps.antenna_m),
        "vicon0": _se3(np.eye(3), cfg.mocap.marker_m),
        "ins0": np.eye(4),
    }


@functools.lru_cache(maxsize=4)
def _scene(scenario: str, seed: int, furniture: bool) -> RoomScene | TrailScene:
    return room_scene(seed, furniture=furniture) if scenario == "room" else trail_scene(seed)


def simulate(scenario: str | None = None, pattern: str | None = None, seconds: float | None = None,
             seed: int | None = None, *, mode: str | None = None, config: SimConfig | None = None,
             **settings: Any) -> Recording:
    """Simulate one recording.  Arguments override ``config`` (default :class:`SimConfig`);
    ``settings`` are further :class:`SimConfig` keys, dotted for sections (``**{"imu.rate_hz": 400}``).
    Bad values raise a one-line :class:`~fusionkit.errors.ConfigError`."""
    base = (config or SimConfig()).model_dump()
    over = {k: v for k, v in (("scenario", scenario), ("pattern", pattern), ("seconds", seconds),
                              ("seed", seed), ("mode", mode)) if v is not None}
    cfg = sim_config(**{**base, **over, **settings})
    if cfg.pattern == "trail" and cfg.scenario != "trail":
        raise ConfigError("simulate: pattern 'trail' walks 40 m and needs scenario 'trail', "
                          f"got scenario {cfg.scenario!r}")
    scene = _scene(cfg.scenario, cfg.seed, cfg.furniture)
    ground = scene.height if isinstance(scene, TrailScene) else None
    motion = make_motion(cfg.pattern, cfg.mode, seconds=cfg.seconds, still_s=cfg.still_s, seed=cfg.seed,
                         ground=ground)
    ext = helmet_extrinsics(cfg)
    c = cfg.camera
    make_cam = euroc_cam0 if c.model == "radtan" else fisheye_cam0
    camera = make_cam(c.width, c.height, c.rate_hz, ext["cam0"])
    t0 = cfg.start_time_ns

    def times(rate: float, span: float | None = None) -> I64:
        """Sample times on the motion clock (ns from the start of the motion)."""
        return sample_times_ns(cfg.seconds if span is None else span, rate)

    def rng(k: int) -> np.random.Generator:
        return np.random.default_rng([cfg.seed, k])

    m = cfg.imu
    imu = simulate_imu(motion, times(m.rate_hz), rng(1), gyro_noise_density=m.gyro_noise_density,
                       accel_noise_density=m.accel_noise_density, gyro_random_walk=m.gyro_random_walk,
                       accel_random_walk=m.accel_random_walk, gyro_turn_on_bias=m.gyro_turn_on_bias,
                       accel_turn_on_bias=m.accel_turn_on_bias, gyro_scale_error=m.gyro_scale_error,
                       accel_scale_error=m.accel_scale_error, gyro_limit_rad_s=m.gyro_limit_rad_s,
                       accel_limit_m_s2=m.accel_limit_m_s2)
    imu = _shift(imu, t0)
    rec = Recording(cfg, motion, scene, camera, ext, imu, t0 + times(cfg.truth_rate_hz),
                    t0 + times(c.rate_hz, max(cfg.seconds - c.exposure_s, 0.0)) if c.enabled
                    else np.zeros(0, np.int64))
    if cfg.ins.enabled:
        i = cfg.ins
        rec.ins = _shift(simulate_ins(motion, times(i.rate_hz), rng(2), attitude_noise_rad=i.attitude_noise_rad,
                                      yaw_drift_rad_s=i.yaw_drift_rad_s, gyro_noise_rad_s=i.gyro_noise_rad_s,
                                      accel_noise_m_s2=i.accel_noise_m_s2), t0)
    if cfg.mocap.enabled and cfg.scenario == "room":
        mc = cfg.mocap
        rec.mocap = _shift(simulate_mocap(motion, times(mc.rate_hz), rng(3), jitter_m=mc.jitter_m,
                                          jitter_rad=mc.jitter_rad, T_body_marker=ext["vicon0"],
                                          origin_offset_m=np.asarray(mc.origin_m)), t0)
    if cfg.lidar.enabled:
        li = cfg.lidar
        if li.range_max_m <= li.range_min_m:
            raise ConfigError(f"simulate: lidar.range_max_m {li.range_max_m!r} must exceed "
                              f"lidar.range_min_m {li.range_min_m!r}")
        rec.laser = _shift(simulate_laser(motion, scene, times(li.rate_hz), rng(4), T_body_laser=ext["scan0"],
                                          beams=li.beams, fov_rad=np.radians(li.fov_deg),
                                          range_min_m=li.range_min_m, range_max_m=li.range_max_m,
                                          range_noise_m=li.range_noise_m), t0)
    gps_on = cfg.gps.enabled if cfg.gps.enabled is not None else cfg.scenario == "trail"
    if gps_on:
        g = cfg.gps
        rec.gps = _shift(simulate_gps(motion, times(g.rate_hz), rng(5), T_body_antenna=ext["gps0"],
                                      sigma_m=g.sigma_m, vertical_factor=g.vertical_factor,
                                      dropout_rate_hz=g.dropout_rate_hz, dropout_mean_s=g.dropout_mean_s,
                                      origin_lla=g.origin_lla), t0)
    return rec


def _shift(data: Any, t0: int) -> Any:
    """The same sensor data with its times moved from the motion clock to the recording's clock."""
    import dataclasses

    return dataclasses.replace(data, t_ns=np.asarray(data.t_ns, dtype=np.int64) + t0)
