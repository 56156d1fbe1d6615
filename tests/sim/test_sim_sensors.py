"""Sensor and motion models do what the study's hard cases need: saturation, free fall, gait, GPS, fisheye."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import R_ZUP_YUP
from fusionkit.sim import simulate
from fusionkit.sim.camera import fisheye_cam0, project_points, unproject_pixels

QUIET = {"camera.enabled": False, "lidar.enabled": False}


def test_fast_head_turns_exceed_10_rad_s_and_the_gyro_saturates_at_its_limit() -> None:
    rec = simulate("room", "head_turns", seconds=8.0, seed=1, **QUIET)
    true = np.abs(rec.imu.gyro_true_rad_s).max()
    meas = np.abs(rec.imu.gyro_rad_s)
    assert true > 10.0
    assert meas.max() == pytest.approx(8.5)
    assert (meas >= 8.5).sum() > 5  # clipped for a while, not just one sample
    wide = simulate("room", "head_turns", seconds=8.0, seed=1, **QUIET, **{"imu.gyro_limit_rad_s": 20.0})
    assert np.abs(wide.imu.gyro_rad_s).max() > 10.0


def test_jumping_has_free_fall_and_landing_impacts() -> None:
    rec = simulate("room", "jumping", seconds=6.0, seed=0, **QUIET)
    f = np.linalg.norm(rec.imu.accel_true_m_s2, axis=1)
    assert f.min() < 0.05        # ballistic flight: the accelerometer reads about nothing
    assert f.max() > 2 * 9.81    # push-off / landing
    z = rec.motion.position(rec.t_s(rec.imu.t_ns))[:, 2]
    assert z.max() - z[0] == pytest.approx(0.25, abs=0.02)


def test_walking_bobs_at_the_step_frequency() -> None:
    rec = simulate("room", "circle_out", seconds=20.0, seed=2, **QUIET, **{"imu.rate_hz": 200.0})
    t = rec.t_s(rec.imu.t_ns)
    az = rec.imu.accel_true_m_s2[:, 2][t > 6.0]
    spec = np.abs(np.fft.rfft(az - az.mean()))
    freq = np.fft.rfftfreq(len(az), 1 / 200.0)
    assert freq[np.argmax(spec[freq > 0.5]) + np.sum(freq <= 0.5)] == pytest.approx(1.8, abs=0.1)
    cart = simulate("room", "circle_out", seconds=20.0, seed=2, mode="cart", **QUIET)
    z = cart.motion.position(cart.t_s(cart.imu.t_ns))[:, 2]
    assert np.ptp(z) < 0.01  # a cart has no gait bob (only millimetre jolts)


@pytest.mark.parametrize(("pattern", "radius"), [("circle_in", 2.1), ("square_ccw", None)])
def test_patterns_have_the_study_sizes(pattern: str, radius: float | None) -> None:
    rec = simulate("room", pattern, seconds=30.0, seed=0, mode="cart", **QUIET)
    p = rec.motion.position(rec.t_s(rec.truth_t_ns))[:, :2]
    if radius is not None:
        moving = np.linalg.norm(p, axis=1)
        assert np.allclose(moving, radius, atol=0.01)
        yaw = rec.motion.rotation(rec.t_s(rec.truth_t_ns)).as_euler("ZYX")[:, 0]
        to_centre = np.arctan2(-p[:, 1], -p[:, 0])
        assert np.abs(np.angle(np.exp(1j * (yaw - to_centre)))).max() < 0.05  # facing in
    else:
        assert np.ptp(p[:, 0]) == pytest.approx(4.2, abs=0.01)
        assert np.ptp(p[:, 1]) == pytest.approx(4.2, abs=0.01)


def test_mocap_is_the_truth_in_a_y_up_world() -> None:
    rec = simulate("room", "erratic", seconds=4.0, seed=3, **QUIET,
                   **{"mocap.jitter_m": 0.0, "mocap.jitter_rad": 0.0})
    mc = rec.mocap
    assert mc is not None
    k = len(mc.t_ns) // 2
    T_wb = rec.T_world_body(int(mc.t_ns[k]))
    T_mm = np.eye(4)
    T_mm[:3, :3] = Rotation.from_quat(mc.quat_xyzw[k]).as_matrix()
    T_mm[:3, 3] = mc.p_m[k]
    assert np.allclose(mc.T_world_mocap @ T_mm, T_wb @ rec.extrinsics["vicon0"], atol=1e-9)
    # y is up in the mocap world: the head is ~1.75 m high along y
    assert mc.p_m[:, 1].mean() == pytest.approx(1.75 + 0.12, abs=0.1)
    assert np.allclose(R_ZUP_YUP @ np.array([0, 1.0, 0]), [0, 0, 1.0])


def test_ins_attitude_follows_truth_up_to_a_heading_offset() -> None:
    rec = simulate("room", "rotation", seconds=10.0, seed=4, **QUIET)
    ins = rec.ins
    assert ins is not None
    assert np.median(np.diff(ins.t_ns)) == pytest.approx(1e9 / 53, abs=1)
    R_true = rec.motion.rotation(rec.t_s(ins.t_ns))
    tilt_true = R_true.apply([0, 0, 1.0], inverse=True)
    tilt_ins = Rotation.from_quat(ins.quat_xyzw).apply([0, 0, 1.0], inverse=True)
    assert np.degrees(np.arccos(np.clip(np.sum(tilt_true * tilt_ins, axis=1), -1, 1))).max() < 1.0


def test_trail_gps_is_metre_level_with_dropouts_and_tracks_the_antenna() -> None:
    import pymap3d

    rec = simulate("trail", "trail", seconds=120.0, seed=5, **QUIET,
                   **{"gps.dropout_rate_hz": 0.05, "gps.rate_hz": 5.0})
    g = rec.gps
    assert g is not None and rec.mocap is None  # no mocap outdoors
    expected = 120 * 5 + 1
    assert 0.5 * expected < len(g.t_ns) < expected  # some fixes are missing
    gaps = np.diff(g.t_ns) / 1e9
    assert gaps.max() > 1.0
    e, n, u = pymap3d.geodetic2enu(g.latitude_deg, g.longitude_deg, g.altitude_m, *g.origin_lla)
    err = np.stack([e, n, u], axis=1) - g.enu_true_m
    horiz = np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)) / 2)
    assert 0.5 < horiz < 5.0
    walked = np.ptp(g.enu_true_m[:, 0])
    assert walked > 30.0


def test_trail_ground_hits_lie_on_the_height_field() -> None:
    rec = simulate("trail", "trail", seconds=4.0, seed=0, **QUIET)
    scene = rec.scene
    T_wc = rec.T_world_cam(int(rec.truth_t_ns[-1]))
    cam = rec.camera
    rays = unproject_pixels(cam, np.array([[u, v] for u in range(0, 752, 50) for v in range(300, 480, 30)]))
    D = (rays @ T_wc[:3, :3].T).astype(np.float32)
    hit = scene.intersect(T_wc[:3, 3], D)
    ground = hit.surface == 0
    assert ground.sum() > 20
    X = T_wc[:3, 3] + hit.t_m[ground, None].astype(float) * D[ground].astype(float)
    assert np.abs(X[:, 2] - scene.height(X[:, 0], X[:, 1])).max() < 2e-3  # float32 rays: mm


def test_fisheye_model_inverts_exactly_and_renders() -> None:
    cam = fisheye_cam0(188, 120)
    uv = np.array([[0.0, 0.0], [187.0, 119.0], [94.0, 60.0], [10.0, 100.0]])
    assert np.abs(project_points(cam, unproject_pixels(cam, uv)) - uv).max() < 1e-6
    assert np.abs(cam.project(unproject_pixels(cam, uv)) - uv).max() < 1e-6  # OpenCV agrees
    rec = simulate("room", "static", seconds=1.0, seed=0, **{"lidar.enabled": False, "camera.model": "fisheye",
                                                              "camera.width": 188, "camera.height": 120})
    img = rec.image(0)
    assert img.shape == (120, 188) and img.std() > 20


def test_exposure_swing_and_glare_change_the_image() -> None:
    base = {"lidar.enabled": False, "camera.width": 188, "camera.height": 120, "camera.noise_sigma": 0.0}
    steady = simulate("room", "static", seconds=4.0, seed=0, mode="cart", **base)
    swing = simulate("room", "static", seconds=4.0, seed=0, mode="cart",
                     **base, **{"camera.gain_variation": 0.4, "camera.gain_period_s": 4.0})
    m_steady = [float(steady.image(i).mean()) for i in (0, 20, 60)]
    m_swing = [float(swing.image(i).mean()) for i in (0, 20, 60)]
    assert max(m_steady) - min(m_steady) < 0.5                    # nothing moves, nothing changes
    assert m_swing[1] > 1.25 * m_steady[1]                        # a quarter period in: 40 % brighter
    assert m_swing[2] < 0.8 * m_steady[2]                         # three quarters: darker
    up = {**base, "camera.pitch_down_deg": -80.0}                 # looking at the ceiling light
    plain = simulate("room", "static", seconds=1.0, seed=0, mode="cart", **up)
    glare = simulate("room", "static", seconds=1.0, seed=0, mode="cart", **up, **{"camera.glare": 0.5})
    assert glare.image(0).mean() > plain.image(0).mean() + 20


def test_tilted_lidar_sees_the_floor_ahead() -> None:
    rec = simulate("room", "static", seconds=1.0, seed=0, mode="cart",
                   **{**QUIET, "lidar.enabled": True, "lidar.tilt_deg": 30.0, "lidar.range_noise_m": 0.0})
    scan = rec.laser
    assert scan is not None
    T_wl = rec.T_world_body(int(scan.t_ns[0])) @ rec.extrinsics["scan0"]
    ahead = scan.ranges_m[0][len(scan.ranges_m[0]) // 2]             # the beam straight ahead
    assert ahead == pytest.approx(T_wl[2, 3] / np.sin(np.radians(30.0)), abs=1e-4)


def test_trunk_casting_paths_agree() -> None:
    from fusionkit.sim.scene import trail_scene

    scene = trail_scene(0)
    rng = np.random.default_rng(1)
    D = rng.normal(size=(3000, 3))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    o = np.array([10.0, 0.3, 1.8])
    few = scene.intersect(o, D.astype(np.float32))                        # every ray against every trunk
    many = scene.intersect(o, np.tile(D, (700, 1)).astype(np.float32))    # azimuth-sorted slices
    assert (few.surface > 0).sum() > 100
    assert np.array_equal(few.surface, many.surface[:3000])
    assert np.allclose(np.nan_to_num(few.t_m, posinf=0), np.nan_to_num(many.t_m[:3000], posinf=0), atol=1e-5)


def test_imu_settings_are_exactly_the_imu_model_arguments() -> None:
    """Other packages' tests call ``simulate_imu(motion, t_ns, rng, **ImuSim().model_dump(exclude={"rate_hz"}))``."""
    from fusionkit.sim.config import ImuSim
    from fusionkit.sim.patterns import make_motion
    from fusionkit.sim.sensors import sample_times_ns, simulate_imu

    m = make_motion("linear", "walk", seconds=2.0, still_s=1.0, seed=0)
    imu = simulate_imu(m, sample_times_ns(2.0, 200.0), np.random.default_rng(0),
                       **ImuSim().model_dump(exclude={"rate_hz"}))
    assert imu.gyro_rad_s.shape == (401, 3)
