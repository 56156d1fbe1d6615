"""fusion_ekf: contract, schema errors, gating counts, lag replay equals in-order, timeouts, odom
continuity, and the visual scale on a simulated helmet walk."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fusionkit.core.config import validate_params
from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, Record
from fusionkit.errors import ConfigError
from fusionkit.plugins.fusion.config import FusionConfig
from fusionkit.plugins.fusion.node import FusionEkf
from fusionkit.sim.motion import helmet_walk
from fusionkit.testing import check_node_contract

G = np.array([0.0, 0.0, 9.81])


def test_contract() -> None:
    check_node_contract(FusionEkf, n_records=300)


@pytest.mark.parametrize(("params", "match"), [
    ({"accel_noise_density": 0.0}, r"accel_noise_density"),
    ({"sources": {"pose_v": {"model": "visual_pose", "measures": ["x", "vx"]}}}, r"measures"),
    ({"sources": {"gps_a": {"model": "pose", "measures": ["x"]}}}, r"must start with 'pose'"),
    ({"sources": {"pose_a": {"model": "pose", "measures": ["x"], "gate_probabilty": 0.9}}}, r"gate_probabilty"),
    ({"init": {"mode": "gps_track"}}, r"gps_track"),
])
def test_bad_params_are_one_line_config_errors(params: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        validate_params(FusionConfig, params, source="configs/x.yaml", prefix=["nodes", "fusion", "params"])
    assert "\n" not in str(info.value).strip()


def _node(sources: dict, **kw: object) -> tuple[FusionEkf, list[tuple[str, Record]], NodeContext]:
    out: list[tuple[str, Record]] = []
    ctx = NodeContext("fusion", lambda port, rec: out.append((port, rec)))
    cfg = FusionConfig.model_validate({"init": {"static_samples": 50}, "sources": sources, **kw})
    return FusionEkf("fusion", cfg, ctx), out, ctx


def _still_imu(t_ns: int) -> ImuSample:
    return ImuSample(t_ns, np.zeros(3), G.copy())


MOCAP = {"pose_mocap": {"model": "pose", "measures": ["x", "y", "z"], "position_std_m": 0.01}}


def test_outlier_is_gated_and_counted() -> None:
    node, _, ctx = _node(MOCAP)
    for k in range(400):
        t = k * 5_000_000
        node.process("imu", _still_imu(t))
        if k > 60 and k % 10 == 0:
            p = np.array([3.0, 0, 0]) if k == 200 else np.zeros(3)
            node.process("pose_mocap", PoseEstimate(t, p, np.array([0, 0, 0, 1.0])))
    node.close()
    assert ctx.counters["pose_mocap_rejected"] == 1
    assert ctx.counters["pose_mocap_accepted"] == 32  # 33 sent, one gated out
    assert node.engine is not None and np.linalg.norm(node.engine.flt.x["p"]) < 0.01


def _run_with_lag(lag_ns: int) -> np.ndarray:
    node, _, ctx = _node(MOCAP, zupt={"enabled": False})
    pending: list[tuple[int, PoseEstimate]] = []
    for k in range(300):
        t = k * 5_000_000
        f = G + np.array([0.2 * np.sin(k / 30), 0.1, 0.0])
        node.process("imu", ImuSample(t, np.array([0.0, 0.0, 0.01]), f))
        if k > 60 and k % 10 == 3:
            pending.append((t + lag_ns, PoseEstimate(t, np.array([0.01 * k, 0.0, 0.0]) * 1e-2,
                                                     np.array([0, 0, 0, 1.0]))))
        while pending and pending[0][0] <= t:
            node.process("pose_mocap", pending.pop(0)[1])
    assert node.engine is not None
    if lag_ns:
        assert ctx.counters["pose_mocap_accepted"] > 0
        assert node.engine.stats.replayed > 0
    return np.concatenate([node.engine.flt.x["p"], node.engine.flt.x["v"], node.engine.flt.P.ravel()])


def test_lagged_measurements_replayed_equal_in_order() -> None:
    np.testing.assert_allclose(_run_with_lag(30_000_000), _run_with_lag(0), rtol=1e-8, atol=1e-12)


def test_timeout_predicts_only_and_counts() -> None:
    node, out, ctx = _node({"pose_mocap": {**MOCAP["pose_mocap"], "timeout_s": 0.3}})
    for k in range(600):
        t = k * 5_000_000
        node.process("imu", _still_imu(t))
        if 60 < k < 200 and k % 10 == 0:
            node.process("pose_mocap", PoseEstimate(t, np.zeros(3), np.array([0, 0, 0, 1.0])))
    assert ctx.counters["pose_mocap_timeouts"] == 1
    statuses = [rec.status for port, rec in out if port == "map"]
    assert statuses[-1] == "predict_only" and "ok" in statuses
    # covariance on every pose
    poses = [rec for port, rec in out if port in ("map", "odom")]
    assert poses and all(isinstance(rec, PoseEstimate) and rec.covariance is not None for rec in poses)


def test_odom_never_jumps_map_does() -> None:
    node, out, _ = _node({"pose_mocap": {**MOCAP["pose_mocap"], "gate_probability": 1.0}})
    for k in range(400):
        t = k * 5_000_000
        node.process("imu", _still_imu(t))
        if k == 300:
            node.process("pose_mocap", PoseEstimate(t, np.array([0.5, 0, 0]), np.array([0, 0, 0, 1.0])))
    odom = np.array([rec.p_m for port, rec in out if port == "odom"])
    mp = np.array([rec.p_m for port, rec in out if port == "map"])
    assert np.max(np.abs(np.diff(mp[:, 0]))) > 0.2  # the map output takes the correction
    assert np.max(np.linalg.norm(np.diff(odom, axis=0), axis=1)) < 1e-3  # odom does not


def test_visual_scale_on_simulated_walk() -> None:
    """Truth poses x 0.37 + 1 cm noise as a tracker's unscaled map, exact IMU: scale found from 1.0."""
    mo = helmet_walk(12.0, still_s=2.0)
    node, _, ctx = _node(
        {"pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z"], "position_std_m": 0.01}},
        max_visual_maps=1, zupt={"enabled": False},
        init={"static_samples": 200, "scale": 1.0, "scale_std": 2.0, "visual_still_window_s": 1000.0})
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 12.0, 0.005)
    gy, sf = mo.gyro(t), mo.specific_force(t)
    for i, ti in enumerate(t):
        tn = round(ti * 1e9)
        if i % 10 == 0 and i:
            p = 0.37 * mo.position(ti).reshape(3) + rng.normal(scale=0.01, size=3)
            node.process("pose_vis", PoseEstimate(tn, p, mo.rotation(ti).as_quat().reshape(4), "vm", "imu"))
        node.process("imu", ImuSample(tn, gy[i], sf[i]))
    assert node.engine is not None
    s = float(node.engine.flt.x["scale"][0])  # visual units per metre
    assert abs(s / 0.37 - 1.0) < 0.03
    assert ctx.counters["visual_maps"] == 1


