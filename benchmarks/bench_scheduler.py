"""Scheduler throughput: messages per second for three merged streams (200, 20 and 1 Hz).

Baseline: ``heapq.merge`` of the same three pre-sorted lists, the fastest merge the standard library
has (no reordering window, no duplicate or late handling).  Both run on one core in this process.
"""

from __future__ import annotations

import heapq
import time

from fusionkit.core.scheduler import Scheduler
from fusionkit.core.types import Record


def streams(seconds: float) -> list[tuple[str, list[Record]]]:
    def s(rate: float, off: int) -> list[Record]:
        return [Record(off + round(k * 1e9 / rate)) for k in range(int(seconds * rate))]

    return [("imu", s(200.0, 0)), ("cam", s(20.0, 1_000_000)), ("gps", s(1.0, 3_000_000))]


def best_of(fn, repeats: int = 5) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    src = streams(3000.0)  # 663,000 messages
    n = sum(len(x) for _, x in src)

    def ours() -> None:
        for _ in Scheduler(src, reorder_window_ns=50_000_000):
            pass

    def ours_counted() -> None:
        for _ in Scheduler(src, reorder_window_ns=50_000_000).counted():
            pass

    keyed = [[(r.t_ns, i, r) for r in recs] for i, (_, recs) in enumerate(src)]  # built outside the timing

    def baseline() -> None:
        for _ in heapq.merge(*keyed):
            pass

    t_ours = best_of(ours)
    t_counted = best_of(ours_counted)
    t_base = best_of(baseline)
    print(f"messages: {n} in three streams (200, 20, 1 Hz)")
    print(f"scheduler            {n / t_ours:12,.0f} msg/s")
    print(f"scheduler + stats    {n / t_counted:12,.0f} msg/s")
    print(f"heapq.merge baseline {n / t_base:12,.0f} msg/s")
    print(f"ratio scheduler / baseline throughput: {t_base / t_ours:.2f}")


if __name__ == "__main__":
    main()
