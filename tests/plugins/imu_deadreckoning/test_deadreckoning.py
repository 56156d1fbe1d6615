"""imu_deadreckoning: simulated drift with and without ZUPT, the EuRoC attitude, bad input, controls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, ResetCommand, TwistEstimate, VelocitySync
from fusionkit.errors import InputError
from fusionkit.plugins.imu_deadreckoning.config import DeadReckoningConfig
from fusionkit.plugins.imu_deadreckoning.node import ImuDeadReckoning
from fusionkit.plugins.imu_deadreckoning.quat import qcumprod, qexp, qmul, qrotate, yaw_of
from fusionkit.sim.config import ImuSim
from fusionkit.sim.motion import helmet_walk
from fusionkit.sim.patterns import make_motion
from fusionkit.sim.sensors import sample_times_ns, simulate_imu
from fusionkit.testing import check_node_contract

RATE_HZ = 200.0
# An ADIS16448-class IMU (EuRoC's): white noise densities, and turn-on biases the calibration must remove
GYRO_ND, ACCEL_ND = 1.7e-4, 2.0e-3
GYRO_BIAS = np.array([2e-3, -1e-3, 1.5e-3])
ACCEL_BIAS = np.array([4e-3, -3e-3, 2e-2])


def sim_imu(seconds: float, still_s: float, *, seed: int = 0, noise: bool = True):
    m = helmet_walk(seconds, still_s=still_s, seed=seed)
    t = np.arange(int(seconds * RATE_HZ) + 1) / RATE_HZ
    g, f = m.gyro(t), m.specific_force(t)
    if noise:
        rng = np.random.default_rng(seed + 100)
        g = g + rng.normal(0, GYRO_ND * np.sqrt(RATE_HZ), g.shape) + GYRO_BIAS
        f = f + rng.normal(0, ACCEL_ND * np.sqrt(RATE_HZ), f.shape) + ACCEL_BIAS
    t_ns = np.round(t * 1e9).astype(np.int64)
    return m, t_ns, g, f


def study_pattern(pattern: str, seconds: float, *, seed: int = 0, still_s: float = 2.0, **imu_overrides):
    """A motion pattern of the 2016 study (issue 'Simulator'), worn while walking, with the
    simulator's default IMU errors (noise, bias random walk, turn-on biases, scale, saturation)."""
    m = make_motion(pattern, "walk", seconds=seconds, still_s=still_s, seed=seed)
    c = ImuSim(**imu_overrides)
    t_ns = sample_times_ns(seconds, c.rate_hz)
    imu = simulate_imu(m, t_ns, np.random.default_rng(seed), **c.model_dump(exclude={"rate_hz"}))
    return m, t_ns, imu.gyro_rad_s, imu.accel_m_s2


def run_node(t_ns, g, f, q=None, controls=(), **params):
    out: dict[str, list] = {"pose": [], "twist": []}
    ctx = NodeContext("dr", lambda port, rec: out[port].append(rec))
    node = ImuDeadReckoning("dr", DeadReckoningConfig(**params), ctx)
    controls = sorted(controls, key=lambda c: c.t_ns)
    ci = 0
    for k in range(len(t_ns)):
        while ci < len(controls) and controls[ci].t_ns <= t_ns[k]:
            node.process("control", controls[ci])
            ci += 1
        node.process("imu", ImuSample(int(t_ns[k]), g[k], f[k], "imu", None if q is None else q[k]))
    node.close()
    return out["pose"], out["twist"], ctx.counters


def drift(m, poses: list[PoseEstimate]) -> tuple[np.ndarray, np.ndarray]:
    """Position error over time, the estimate turned to the truth's initial heading (dead reckoning
    starts with yaw 0; a pattern may start facing elsewhere) about the common origin."""
    ok = [p for p in poses if p.status == "ok"]
    ts = np.array([p.t_ns for p in ok]) / 1e9
    est = np.array([p.p_m for p in ok])
    yaw0 = float(m.rotation(0.0).as_euler("ZYX")[0]) - float(yaw_of(ok[0].quat_xyzw))
    est = Rotation.from_euler("z", yaw0).apply(est)
    truth = m.position(ts) - m.position(0.0)
    return ts, np.linalg.norm(est - truth, axis=1)


# -- helpers --------------------------------------------------------------------------------------


