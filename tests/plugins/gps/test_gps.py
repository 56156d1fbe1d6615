"""gps: ENU round trips, gating (a 50 m jump), fix status, loss of fix, odometry-to-ENU alignment."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.core.node import NodeContext
from fusionkit.core.types import GpsFix, PoseEstimate
from fusionkit.errors import ConfigError
from fusionkit.plugins.gps.config import GpsConfig
from fusionkit.plugins.gps.geo import EnuFrame, align_odom_to_enu
from fusionkit.plugins.gps.node import GpsSource
from fusionkit.testing import check_node_contract

DATUM = EnuFrame(49.011, 8.4167, 112.0)  # Karlsruhe, where KITTI drove


def kitti_track(shared_data) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 00's GPS track (local level frame, m) and its times (ns), 1 Hz over 3.7 km."""
    d = np.loadtxt(shared_data("kitti_imu_gps_gtsam") / "KittiGps_converted.txt", delimiter=",", skiprows=1)
    return (d[:, 0] * 1e9).astype(np.int64), d[:, 1:4]


def fixes_from(t_ns, enu, sigma_m: float = 1.0, status=None) -> list[GpsFix]:
    lla = DATUM.to_geodetic(enu)
    cov = np.eye(3) * sigma_m**2
    st = np.zeros(len(t_ns), dtype=int) if status is None else status
    return [GpsFix(int(t), float(a), float(b), float(c), cov, int(s)) for t, (a, b, c), s in zip(t_ns, lla, st,
                                                                                               strict=True)]


def run(fixes, odom=(), **params):
    out: list[PoseEstimate] = []
    ctx = NodeContext("gps", lambda port, rec: out.append(rec))
    node = GpsSource("gps", GpsConfig(**params), ctx)
    merged = sorted([(f.t_ns, 1, "gps", f) for f in fixes] + [(o.t_ns, 0, "odom", o) for o in odom],
                    key=lambda x: (x[0], x[1]))
    for _, _, port, rec in merged:
        node.process(port, rec)
    node.close()
    return out, ctx.counters, node, ctx


def test_contract() -> None:
    check_node_contract(GpsSource)


def test_enu_round_trips_to_the_millimetre() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(-20_000, 20_000, (1000, 3)) * [1, 1, 0.02]
    assert np.abs(DATUM.from_geodetic(*DATUM.to_geodetic(p).T) - p).max() < 1e-3
    assert np.abs(DATUM.from_ecef(DATUM.to_ecef(p)) - p).max() < 1e-3
    # an ECEF datum gives the same frame
    other = EnuFrame.at_ecef(DATUM.to_ecef(np.zeros(3)))
    assert np.abs(other.from_geodetic(*DATUM.to_geodetic(p).T) - p).max() < 1e-3


def test_kitti_track_comes_out_as_it_went_in_and_a_50_m_jump_is_rejected(shared_data) -> None:
    t, enu = kitti_track(shared_data)
    enu_jump = enu.copy()
    k = 200
    enu_jump[k, 0] += 50.0  # one fix 50 m east of the track
    out, counters, _node, _ = run(fixes_from(t, enu_jump), datum_latitude_deg=DATUM.latitude_deg,
                                 datum_longitude_deg=DATUM.longitude_deg, datum_altitude_m=DATUM.altitude_m)
    assert counters.get("rejected_outliers") == 1
    assert len(out) == len(t) - 1 and t[k] not in {p.t_ns for p in out}
    got = np.array([p.p_m for p in out])
    assert np.abs(got - np.delete(enu, k, axis=0)).max() < 1e-3
    assert out[0].status == "position_only" and out[0].frame_id == "enu"
    assert np.allclose(out[0].covariance[:3, :3], np.eye(3))


def test_first_good_fix_is_the_datum_and_no_fix_status_is_ignored(shared_data) -> None:
    t, enu = kitti_track(shared_data)
    t, enu = t[:60], enu[:60]
    status = np.zeros(len(t), dtype=int)
    status[:3] = -1           # no fix yet
    status[30:33] = -1        # lost for 3 s
    out, counters, _, _ = run(fixes_from(t, enu, status=status))
    assert counters["no_fix"] == 6
    assert counters["fix_lost"] == 1
    assert len(out) == len(t) - 6
    keep = status >= 0
    assert np.abs(np.array([p.p_m for p in out]) - (enu[keep] - enu[3])).max() < 1e-3