@pytest.mark.parametrize("still_model", ["zupt", "velocity"])
def test_still_tracker_keeps_velocity_near_zero_and_leaves_the_scale(still_model: str) -> None:
    """A still tracker (1 cm noise) over a noisy still IMU: visual stillness is detected and fused, the
    velocity stays near 0, and the scale (unobservable while still) is not pulled towards 0 by the IMU's
    drift.  (Its sigma does shrink, to 0.28 with zupt and 0.12 with velocity here: a first-order EKF takes
    scale information from the noise in the estimated position.)"""
    node, _, ctx = _node(
        {"pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z", "roll", "pitch", "yaw"],
                      "position_std_m": 0.01}},
        max_visual_maps=1, zupt={"enabled": False}, accel_noise_density=0.02,
        init={"static_samples": 200, "scale": 1.0, "scale_std": 1.0, "visual_still_model": still_model})
    rng = np.random.default_rng(3)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for i in range(200 * 5):
        tn = i * 5_000_000
        if i % 10 == 0 and i:
            node.process("pose_vis", PoseEstimate(tn, rng.normal(scale=0.01, size=3), q, "vm", "imu"))
        node.process("imu", ImuSample(tn, rng.normal(scale=0.003, size=3), G + rng.normal(scale=0.05, size=3)))
    assert node.engine is not None
    x = node.engine.flt.x
    assert ctx.counters["visual_still_updates"] > 20
    assert float(np.linalg.norm(x["v"])) < 0.03
    assert abs(float(x["scale"][0]) - 1.0) < 0.3


def test_ukf_node_matches_ekf_node_on_a_short_walk() -> None:
    """The same records through filter: ekf and filter: ukf end close together."""
    mo = helmet_walk(4.0, still_s=1.0)
    t = np.arange(0.0, 4.0, 0.005)
    gy, sf = mo.gyro(t), mo.specific_force(t)
    ends = []
    for kind in ("ekf", "ukf"):
        node, _, _ = _node(MOCAP, filter=kind, init={"static_samples": 100})
        for i, ti in enumerate(t):
            tn = round(ti * 1e9)
            if i % 20 == 0 and i:
                node.process("pose_mocap", PoseEstimate(tn, mo.position(ti).reshape(3) - mo.position(0.0).reshape(3),
                                                        np.array([0, 0, 0, 1.0])))
            node.process("imu", ImuSample(tn, gy[i], sf[i]))
        assert node.engine is not None
        ends.append(node.engine.flt.x["p"].copy())
    assert np.linalg.norm(ends[0] - ends[1]) < 5e-3