def test_quaternion_helpers_match_scipy() -> None:
    a, b = Rotation.random(50, random_state=1), Rotation.random(50, random_state=2)
    assert np.allclose(Rotation.from_quat(qmul(a.as_quat(), b.as_quat())).as_matrix(), (a * b).as_matrix())
    rv = np.random.default_rng(0).normal(size=(50, 3))
    rv[:25] *= 1e-9  # tiny angles too
    assert np.allclose(Rotation.from_quat(qexp(rv)).as_rotvec(), rv, atol=1e-15)
    v = np.random.default_rng(1).normal(size=(50, 3))
    assert np.allclose(qrotate(a.as_quat(), v), a.apply(v))
    prod = a[0]
    for k in range(1, 50):
        prod = prod * a[k]
    assert np.allclose(Rotation.from_quat(qcumprod(a.as_quat())[-1]).as_matrix(), prod.as_matrix())
    assert np.allclose(yaw_of(a.as_quat()), a.as_euler("ZYX")[:, 0])


def test_contract() -> None:
    check_node_contract(ImuDeadReckoning)


def test_demo_pipeline_still_validates(fk_pipeline) -> None:
    import fusionkit

    text = (Path(fusionkit.__file__).parent / "data" / "demo.yaml").read_text()
    graph = fk_pipeline(text)
    assert graph.node("dr").config.output_decimation == 10


# -- simulated drift ------------------------------------------------------------------------------


def test_standing_still_30_s_drifts_under_5_cm_with_zupt_and_more_without() -> None:
    m, t_ns, g, f = sim_imu(32.0, still_s=40.0)  # a 2 s start, then 30 s more standing still
    poses, _, counters = run_node(t_ns, g, f)
    _, err = drift(m, poses)
    assert err.max() <= 0.05
    assert counters["zupt_samples"] > 0.9 * len(t_ns) - 400
    poses, _, _ = run_node(t_ns, g, f, zupt=False, rebias_while_still=False)
    _, err_free = drift(m, poses)
    assert err_free[-1] > 0.05  # the test could fail: plain integration does drift


def test_simulator_standing_30_s_with_head_turns_drifts_under_5_cm() -> None:
    # 'static' while walking: postural sway and a slow look-around (about 0.2 rad/s) after a 2 s start
    m, t_ns, g, f = study_pattern("static", 32.0)
    poses, _, counters = run_node(t_ns, g, f)
    _, err = drift(m, poses)
    assert err.max() <= 0.05
    assert counters["zupt_samples"] > 0.9 * (len(t_ns) - 100)
    _, err_free = drift(m, run_node(t_ns, g, f, zupt=False, rebias_while_still=False)[0])
    assert err_free.max() > 1.0


def test_simulator_rotating_in_place_drifts_less_than_the_study() -> None:
    # the study: 0.6 m in 25 s rotating in place
    finals = []
    for seed in range(3):
        m, t_ns, g, f = study_pattern("rotation", 27.0, seed=seed)
        finals.append(drift(m, run_node(t_ns, g, f)[0])[1][-1])
    assert np.mean(finals) < 0.6


def test_simulator_head_turns_saturate_the_gyro_and_are_counted() -> None:
    _m, t_ns, g, f = study_pattern("head_turns", 12.0)  # peaks above 10 rad/s, the gyro clips at 8.5
    assert np.abs(g).max() == pytest.approx(8.5)
    _, _, counters = run_node(t_ns, g, f, gyro_range_rad_s=8.5)
    assert counters["gyro_saturated"] > 0


def test_walk_25_s_drifts_less_than_the_study() -> None:
    m, t_ns, g, f = sim_imu(27.0, still_s=2.0)
    poses, twists, _ = run_node(t_ns, g, f)
    _ts, err = drift(m, poses)
    # the 2016 study: 5.8 m in 25 s of back-and-forth motion
    assert err[-1] < 5.8
    # velocities come with the poses, at the same times
    assert [tw.t_ns for tw in twists] == [p.t_ns for p in poses if p.status == "ok"]
    assert isinstance(twists[-1], TwistEstimate)


def test_exact_imu_walk_is_integrated_to_the_millimetre_without_corrections() -> None:
    m, t_ns, g, f = sim_imu(12.0, still_s=1.0, noise=False)
    poses, _, _ = run_node(t_ns, g, f, **PLAIN)
    _, err = drift(m, poses)
    assert err.max() < 1e-3