def test_many_outliers_in_a_row_restart_the_track(shared_data) -> None:
    t, enu = kitti_track(shared_data)
    t, enu = t[:80], enu[:80].copy()
    enu[40:] += [300.0, 0.0, 0.0]  # the track really moved (e.g. the datum of a new session)
    out, counters, _, _ = run(fixes_from(t, enu), max_consecutive_rejections=5)
    assert counters["rejected_outliers"] == 5 and counters["track_restarts"] == 1
    assert len(out) == 75


def test_invalid_and_backwards_fixes_are_counted() -> None:
    good = fixes_from(np.arange(5) * 1_000_000_000, np.zeros((5, 3)))
    bad = [GpsFix(5_500_000_000, float("nan"), 8.0, 100.0), GpsFix(3_000_000_000, 49.0, 8.4, 100.0),
           GpsFix(6_000_000_000, 49.011, 8.4167, 112.0, np.full((3, 3), np.inf))]
    out, counters, _, _ = run(good + bad)
    assert counters["invalid_fixes"] == 2 and counters["time_backwards"] == 1
    assert len(out) == 5


def test_a_fix_without_covariance_gets_the_default() -> None:
    out, _, _, _ = run([GpsFix(0, 49.0, 8.4, 100.0)], default_sigma_horizontal_m=3.0, default_sigma_vertical_m=6.0)
    assert np.allclose(np.diag(out[0].covariance)[:3], [9.0, 9.0, 36.0])


def test_partial_datum_is_a_config_error() -> None:
    from fusionkit.core.config import validate_params

    with pytest.raises(ConfigError, match="datum_longitude_deg"):
        validate_params(GpsConfig, {"datum_latitude_deg": 49.0}, source="x.yaml", prefix=["nodes", "gps", "params"])


def test_alignment_recovers_the_odometry_heading(shared_data) -> None:
    t, enu = kitti_track(shared_data)
    t, enu = t[:120], enu[:120]
    yaw = 0.7
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    rng = np.random.default_rng(1)
    # odometry: the track in a frame turned by -yaw and shifted, with 0.3 m noise, at 10 Hz
    t_odom = np.arange(t[0], t[-1], 100_000_000)
    p_enu_odom = np.stack([np.interp(t_odom, t, enu[:, i]) for i in range(3)], axis=1)
    p_odom = (p_enu_odom - [5.0, -3.0, 0.0]) @ R + rng.normal(0, 0.3, p_enu_odom.shape)
    al = align_odom_to_enu(np.stack([np.interp(t, t_odom, p_odom[:, i]) for i in range(3)], axis=1), enu)
    assert al.yaw_rad == pytest.approx(yaw, abs=0.01)
    with pytest.raises(ValueError, match="spans"):
        align_odom_to_enu(p_odom[:3], enu[:3], min_travel_m=1000.0)
    odom = [PoseEstimate(int(tt), p, np.array([0, 0, 0, 1.0]), "odom") for tt, p in zip(t_odom, p_odom, strict=True)]
    _, counters, node, ctx = run(fixes_from(t, enu), odom=odom, datum_latitude_deg=DATUM.latitude_deg,
                                 datum_longitude_deg=DATUM.longitude_deg, datum_altitude_m=DATUM.altitude_m)
    assert counters["enu_alignments"] == 1
    assert node.alignment is not None and node.alignment.yaw_rad == pytest.approx(yaw, abs=0.05)
    T = ctx.tree.lookup("enu", "odom")
    assert np.allclose(T[:3, :3] @ p_odom[-1] + T[:3, 3], p_enu_odom[-1], atol=3.0)