def _walk_run(out_dir: object, yaw_env: float, session_in: str | None) -> tuple[list[PoseEstimate], np.ndarray,
                                                                                   NodeContext]:
    """A helmet walk placed in the environment with yaw ``yaw_env``; the tracker's map is the environment."""
    from scipy.spatial.transform import Rotation

    mo = helmet_walk(10.0, still_s=2.0)
    Rz = Rotation.from_euler("z", yaw_env)
    offset = np.array([1.0, 2.0, 0.0])
    out: list[tuple[str, Record]] = []
    ctx = NodeContext("fusion", lambda port, rec: out.append((port, rec)), output_dir=out_dir)  # type: ignore[arg-type]
    cfg = FusionConfig.model_validate({
        "max_visual_maps": 1, "map_session_in": session_in,
        "init": {"static_samples": 200, "scale": 1.0, "scale_std": 1.0},
        "sources": {"pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z", "roll", "pitch", "yaw"],
                                 "position_std_m": 0.005, "rotation_std_rad": 0.005}}})
    node = FusionEkf("fusion", cfg, ctx)
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 10.0, 0.005)
    gy, sf = mo.gyro(t), mo.specific_force(t)
    env = []
    for i, ti in enumerate(t):
        tn = round(ti * 1e9)
        p_env = Rz.apply(mo.position(ti).reshape(3)) + offset
        env.append(p_env)
        if i % 10 == 0 and i:
            q = (Rz * mo.rotation(ti)).as_quat().reshape(4)
            node.process("pose_vis", PoseEstimate(tn, 0.37 * p_env + rng.normal(scale=0.005, size=3), q, "vm", "imu"))
        node.process("imu", ImuSample(tn, gy[i], sf[i]))
    node.close()
    maps = [rec for port, rec in out if port == "map" and isinstance(rec, PoseEstimate)]
    return maps, np.array(env), ctx


def test_map_session_saved_and_relocalized_in_a_later_run(tmp_path: Path) -> None:
    from fusionkit.core.mapstore import load_session

    _walk_run(tmp_path / "run1", 0.0, None)
    session = load_session(tmp_path / "run1" / "map_session.json")
    tie = session.maps["vm"]
    assert abs(tie.scale / 0.37 - 1) < 0.02
    # run 2 walks the same place turned by 1 rad: its own start defines another world, the known map
    # must move its output into run 1's world
    maps, env, ctx = _walk_run(tmp_path / "run2", 1.0, str(tmp_path / "run1" / "map_session.json"))
    assert ctx.counters["visual_maps_from_session"] == 1
    t_out = np.array([m.t_ns for m in maps]) * 1e-9
    k = np.round(t_out / 0.005).astype(int)
    expected = tie.to_world(0.37 * env[k])
    got = np.array([m.p_m for m in maps])
    late = t_out > 3.0
    # measured 0.046 m (2.9 m without the session)
    assert np.sqrt(np.mean(np.sum((got[late] - expected[late]) ** 2, axis=1))) < 0.08


def test_map_started_in_motion_takes_its_scale_from_a_baseline() -> None:
    """A tracker that initialises while walking (rotated, scaled map): the first scale comes from the
    inertial baseline, then the filter refines it; lost/initializing poses are skipped."""
    from scipy.spatial.transform import Rotation

    mo = helmet_walk(14.0, still_s=3.0)
    node, _, ctx = _node(
        {"pose_vis": {"model": "visual_pose", "measures": ["x", "y", "z", "roll", "pitch", "yaw"],
                      "position_std_m": 0.01, "rotation_std_rad": 0.01}},
        max_visual_maps=1, init={"static_samples": 200, "scale": 1.0, "scale_std": 2.0, "scale_baseline_m": 0.5})
    rng = np.random.default_rng(0)
    Rm = Rotation.from_euler("xyz", [0.3, -0.5, 1.0])
    t = np.arange(0.0, 14.0, 0.005)
    gy, sf = mo.gyro(t), mo.specific_force(t)
    n_init = 0
    for i, ti in enumerate(t):
        tn = round(ti * 1e9)
        if i % 10 == 0 and ti > 5.0:
            p = 0.37 * Rm.apply(mo.position(ti).reshape(3)) + rng.normal(scale=0.01, size=3)
            q = (Rm * mo.rotation(ti)).as_quat().reshape(4)
            status = "initializing" if ti < 6 else "ok"
            n_init += status == "initializing"
            node.process("pose_vis", PoseEstimate(tn, p, q, "vm", "imu", status=status))
        node.process("imu", ImuSample(tn, gy[i], sf[i]))
    assert node.engine is not None
    assert ctx.counters["pose_vis_skipped"] == n_init > 0
    assert ctx.counters["visual_baseline_waiting"] > 0
    assert abs(float(node.engine.flt.x["scale"][0]) / 0.37 - 1.0) < 0.03