def test_position_covariance_grows_without_zupt_and_is_symmetric() -> None:
    _m, t_ns, g, f = sim_imu(8.0, still_s=1.0)
    poses, _, _ = run_node(t_ns, g, f, zupt=False)
    ok = [p for p in poses if p.status == "ok"]
    var = [np.trace(p.covariance[:3, :3]) for p in ok]
    assert var[-1] > var[len(var) // 2] > var[0]
    C = ok[-1].covariance
    assert np.allclose(C, C.T) and np.linalg.eigvalsh(C).min() > -1e-12


# -- real data: EuRoC V1_01 ------------------------------------------------------------------------


def test_euroc_v101_roll_pitch_within_1_5_deg_rms(shared_data) -> None:
    root = shared_data("euroc_v101_micro")
    imu = np.loadtxt(root / "mav0/imu0/data.csv", delimiter=",", comments="#")
    gt = np.loadtxt(root / "groundtruth_openvins/V1_01_easy.csv", delimiter=",", comments="#")
    # configs/imu_only.yaml's settings: 4 s calibration, rotor vibration tolerated as "still", a 10 s
    # tilt time constant (a MAV's accelerations average out; a walker's turns do not)
    poses, _, _ = run_node(imu[:, 0].astype(np.int64), imu[:, 1:4], imu[:, 4:7],
                           init_static_samples=800, still_accel_std_m_s2=0.4, tilt_time_constant_s=10.0)
    ok = [p for p in poses if p.status == "ok"]
    t = np.array([p.t_ns for p in ok])
    j = np.clip(np.searchsorted(gt[:, 0], t), 1, len(gt) - 1)
    j = np.where(np.abs(gt[j - 1, 0] - t) < np.abs(gt[j, 0] - t), j - 1, j)
    sel = np.abs(gt[j, 0] - t) < 5e6  # truth is at 20 Hz: compare where a truth state is within 5 ms
    R_true = Rotation.from_quat(gt[j[sel]][:, [5, 6, 7, 4]])
    R_est = Rotation.from_quat(np.array([p.quat_xyzw for p in ok])[sel])
    # tilt error: angle between the true and estimated up direction in the body frame (roll and pitch
    # together; the IMU's x axis points up on the MAV, so Euler roll/pitch would be near gimbal lock)
    up_t, up_e = R_true.inv().apply([0, 0, 1]), R_est.inv().apply([0, 0, 1])
    tilt_deg = np.degrees(np.arccos(np.clip((up_t * up_e).sum(axis=1), -1, 1)))
    assert len(tilt_deg) > 1500
    assert np.sqrt(np.mean(tilt_deg**2)) < 1.5
    M = R_est * R_true.inv()
    yaw_drift_deg = np.degrees((M[0].inv() * M).as_rotvec()[:, 2])
    assert abs(yaw_drift_deg[-1]) < 20.0  # reported in the note; a loose sanity bound here


# -- bad input ------------------------------------------------------------------------------------


def _still(n: int = 600, seed: int = 0):
    rng = np.random.default_rng(seed)
    t_ns = (np.arange(n) * 5_000_000).astype(np.int64)
    g = rng.normal(0, 2e-3, (n, 3))
    f = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 2e-2, (n, 3))
    return t_ns, g, f


def test_nonfinite_repeated_backwards_and_gaps_are_counted_and_skipped() -> None:
    t_ns, g, f = _still()
    g[300] = np.nan
    f[301, 2] = np.inf
    t_ns = t_ns.copy()
    t_ns[400] = t_ns[399]            # repeated
    t_ns[450] = t_ns[449] - 1000     # backwards
    t_ns[500:] += 500_000_000        # a 0.5 s gap
    poses, _, counters = run_node(t_ns, g, f)
    assert counters["nonfinite_samples"] == 2
    assert counters["repeated_samples"] == 1
    assert counters["time_backwards"] == 1
    assert counters["gaps"] == 1
    assert all(np.all(np.isfinite(p.p_m)) for p in poses)
    assert np.linalg.norm(poses[-1].p_m) < 0.01


def test_saturated_gyro_is_counted_and_inflates_the_attitude_covariance() -> None:
    t_ns, g, f = _still()
    g_sat = g.copy()
    g_sat[300:310, 0] = 34.9  # full scale
    base, _, _ = run_node(t_ns, g, f, zupt=False)
    sat, _, counters = run_node(t_ns, g_sat, f, zupt=False)
    assert counters["gyro_saturated"] == 10
    assert "gyro_saturated" not in run_node(t_ns, g, f, zupt=False)[2]
    assert np.trace(sat[-1].covariance[3:, 3:]) > 10 * np.trace(base[-1].covariance[3:, 3:])
    f_sat = f.copy()
    f_sat[200, 2] = 160.0
    assert run_node(t_ns, g, f_sat)[2]["accel_saturated"] == 1