def test_simulated_walk_fixes_pass_the_gate_and_injected_jumps_do_not() -> None:
    from fusionkit.sim.config import GpsSim
    from fusionkit.sim.patterns import make_motion
    from fusionkit.sim.sensors import sample_times_ns, simulate_gps

    c = GpsSim()
    m = make_motion("trail", "walk", seconds=120.0, still_s=2.0, seed=3)
    T_body_antenna = np.eye(4)
    T_body_antenna[:3, 3] = c.antenna_m
    gps = simulate_gps(m, sample_times_ns(120.0, c.rate_hz), np.random.default_rng(3), T_body_antenna=T_body_antenna,
                       sigma_m=c.sigma_m, vertical_factor=c.vertical_factor, dropout_rate_hz=c.dropout_rate_hz,
                       dropout_mean_s=c.dropout_mean_s, origin_lla=c.origin_lla)
    sig = c.sigma_m  # the simulator's 1-sigma horizontal error (correlated + white)
    cov = np.diag([sig**2, sig**2, (c.vertical_factor * sig) ** 2])
    lat, lon, alt = gps.latitude_deg.copy(), gps.longitude_deg.copy(), gps.altitude_m.copy()
    frame = EnuFrame(*c.origin_lla)
    jumps = [150, 300, 450]
    for k in jumps:  # 50 m north of where the receiver said it was
        e, n, u = frame.from_geodetic(lat[k], lon[k], alt[k])
        lat[k], lon[k], alt[k] = frame.to_geodetic(np.array([e, n + 50.0, u]))
    fixes = [GpsFix(int(t), float(a), float(b), float(h), cov) for t, a, b, h in zip(gps.t_ns, lat, lon, alt,
                                                                                  strict=True)]
    out, counters, _, _ = run(fixes, datum_latitude_deg=c.origin_lla[0], datum_longitude_deg=c.origin_lla[1],
                              datum_altitude_m=c.origin_lla[2])
    emitted = {p.t_ns for p in out}
    assert all(int(gps.t_ns[k]) not in emitted for k in jumps)
    assert counters["rejected_outliers"] <= len(jumps) + 0.01 * len(fixes)  # few honest fixes lost
    got = np.array([p.p_m for p in out])
    truth = np.array([gps.enu_true_m[i] for i, t in enumerate(gps.t_ns) if int(t) in emitted])
    assert np.sqrt(np.mean(np.sum((got - truth)[:, :2] ** 2, axis=1))) < 3 * sig


def test_real_husky_bag_fixes_pass_and_wheel_odometry_is_staked_to_enu(shared_data) -> None:
    # robot_localization's test1.bag: a Husky in a parking lot, NavSatFix at 2.5 Hz (SBAS) and wheel odometry
    from fusionkit.plugins.rosbag.config import RosbagConfig
    from fusionkit.plugins.rosbag.reader import RosbagReader

    bag = shared_data("robot_localization_bags") / "test1.bag"
    reader = RosbagReader(str(bag), RosbagConfig.model_validate(
        {"topics": {"fix": "/fix", "odom": "/husky_velocity_controller/odom"}}))
    fixes = list(reader.iter_stream("fix"))
    odom = list(reader.iter_stream("odom"))
    reader.close()
    assert len(fixes) == 989
    out, counters, node, ctx = run(fixes, odom=odom, align_min_travel_m=20.0)
    assert len(out) == len(fixes) and "rejected_outliers" not in counters  # a real receiver's honest track
    assert node.alignment is not None and node.alignment.rms_m < 3.0
    # the heading between odometry and ENU over the whole 395 s drive, fitted afterwards
    t_o = np.array([o.t_ns for o in odom])
    P = np.array([o.p_m for o in odom])
    t_f = np.array([p.t_ns for p in out])
    E = np.array([p.p_m for p in out])
    m = (t_f >= t_o[0]) & (t_f <= t_o[-1])
    full = align_odom_to_enu(np.stack([np.interp(t_f[m], t_o, P[:, i]) for i in range(3)], axis=1), E[m])
    assert abs(np.angle(np.exp(1j * (node.alignment.yaw_rad - full.yaw_rad)))) < np.radians(5.0)
    assert ctx.tree.has_frame("odom")
    # a stricter status requirement (GBAS) ignores every SBAS fix
    _, strict, _, _ = run(fixes, min_status=2)
    assert strict["no_fix"] == len(fixes)


def test_a_long_outage_loses_the_fix_and_the_track_restarts_where_it_comes_back() -> None:
    t = np.arange(40) * 1_000_000_000
    enu = np.zeros((40, 3))
    enu[:, 0] = np.arange(40) * 1.0  # walking east at 1 m/s
    t[20:] += 30_000_000_000         # 30 s without fixes (a tunnel) ...
    enu[20:, 0] += 200.0             # ... out of which the wearer comes 200 m further on
    out, counters, _, _ = run(fixes_from(t, enu), fix_timeout_s=10.0)
    assert counters["fix_lost"] == 1 and counters["track_restarts"] == 1
    assert "rejected_outliers" not in counters and len(out) == 40
