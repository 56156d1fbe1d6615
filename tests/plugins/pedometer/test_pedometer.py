"""pedometer and steps_csv: the Oxford walks against their ground-truth counts, streaming, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.node import NodeContext
from fusionkit.core.types import ImuSample, PoseEstimate, StepEvent
from fusionkit.errors import ConfigError
from fusionkit.plugins.pedometer.config import PedometerConfig, StepsCsvConfig
from fusionkit.plugins.pedometer.detector import DetectorParams, StepDetector, calibrate_weinberg_k, weinberg_stride
from fusionkit.plugins.pedometer.node import Pedometer, StepsCsv
from fusionkit.runner import run_pipeline
from fusionkit.testing import check_node_contract

REPO = Path(__file__).resolve().parents[3]
CONFIG = REPO / "configs" / "pedometer_phone.yaml"
POSITIONS = ("armband", "backpocket", "bag", "frontpocket", "hand", "neckpouch")


def synthetic_walk(seconds: float = 30.0, step_hz: float = 1.8, seed: int = 0, irregular: bool = True):
    """A phone bobbing once per step (plus a harmonic and noise), sampled at an irregular ~100 Hz."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.0085, 0.0105, int(seconds * 110)) if irregular else np.full(int(seconds * 100), 0.01)
    t = np.cumsum(dt)
    t = t[t < seconds]
    walking = (t > 2.0) & (t < seconds - 2.0)
    ph = 2 * np.pi * step_hz * (t - 2.0)
    bob = walking * (3.0 * np.sin(ph) + 1.0 * np.sin(2 * ph + 0.5))
    a = np.stack([0.3 * rng.normal(size=len(t)), 0.3 * rng.normal(size=len(t)), 9.81 + bob], axis=1)
    n_steps = int(np.floor(step_hz * (seconds - 4.0) + 0.25))
    return (t * 1e9).astype(np.int64), a, n_steps


def run_node(t_ns, a, poses=(), **params):
    out: list[StepEvent] = []
    ctx = NodeContext("ped", lambda port, rec: out.append(rec))
    node = Pedometer("ped", PedometerConfig(**params), ctx)
    for p in poses:
        node.process("pose", p)
    for k in range(len(t_ns)):
        node.process("imu", ImuSample(int(t_ns[k]), np.full(3, np.nan), a[k]))
    node.close()
    return out, ctx.counters


def test_contracts() -> None:
    check_node_contract(Pedometer)
    check_node_contract(StepsCsv)


def test_oxford_walks_within_1_percent_on_average_and_3_percent_worst(shared_data, tmp_path) -> None:
    root = shared_data("oxford_step_counter") / "validation"
    errors = {}
    for pos in POSITIONS:
        (f,) = root.glob(f"user1_{pos}_*.csv")
        truth = int(np.loadtxt(f, delimiter=",", usecols=5)[-1])  # the separate device's cumulative count
        out = tmp_path / pos
        result = run_pipeline(CONFIG, str(f), out)
        assert result.summary["status"] == "ok"
        rows = np.loadtxt(out / "steps.csv", delimiter=",", skiprows=1, ndmin=2)
        assert np.array_equal(rows[:, 1], np.arange(1, len(rows) + 1))  # cumulative count, one row per step
        assert np.all(np.diff(rows[:, 0]) > 0)
        errors[pos] = (len(rows) - truth) / truth
    err = np.abs(np.array(list(errors.values())))
    assert err.mean() <= 0.01, errors
    assert err.max() <= 0.03, errors


def test_result_does_not_depend_on_how_the_stream_is_cut() -> None:
    t, a, _ = synthetic_walk()
    whole = StepDetector(DetectorParams())
    ref = whole.process(t, a) + whole.finish()
    for block in (1, 7, 64):
        det = StepDetector(DetectorParams())
        got = []
        for s in range(0, len(t), block):
            got += det.process(t[s:s + block], a[s:s + block])
        got += det.finish()
        assert [g[0] for g in got] == [r[0] for r in ref]
        assert np.allclose([g[1] for g in got], [r[1] for r in ref])


@pytest.mark.parametrize("step_hz", [1.4, 1.8, 2.4])
def test_synthetic_walk_counts_every_step(step_hz: float) -> None:
    t, a, n = synthetic_walk(step_hz=step_hz, seed=int(step_hz * 10))
    steps, counters = run_node(t, a)
    assert abs(len(steps) - n) <= 1
    assert counters["steps"] == len(steps)
    gaps = np.diff([s.t_ns for s in steps]) / 1e9
    assert np.all(gaps >= 0.3)  # the minimum step interval


