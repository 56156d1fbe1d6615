"""The scheduler: time order across multi-rate streams, the reordering window, late and duplicate
records, determinism, and live pacing with dropped frames."""

from __future__ import annotations

import random

import numpy as np

from fusionkit.core.scheduler import Scheduler
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.testing.streams import timestamps_ns


def rec(t_ns: int) -> Record:
    return Record(t_ns)


def stream(rate_hz: float, seconds: float, offset_ns: int = 0) -> list[Record]:
    return [rec(t) for t in timestamps_ns(rate_hz, int(seconds * rate_hz), offset_ns)]


def test_merges_200_20_1_hz_in_time_order() -> None:
    imu, cam, gps = stream(200, 10), stream(20, 10, 1_000_000), stream(1, 10, 3_000_000)
    out = list(Scheduler([("imu", imu), ("cam", cam), ("gps", gps)]).counted())
    ts = [r.t_ns for _, r in out]
    assert ts == sorted(ts)
    assert len(out) == 2000 + 200 + 10
    names = [n for n, _ in out]
    assert names.count("imu") == 2000 and names.count("cam") == 200 and names.count("gps") == 10


def test_ties_follow_stream_order() -> None:
    a = [rec(0), rec(10)]
    b = [rec(0), rec(10)]
    out = [n for n, _ in Scheduler([("b", b), ("a", a)])]
    assert out == ["b", "a", "b", "a"]


def test_out_of_order_within_window_is_reordered() -> None:
    ts = [0, 10, 30, 20, 40, 35, 50]  # ms, swaps of up to 10 ms
    s = [rec(t * 1_000_000) for t in ts]
    other = stream(100, 0.06)
    sched = Scheduler([("s", s), ("o", other)], reorder_window_ns=20_000_000)
    out = [(n, r.t_ns) for n, r in sched.counted()]
    assert [t for n, t in out if n == "s"] == sorted(t * 1_000_000 for t in ts)
    assert [t for _, t in out] == sorted(t for _, t in out)
    assert sched.stats["s"].late == 0


def test_late_beyond_window_is_dropped_and_counted() -> None:
    s = [rec(t * 1_000_000) for t in [0, 10, 200, 300, 50, 400]]  # 50 arrives 250 ms late
    sched = Scheduler([("s", s)], reorder_window_ns=20_000_000)
    out = [r.t_ns // 1_000_000 for _, r in sched.counted()]
    assert out == [0, 10, 200, 300, 400]
    assert sched.stats["s"].late == 1
    assert sched.stats["s"].delivered == 5


def test_duplicates_keep_the_first() -> None:
    first = PoseEstimate(10, np.zeros(3), np.array([0, 0, 0, 1.0]))
    second = PoseEstimate(10, np.ones(3), np.array([0, 0, 0, 1.0]))
    s: list[Record] = [rec(0), first, second, rec(20)]
    sched = Scheduler([("s", s)])
    out = [r for _, r in sched.counted()]
    assert [r.t_ns for r in out] == [0, 10, 20]
    assert out[1] is first
    assert sched.stats["s"].duplicate == 1
    # the same time on two different streams is not a duplicate
    out2 = list(Scheduler([("a", [rec(5)]), ("b", [rec(5)])]))
    assert len(out2) == 2


def test_same_input_same_output() -> None:
    rnd = random.Random(3)

    def jittered(rate: float, n: int, seed: int) -> list[Record]:
        r = random.Random(seed)
        return [rec(max(0, round(k * 1e9 / rate) + r.randint(-2_000_000, 2_000_000))) for k in range(n)]

    srcs = [("imu", 200.0, 400), ("cam", 20.0, 40), ("gps", 1.0, 3)]
    seeds = [rnd.randint(0, 1000) for _ in srcs]
    runs = []
    for _ in range(2):
        sched = Scheduler([(n, jittered(r, k, sd)) for (n, r, k), sd in zip(srcs, seeds, strict=True)],
                          reorder_window_ns=10_000_000)
        runs.append([(n, r.t_ns) for n, r in sched.counted()])
    assert runs[0] == runs[1]
    assert [t for _, t in runs[0]] == sorted(t for _, t in runs[0])


def test_empty_and_exhausted_streams() -> None:
    out = list(Scheduler([("a", []), ("b", stream(10, 0.5)), ("c", [])]))
    assert len(out) == 5


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept = 0.0

    def clock(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.slept += dt
        self.now += dt


def test_live_paces_to_the_recording_clock() -> None:
    clk = FakeClock()
    sched = Scheduler([("imu", stream(100, 1.0))], mode="live", speed=2.0, clock=clk.clock, sleep=clk.sleep)
    n = sum(1 for _ in sched)
    assert n == 100
    assert abs(clk.slept - 0.99 / 2.0) < 1e-9  # 0.99 s of recording at twice real time


def test_live_slow_consumer_drops_only_droppable_frames() -> None:
    clk = FakeClock()
    sched = Scheduler([("imu", stream(200, 2.0)), ("cam", stream(20, 2.0))], mode="live",
                      max_lag_ns=100_000_000, droppable=frozenset({"cam"}), clock=clk.clock, sleep=clk.sleep)
    got = {"imu": 0, "cam": 0}
    for name, _ in sched.counted():
        got[name] += 1
        if name == "cam":
            clk.now += 0.15  # the tracker needs 150 ms per frame, the camera gives one every 50 ms
    assert got["imu"] == 400  # never dropped
    assert 0 < got["cam"] < 40
    assert sched.stats["cam"].dropped == 40 - got["cam"]
    assert sched.stats["imu"].dropped == 0