def test_ins_attitude_is_used_and_missing_orientation_is_an_error() -> None:
    t_ns, g, f = _still()
    with pytest.raises(InputError, match="orientation_quat_xyzw"):
        run_node(t_ns, g, f, attitude_source="ins")
    q = np.tile(Rotation.from_euler("z", 0.7).as_quat(), (len(t_ns), 1))
    q[350] = np.nan
    poses, _, counters = run_node(t_ns, g, f, q=list(q), attitude_source="ins")
    assert counters["ins_orientation_missing"] == 1
    assert np.allclose(yaw_of(poses[-1].quat_xyzw), 0.7)
    assert np.allclose(np.diag(poses[-1].covariance)[3:], 0.01**2)  # the INS attitude's own sigma


def test_an_accelerometer_only_stream_is_a_clear_error() -> None:
    t_ns, _, f = _still(200)
    with pytest.raises(InputError, match="accelerometer-only"):
        run_node(t_ns, np.full((200, 3), np.nan), f)


def test_initializing_poses_fill_the_start() -> None:
    t_ns, g, f = _still(300)
    poses, _, _ = run_node(t_ns, g, f, output_decimation=10)
    assert [p.status for p in poses[:9]] == ["initializing"] * 9
    assert poses[-1].status == "ok"
    steps = np.diff([p.t_ns for p in poses])
    assert steps.max() == steps.min() == 50_000_000  # one pose every 10 samples, no gap


# -- controls -------------------------------------------------------------------------------------

# plain strapdown integration: no ZUPT, no re-biasing, no tilt correction (batch boundaries then do
# not change the result, so a control applied on time and one applied late can be compared exactly)
PLAIN = dict(zupt=False, rebias_while_still=False, tilt_time_constant_s=1e9, still_tilt_time_constant_s=1e9)


def test_reset_zeroes_position_and_velocity_at_its_time() -> None:
    m, t_ns, g, f = sim_imu(10.0, still_s=1.0, noise=False)
    t_r = int(t_ns[1200])
    poses, _twists, counters = run_node(t_ns, g, f, controls=[ResetCommand(t_r, "keyframe")],
                                       output_decimation=1, **PLAIN)
    assert counters["resets"] == 1
    # poses are emitted as produced: those integrated before the reset reached the node stay as they
    # were; the node's latency is batch_samples + still_window samples (under 0.5 s here)
    after = [p for p in poses if p.t_ns > t_r + 500_000_000 and p.status == "ok"]
    # from the reset on, the position is the truth's displacement since the reset, velocity restarts at 0
    ts = np.array([p.t_ns for p in after]) / 1e9
    truth = m.position(ts) - m.position(t_r / 1e9) - m.velocity(t_r / 1e9) * (ts - t_r / 1e9)[:, None]
    assert np.abs(np.array([p.p_m for p in after]) - truth).max() < 2e-3


def test_a_reset_stamped_in_the_past_equals_one_applied_on_time() -> None:
    _m, t_ns, g, f = sim_imu(10.0, still_s=1.0)
    t_r = int(t_ns[1000])
    on_time, _, _ = run_node(t_ns, g, f, controls=[ResetCommand(t_r)], **PLAIN)
    # the same reset arriving 0.8 s late (e.g. a keyframe confirmed later)
    out: list = []
    ctx = NodeContext("dr", lambda port, rec: out.append(rec) if port == "pose" else None)
    node = ImuDeadReckoning("dr", DeadReckoningConfig(**PLAIN), ctx)
    for k in range(len(t_ns)):
        if k == 1160:
            node.process("control", ResetCommand(t_r))
        node.process("imu", ImuSample(int(t_ns[k]), g[k], f[k]))
    node.close()
    assert np.allclose(on_time[-1].p_m, out[-1].p_m, atol=2e-3)