@pytest.mark.parametrize("pattern", ["linear", "circle_in"])
def test_helmet_steps_on_the_simulator_walks(pattern: str) -> None:
    # the simulator's walking helmet: gait bob and heel strikes at 1.8 Hz while moving
    from fusionkit.sim.config import ImuSim
    from fusionkit.sim.patterns import make_motion
    from fusionkit.sim.sensors import sample_times_ns, simulate_imu

    m = make_motion(pattern, "walk", seconds=60.0, still_s=2.0, seed=1)
    c = ImuSim()
    t_ns = sample_times_ns(60.0, c.rate_hz)
    imu = simulate_imu(m, t_ns, np.random.default_rng(1), **c.model_dump(exclude={"rate_hz"}))
    speed = np.linalg.norm(m.velocity(t_ns / 1e9)[:, :2], axis=1)
    expected = 1.8 * np.count_nonzero(speed > 0.5) / c.rate_hz  # steps while walking at speed
    steps, _ = run_node(t_ns, imu.accel_m_s2)
    assert abs(len(steps) - expected) <= 0.02 * expected


def test_standing_still_gives_no_steps() -> None:
    rng = np.random.default_rng(3)
    t = (np.arange(3000) * 1e7).astype(np.int64)
    a = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, (3000, 3))
    assert run_node(t, a)[0] == []


def test_heading_from_pose_and_covariance() -> None:
    t, a, _ = synthetic_walk(seconds=12.0)
    yaw = 0.8
    q = np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
    steps, _ = run_node(t, a, poses=[PoseEstimate(0, np.zeros(3), q)])
    s = steps[3]
    assert s.heading_rad == pytest.approx(yaw)
    assert np.allclose(s.displacement_m, s.stride_m * np.array([np.cos(yaw), np.sin(yaw)]))
    along = np.array([np.cos(yaw), np.sin(yaw)])
    assert along @ s.covariance_m2 @ along == pytest.approx((0.1 * s.stride_m) ** 2)
    blind, _ = run_node(t, a)  # no pose: heading unknown, cross-track deviation = stride
    n = np.array([0.0, 1.0])  # cross-track for heading 0
    assert n @ blind[3].covariance_m2 @ n == pytest.approx(blind[3].stride_m**2)


def test_weinberg_calibration_reproduces_the_distance() -> None:
    ranges = np.array([4.0, 6.0, 5.5, 7.2])
    k = calibrate_weinberg_k(ranges, 2.8)
    assert weinberg_stride(ranges, k).sum() == pytest.approx(2.8)
    with pytest.raises(ValueError, match="positive"):
        calibrate_weinberg_k(np.zeros(3), 2.0)


def test_bad_samples_are_counted_and_skipped() -> None:
    t, a, n = synthetic_walk(seconds=20.0)
    a = a.copy()
    t = t.copy()
    a[100] = np.nan
    a[200, 1] = np.inf
    t[300] = t[299]
    t[400] = t[399] - 5
    steps, counters = run_node(t, a)
    assert counters["nonfinite_samples"] == 2
    assert counters["repeated_samples"] == 1 and counters["time_backwards"] == 1
    assert abs(len(steps) - n) <= 1


def test_a_long_pause_restarts_the_filter() -> None:
    t, a, n = synthetic_walk(seconds=20.0)
    t2 = np.concatenate([t, t + t[-1] + 5_000_000_000])
    steps, counters = run_node(t2, np.concatenate([a, a]))
    assert counters["gaps"] == 1
    assert abs(len(steps) - 2 * n) <= 2


def test_bad_band_is_a_config_error() -> None:
    from fusionkit.core.config import validate_params

    with pytest.raises(ConfigError, match="band_low_hz < band_high_hz"):
        validate_params(PedometerConfig, {"band_low_hz": 4.0, "band_high_hz": 3.0}, source="x.yaml",
                        prefix=["nodes", "steps", "params"])


def test_steps_csv_writes_rows_as_they_come_and_needs_an_output_dir(tmp_path) -> None:
    ctx = NodeContext("out", lambda p, r: None, output_dir=tmp_path)
    sink = StepsCsv("out", StepsCsvConfig(path="sub/steps.csv"), ctx)
    sink.process("steps", StepEvent(10, 0.7))
    text = (tmp_path / "sub" / "steps.csv").read_text()
    assert text == "t_ns,count,stride_m\n10,1,0.7\n"  # flushed before close
    sink.process("steps", StepEvent(20, float("nan")))
    sink.close()
    assert (tmp_path / "sub" / "steps.csv").read_text().splitlines()[-1] == "20,2,nan"
    mem = StepsCsv("out", StepsCsvConfig(), NodeContext("out", lambda p, r: None))
    mem.process("steps", StepEvent(10, 0.7))
    mem.close()
    assert mem.path is None and mem.count == 1


