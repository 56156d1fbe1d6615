"""The simulator agrees with itself and with physics: IMU vs truth, renderer vs camera model, LIDAR vs walls."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.sim import GRAVITY_M_S2, simulate
from fusionkit.sim.camera import Exposure, Renderer
from fusionkit.sim.config import ImuSim
from fusionkit.sim.scene import Marker, room_scene

NO_CAMERA = {"camera.enabled": False, "lidar.enabled": False, "ins.enabled": False, "mocap.enabled": False}


def _ideal(**kw: object) -> dict[str, object]:
    return {"imu": ImuSim().noise_free().model_dump(), **NO_CAMERA, **kw}


def _integrate(t_ns: np.ndarray, gyro: np.ndarray, acc: np.ndarray, p0: np.ndarray, v0: np.ndarray,
               R0: Rotation) -> np.ndarray:
    """Strapdown integration: rotation by the mean rate over each step, trapezoidal velocity/position."""
    g = np.array([0.0, 0.0, -GRAVITY_M_S2])
    dt = np.diff(t_ns) / 1e9
    R = R0
    p, v = p0.copy(), v0.copy()
    out = [p.copy()]
    a_prev = R.apply(acc[0]) + g
    for k in range(len(dt)):
        R_next = R * Rotation.from_rotvec(0.5 * (gyro[k] + gyro[k + 1]) * dt[k])
        a_next = R_next.apply(acc[k + 1]) + g
        p = p + v * dt[k] + (2 * a_prev + a_next) / 6 * dt[k] ** 2
        v = v + 0.5 * (a_prev + a_next) * dt[k]
        R, a_prev = R_next, a_next
        out.append(p.copy())
    return np.array(out)


@pytest.mark.parametrize(("pattern", "mode", "rate"), [("circle_in", "walk", 200.0), ("erratic", "cart", 200.0),
                                                    ("square_cw", "walk", 400.0)])
def test_noise_free_imu_integrates_to_truth_within_1cm_over_10s(pattern: str, mode: str, rate: float) -> None:
    rec = simulate("room", pattern, seconds=10.0, seed=3, mode=mode, still_s=1.0,
                   **_ideal(**{"imu.rate_hz": rate}))
    t_ns = rec.imu.t_ns
    t = rec.t_s(t_ns)
    m = rec.motion
    p = _integrate(t_ns, rec.imu.gyro_rad_s, rec.imu.accel_m_s2, m.position(t[0]), m.velocity(t[0]),
                   m.rotation(t[0]))
    err = np.linalg.norm(p - m.position(t), axis=1)
    travelled = np.sum(np.linalg.norm(np.diff(m.position(t), axis=0), axis=1))
    assert travelled > 3.0  # the motion is real, not a body standing still
    assert err.max() < 0.01


def test_gravity_reads_9_81_at_rest() -> None:
    rec = simulate("room", "static", seconds=3.0, seed=0, mode="cart", **_ideal())
    norm = np.linalg.norm(rec.imu.accel_m_s2, axis=1)
    assert np.allclose(norm, 9.81, atol=1e-6)
    assert np.abs(rec.imu.gyro_rad_s).max() < 1e-9
    # the noisy IMU at rest: mean still ~g, white noise as the density says (sigma = nd * sqrt(rate))
    noisy = simulate("room", "static", seconds=3.0, seed=0, mode="cart", **NO_CAMERA)
    acc = noisy.imu.accel_m_s2
    assert abs(np.linalg.norm(acc.mean(axis=0)) - 9.81) < 0.3
    sigma = noisy.config.imu.gyro_noise_density * np.sqrt(noisy.config.imu.rate_hz)
    assert np.std(np.diff(noisy.imu.gyro_rad_s, axis=0)) / np.sqrt(2) == pytest.approx(sigma, rel=0.1)


def test_every_recording_starts_still() -> None:
    rec = simulate("room", "square_ccw", seconds=6.0, seed=2, still_s=2.0, **_ideal())
    t = rec.t_s(rec.imu.t_ns)
    still = t < 2.0
    assert np.abs(rec.imu.gyro_rad_s[still]).max() < 1e-6
    assert np.linalg.norm(rec.motion.velocity(t[still]), axis=1).max() < 1e-6
    assert np.linalg.norm(rec.motion.velocity(t[~still][-10:]), axis=1).min() > 0.3


@pytest.mark.parametrize(("supersample", "max_px", "median_px"), [(1, 1.0, 0.5), (3, 0.3, 0.15)])
def test_checkerboard_corners_land_where_the_camera_model_projects_them(supersample: int, max_px: float,
                                                                          median_px: float) -> None:
    """One ray per pixel aliases hard edges (error up to half a pixel); 3 x 3 rays per pixel resolve them."""
    rec = simulate("room", "static", seconds=1.0, seed=0, mode="cart", **NO_CAMERA)
    t_ns = int(rec.truth_t_ns[0])
    T_wc = rec.T_world_cam(t_ns)
    cols, rows, sq = 7, 6, 0.12
    # on the +x wall (surface 1: u = y, v = z) around where the camera looks
    p_wall = T_wc[:3, 3] + T_wc[:3, 2] * ((4.0 - T_wc[0, 3]) / T_wc[0, 2])
    marker = Marker(1, (p_wall[1] - cols * sq / 2 + 0.2, p_wall[2] - rows * sq / 2 - 0.1), (cols, rows), sq)
    scene = room_scene(0, markers=[marker])
    cam = rec.camera
    ex = Exposure(noise_sigma=0.0, blur_samples=1, vignetting=0.0, supersample=supersample)
    img = Renderer(scene, cam, ex).render(T_wc)
    found, corners = cv2.findChessboardCornersSB(img, (cols - 1, rows - 1))
    assert found
    detected = corners.reshape(-1, 2)
    X_world = scene.surface_point(1, marker.inner_corners_uv())
    X_cam = (X_world - T_wc[:3, 3]) @ T_wc[:3, :3]
    expected = cam.project(X_cam)  # OpenCV's projection, independent of the renderer's own model
    d = np.linalg.norm(detected[:, None, :] - expected[None, :, :], axis=2)
    assert len(expected) == len(detected) == (cols - 1) * (rows - 1)
    assert d.min(axis=1).max() < max_px
    nearest = expected[d.argmin(axis=1)]
    assert np.abs((detected - nearest).mean(axis=0)).max() < 0.25  # no systematic half-pixel shift
    assert np.median(d.min(axis=1)) < median_px


def test_every_ray_hit_projects_back_to_its_pixel() -> None:
    rec = simulate("room", "circle_out", seconds=6.0, seed=1, **{**NO_CAMERA, "camera.width": 188,
                                                                   "camera.height": 120})
    r = rec.renderer
    T_wc = rec.T_world_cam(int(rec.truth_t_ns[0]) + 4_500_000_000)
    hit, D = r.geometry(T_wc)
    X = T_wc[:3, 3] + hit.t_m[:, None].astype(float) * D.astype(float)
    uv = rec.camera.project((X - T_wc[:3, 3]) @ T_wc[:3, :3])
    w, h = rec.camera.width, rec.camera.height
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), axis=-1).reshape(-1, 2)
    assert np.abs(uv - grid).max() < 0.05
    assert len(set(hit.surface.tolist())) >= 3  # walls, floor or furniture: several surfaces in view


def test_lidar_range_to_known_walls_matches_geometry() -> None:
    rec = simulate("room", "static", seconds=1.0, seed=0, mode="cart",
                   **{**_ideal(), "lidar.enabled": True, "lidar.range_noise_m": 0.0})
    scan = rec.laser
    assert scan is not None
    assert scan.ranges_m.shape[1] == 1081
    T_wl = rec.T_world_body(int(scan.t_ns[0])) @ rec.extrinsics["scan0"]
    x, y = T_wl[0, 3], T_wl[1, 3]
    ang = scan.angle_min_rad + scan.angle_increment_rad * np.arange(1081)
    r = scan.ranges_m[0]
    assert np.degrees(ang[-1] - ang[0]) == pytest.approx(270.0)
    assert r[np.argmin(np.abs(ang))] == pytest.approx(4.0 - x, abs=1e-4)          # +x wall
    assert r[np.argmin(np.abs(ang - np.pi / 2))] == pytest.approx(4.0 - y, abs=1e-4)  # +y wall
    # -y: the 1.8 m shelf stands in front of the wall there (its face at y = -3.4)
    assert r[np.argmin(np.abs(ang + np.pi / 2))] == pytest.approx(3.4 + y, abs=1e-4)
    # a beam at 30 degrees meets the +x wall at (4 - x) / cos(30)
    assert r[np.argmin(np.abs(ang - np.radians(30)))] == pytest.approx((4.0 - x) / np.cos(np.radians(30)),
                                                                       abs=1e-3)


def _reference_room_hits(scene: object, o: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brute force in float64: every face plane of every box, the nearest hit inside its face."""
    best_t = np.full(len(D), np.inf)
    best_s = np.full(len(D), -1)
    for k, box in enumerate(scene.boxes):  # type: ignore[attr-defined]
        lo, hi = np.asarray(box.lo), np.asarray(box.hi)
        for axis in range(3):
            for side, plane in enumerate((lo[axis], hi[axis])):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (plane - o[axis]) / D[:, axis]
                p = o + t[:, None] * D
                others = [a for a in range(3) if a != axis]
                inside = np.all([(p[:, a] >= lo[a] - 1e-9) & (p[:, a] <= hi[a] + 1e-9) for a in others], axis=0)
                ok = inside & (t > 1e-9) & (t < best_t)
                best_t[ok] = t[ok]
                best_s[ok] = 6 * k + 2 * axis + side
    return best_t, best_s


def test_ray_casting_with_view_culling_equals_brute_force() -> None:
    scene = room_scene(0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        o = rng.uniform([-2.5, -2.5, 0.8], [2.5, 2.5, 2.2])
        axis = Rotation.from_rotvec(rng.normal(0, 1.5, 3))
        # a camera-like bundle (60 degree cone) and a full sphere of rays (as a LIDAR fan would reach)
        cone = axis.apply(np.column_stack([rng.uniform(-0.6, 0.6, (20000, 2)), np.ones(20000)]))
        sphere = rng.normal(size=(20000, 3))
        for D in (cone, sphere):
            D = D / np.linalg.norm(D, axis=1, keepdims=True)
            hit = scene.intersect(o, D.astype(np.float32))
            t_ref, s_ref = _reference_room_hits(scene, o, D)
            same = hit.surface == s_ref
            assert same.mean() > 0.999  # only rays grazing an edge may differ
            assert np.allclose(hit.t_m[same], t_ref[same], rtol=1e-4, atol=1e-4)