def test_velocity_sync_takes_the_given_velocity() -> None:
    t_ns, g, f = _still()
    v = np.array([0.5, -0.2, 0.0])
    poses, twists, counters = run_node(t_ns, g, f, controls=[VelocitySync(int(t_ns[400]), v)],
                                       zupt=False, rebias_while_still=False)
    assert counters["velocity_syncs"] == 1
    assert np.allclose(twists[-1].linear_m_s, v, atol=0.02)
    dt = (t_ns[-1] - t_ns[400]) / 1e9
    assert np.allclose(poses[-1].p_m, v * dt, atol=0.05)
    wrong = VelocitySync(int(t_ns[400]), v, frame_id="map")
    assert run_node(t_ns, g, f, controls=[wrong])[2]["velocity_sync_wrong_frame"] == 1


@pytest.mark.parametrize("pattern", ["linear", "circle_in", "rotation", "erratic"])
def test_corrections_cost_little_on_an_exact_imu(pattern: str) -> None:
    # ZUPT, re-biasing and the still-time tilt correction must not invent drift where plain
    # integration has none (smooth starts from rest are the hard case for a stationarity detector)
    exact = dict(gyro_noise_density=0, accel_noise_density=0, gyro_random_walk=0, accel_random_walk=0,
                 gyro_turn_on_bias=0, accel_turn_on_bias=0, gyro_scale_error=0, accel_scale_error=0)
    for seed in range(2):
        m, t_ns, g, f = study_pattern(pattern, 27.0, seed=seed, **exact)
        _, err = drift(m, run_node(t_ns, g, f)[0])
        assert err.max() < 0.2


def test_real_husky_imu_ins_attitude_and_our_filter_agree(shared_data) -> None:
    # robot_localization's test1.bag: a Microstrain 3DM-GX2 at 30 Hz with its own EKF orientation,
    # 395 s around a parking lot; read with the rosbag reader
    from fusionkit.plugins.rosbag.config import RosbagConfig
    from fusionkit.plugins.rosbag.reader import RosbagReader

    bag = shared_data("robot_localization_bags") / "test1.bag"
    reader = RosbagReader(str(bag), RosbagConfig.model_validate({"topics": {"imu": "/imu/data"}}))
    imu = list(reader.iter_stream("imu"))
    reader.close()
    t_ns = np.array([s.t_ns for s in imu])
    g = np.array([s.gyro_rad_s for s in imu])
    f = np.array([s.accel_m_s2 for s in imu])
    q = np.array([s.orientation_quat_xyzw for s in imu])

    def tilt_vs_ins(poses):
        ok = [p for p in poses if p.status == "ok"]
        k = np.searchsorted(t_ns, [p.t_ns for p in ok])
        up_e = Rotation.from_quat(np.array([p.quat_xyzw for p in ok])).inv().apply([0, 0, 1])
        up_i = Rotation.from_quat(q[k]).inv().apply([0, 0, 1])
        return np.degrees(np.arccos(np.clip((up_e * up_i).sum(axis=1), -1, 1)))

    ins, _, _ = run_node(t_ns, g, f, q=list(q), attitude_source="ins")
    assert tilt_vs_ins(ins).max() < 1e-4  # degrees: the INS attitude is passed through
    ours, _, _ = run_node(t_ns, g, f, tilt_time_constant_s=10.0)
    assert np.sqrt(np.mean(tilt_vs_ins(ours) ** 2)) < 1.0  # measured: 0.54 deg RMS over the drive


def test_position_covariance_is_consistent_with_the_errors() -> None:
    # normalised estimation error squared of the final position over several simulated walks: about 3
    # (its dimension) when the covariance is honest; the IMU has the simulator's white noise, bias random
    # walks and gyro turn-on bias (the accel turn-on bias and scale errors are off: no state models them)
    nees = []
    for seed in range(6):
        m, t_ns, g, f = study_pattern("linear", 22.0, seed=seed, accel_turn_on_bias=0.0, gyro_scale_error=0.0,
                                      accel_scale_error=0.0)
        ok = [p for p in run_node(t_ns, g, f, **PLAIN)[0] if p.status == "ok"]
        yaw0 = float(m.rotation(0.0).as_euler("ZYX")[0]) - float(yaw_of(ok[0].quat_xyzw))
        e = Rotation.from_euler("z", yaw0).apply(ok[-1].p_m) - (m.position(ok[-1].t_ns / 1e9) - m.position(0.0))
        nees.append(float(e @ np.linalg.solve(ok[-1].covariance[:3, :3], e)))
    assert 1.0 < np.mean(nees) < 6.0, nees