PIPELINE = """
name: dr_and_steps
input:
  reader: synthetic
  streams:
    imu: {type: imu}
frames:
  - {parent: base_link, child: imu}
nodes:
  dr:
    plugin: imu_deadreckoning
    inputs: {imu: imu}
    outputs: {pose: dr_pose}
  ped:
    plugin: pedometer
    inputs: {imu: imu, pose: dr_pose}
    outputs: {steps: steps}
  out:
    plugin: steps_csv
    inputs: {steps: steps}
output:
  trajectory: dr_pose
"""


def test_pipeline_with_dead_reckoning_writes_steps_csv(tmp_path) -> None:
    import yaml

    from fusionkit.core.config import parse_pipeline

    cfg = parse_pipeline(yaml.safe_load(PIPELINE), source="<test>", text=PIPELINE)
    result = run_pipeline(cfg, "synthetic:walk?seconds=40", tmp_path)
    assert result.summary["status"] == "ok"
    rows = np.loadtxt(tmp_path / "steps.csv", delimiter=",", skiprows=1, ndmin=2)
    walking_s = 40.0 - 3.0 - 1.0  # the synthetic walk stands 3 s, then ramps up to speed
    assert abs(len(rows) - 1.8 * walking_s) <= 0.05 * 1.8 * walking_s
    assert result.summary["nodes"]["ped"]["counters"]["steps"] == len(rows)


def test_steps_take_the_dead_reckoned_heading() -> None:
    from fusionkit.plugins.imu_deadreckoning.config import DeadReckoningConfig
    from fusionkit.plugins.imu_deadreckoning.node import ImuDeadReckoning
    from fusionkit.sim.motion import helmet_walk

    m = helmet_walk(40.0, still_s=3.0, seed=2)
    t = np.arange(8001) / 200.0
    g, f = m.gyro(t), m.specific_force(t)
    steps: list[StepEvent] = []
    ped = Pedometer("ped", PedometerConfig(), NodeContext("ped", lambda port, rec: steps.append(rec)))
    dr = ImuDeadReckoning("dr", DeadReckoningConfig(), NodeContext(
        "dr", lambda port, rec: ped.process("pose", rec) if port == "pose" else None))
    for k in range(len(t)):  # what the router does: the pose reaches the pedometer before the sample
        rec = ImuSample(round(t[k] * 1e9), g[k], f[k])
        dr.process("imu", rec)
        ped.process("imu", rec)
    dr.close()
    ped.close()
    assert len(steps) > 50
    ts = np.array([s.t_ns for s in steps]) / 1e9
    yaw_true = m.rotation(ts).as_euler("ZYX")[:, 0]  # the helmet's yaw (head sway included)
    err = np.angle(np.exp(1j * (np.array([s.heading_rad for s in steps]) - yaw_true)))
    # the latest dead-reckoned pose lags the step by the node's latency (batch + look-ahead), while
    # the head sways by up to 0.25 rad at 0.2 Hz and the walk turns at 0.48 rad/s (measured: 0.06 rad)
    assert np.sqrt(np.mean(err**2)) < 0.15
    d = np.array([s.displacement_m for s in steps])
    assert np.allclose(np.linalg.norm(d, axis=1), [s.stride_m for s in steps])


def test_stride_calibrated_on_one_walk_measures_another() -> None:
    # Weinberg K fitted on a simulated 60 s walk of known length, then used on a different walk
    from fusionkit.sim.config import ImuSim
    from fusionkit.sim.patterns import make_motion
    from fusionkit.sim.sensors import sample_times_ns, simulate_imu

    def walk(pattern: str, seed: int) -> tuple[np.ndarray, float]:
        m = make_motion(pattern, "walk", seconds=60.0, still_s=2.0, seed=seed)
        c = ImuSim()
        t_ns = sample_times_ns(60.0, c.rate_hz)
        imu = simulate_imu(m, t_ns, np.random.default_rng(seed), **c.model_dump(exclude={"rate_hz"}))
        det = StepDetector(DetectorParams())
        ranges = np.array([r for _, r in det.process(t_ns, imu.accel_m_s2) + det.finish()])
        p = m.position(t_ns / 1e9)[:, :2]
        return ranges, float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))

    ranges_a, dist_a = walk("linear", 1)
    k = calibrate_weinberg_k(ranges_a, dist_a)
    ranges_b, dist_b = walk("circle_in", 2)
    assert abs(weinberg_stride(ranges_b, k).sum() - dist_b) < 0.05 * dist_b  # measured: 1.2 %