def test_bad_extrinsics_fail_before_data_flows() -> None:
    from fusionkit.core.frames import TransformTree

    tree = TransformTree()
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, 2.0, 1.0])  # not a rotation
    tree.set_static("imu", "cam_bad", T)
    cfg = FusionConfig.model_validate({"sources": {"pose_v": {"model": "pose", "measures": ["x"],
                                                              "sensor_frame": "cam_bad"}}})
    with pytest.raises(ConfigError, match=r"sources\.pose_v\.sensor_frame: T_imu_cam_bad is not a rigid transform"):
        FusionEkf("fusion", cfg, NodeContext("fusion", lambda p, r: None, tree))
    cfg = FusionConfig.model_validate({"sources": {"pose_v": {"model": "pose", "measures": ["x"],
                                                              "sensor_frame": "nowhere"}}})
    with pytest.raises(ConfigError, match=r"sources\.pose_v\.sensor_frame: .*not connected"):
        FusionEkf("fusion", cfg, NodeContext("fusion", lambda p, r: None, tree))


def test_pipeline_without_imu_is_refused(fk_pipeline: Any) -> None:
    from fusionkit.errors import GraphError

    text = """
input:
  reader: synthetic
  streams: {truth: {type: pose, allow_truth: true}}
nodes:
  fusion:
    plugin: fusion_ekf
    inputs: {pose_mocap: truth}
    outputs: {map: m}
    params:
      imu_frame: base_link
      sources: {pose_mocap: {model: pose, measures: [x, y, z]}}
"""
    with pytest.raises(GraphError, match=r"nodes\.fusion\.inputs: plugin 'fusion_ekf' needs input port 'imu' wired"):
        fk_pipeline(text)


def test_zero_noise_in_a_pipeline_is_a_pointed_config_error(fk_pipeline: Any) -> None:
    text = """
input:
  reader: synthetic
  streams: {imu: {type: imu}}
nodes:
  fusion:
    plugin: fusion_ekf
    inputs: {imu: imu}
    outputs: {map: m}
    params: {gyro_noise_density: 0}
"""
    with pytest.raises(ConfigError, match=r"nodes\.fusion\.params\.gyro_noise_density"):
        fk_pipeline(text)


def test_twist_and_velocity_sync_outputs() -> None:
    from fusionkit.core.types import TwistEstimate, VelocitySync

    node, out, _ = _node(MOCAP, zupt={"enabled": False})
    for k in range(300):
        t = k * 5_000_000
        moving = k >= 100  # after the static start (50 samples)
        node.process("imu", ImuSample(t, np.array([0.0, 0.0, 0.2 if moving else 0.0]),
                                      G + (np.array([0.5, 0.0, 0.0]) if moving else 0.0)))
    tw = [r for p, r in out if p == "twist"]
    vs = [r for p, r in out if p == "control"]
    assert tw and vs and len(tw) == len(vs) == len([r for p, r in out if p == "map"])
    assert isinstance(tw[-1], TwistEstimate) and isinstance(vs[-1], VelocitySync)
    last_map = [r for p, r in out if p == "map"][-1]
    R = last_map.matrix()[:3, :3]
    np.testing.assert_allclose(R @ tw[-1].linear_m_s, vs[-1].velocity_m_s, atol=1e-12)  # body vs world
    assert np.linalg.norm(tw[-1].linear_m_s) > 0.4  # 0.5 m/s^2 for 1 s
    np.testing.assert_allclose(tw[-1].angular_rad_s, [0.0, 0.0, 0.2], atol=1e-9)  # gyro bias 0 after start


def test_interpolated_imu_samples_are_flagged_and_inflate_the_covariance() -> None:
    def run(tol: float | None) -> tuple[dict[str, int], float]:
        node, _, ctx = _node({}, zupt={"enabled": False}, interpolated_imu_tolerance=tol)
        rng = np.random.default_rng(0)
        for k in range(300):
            t = k * 5_000_000
            if 150 <= k < 200:  # a gap the recording filled by linear interpolation
                f = G + np.array([0.01 * (k - 150), 0.0, 0.0])
                w = np.zeros(3)
            else:
                f = G + rng.normal(scale=0.01, size=3)
                w = rng.normal(scale=0.001, size=3)
            node.process("imu", ImuSample(t, w, f))
        assert node.engine is not None
        return ctx.counters, float(np.trace(node.engine.flt.P[3:6, 3:6]))

    c_on, var_on = run(1e-9)
    c_off, var_off = run(None)
    assert c_on["imu_interpolated_samples"] == 48  # the first two of the gap still follow real samples
    assert "imu_interpolated_samples" not in c_off
    assert var_on - var_off > 0.5 * 3 * 48 * (2.0 * 0.005) ** 2  # degraded_accel_std 2 m/s^2 per sample
