"""Time-ordered dispatch of many multi-rate streams.

The :class:`Scheduler` merges any number of record iterators into one sequence ordered by
``(t_ns, stream order)``.  Rules, applied per stream:

* **Reordering window.**  A stream may deliver a record up to ``reorder_window_ns`` older than the
  newest it delivered before; such records are put back in order.  A record is released once every
  stream that is still open has seen a record at least ``window`` newer (or has ended).
* **Late records.**  A record older than the last released record of *any* stream (it arrived
  beyond the window) would break time order: it is dropped, counted as ``late`` and logged once
  per stream.
* **Duplicates.**  A record with the same ``t_ns`` as the previous released record of the same
  stream is dropped and counted as ``duplicate``; the first one to arrive is kept.
* **Ties** between streams at the same ``t_ns`` go in the order the streams were given (then by
  arrival).  The same input gives the same output: the merge is deterministic.

Live mode paces releases to the recording's clock (``speed`` x real time).  When the consumer falls
behind by more than ``max_lag_ns``, records of *droppable* streams (camera frames, as a live tracker
must) are dropped and counted as ``dropped``; other streams are never dropped, only delayed.
"""

from __future__ import annotations

import heapq
import logging
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

from fusionkit.core.types import Record

__all__ = ["Scheduler", "StreamStats"]

log = logging.getLogger(__name__)


@dataclass
class StreamStats:
    """What happened to one stream's records."""

    delivered: int = 0
    late: int = 0
    duplicate: int = 0
    dropped: int = 0
    first_t_ns: int | None = None
    last_t_ns: int | None = None

    def as_dict(self) -> dict[str, int | None]:
        return {"delivered": self.delivered, "late": self.late, "duplicate": self.duplicate,
                "dropped": self.dropped, "first_t_ns": self.first_t_ns, "last_t_ns": self.last_t_ns}


@dataclass
class Scheduler:
    """Merge ``sources`` (``(stream name, iterable of records)``) in time order."""

    sources: Sequence[tuple[str, Iterable[Record]]]
    reorder_window_ns: int = 50_000_000
    mode: str = "offline"
    speed: float = 1.0
    max_lag_ns: int = 100_000_000
    droppable: frozenset[str] = frozenset()
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    stats: dict[str, StreamStats] = field(init=False)

    def __post_init__(self) -> None:
        names = [n for n, _ in self.sources]
        if len(set(names)) != len(names):
            raise ValueError(f"stream names must be unique, got {names}")
        if self.mode not in ("offline", "live"):
            raise ValueError(f"mode must be 'offline' or 'live', got {self.mode!r}")
        self.stats = {n: StreamStats() for n in names}

    def __iter__(self) -> Iterator[tuple[str, Record]]:
        merged = self._merge()
        if self.mode == "live":
            return self._paced(merged)
        return merged

    def _merge(self) -> Iterator[tuple[str, Record]]:
        names = [n for n, _ in self.sources]
        iters = [iter(src) for _, src in self.sources]
        stats = [self.stats[n] for n in names]
        window = int(self.reorder_window_ns)
        heap: list[tuple[int, int, int, Record]] = []  # (t_ns, stream index, arrival, record)
        frontier: list[tuple[int, int]] = []  # (newest t_ns seen, stream index) of open streams
        last_released = [-(2**63)] * len(names)
        warned_late = [False] * len(names)
        released_t = -(2**63)
        seq = 0
        push, pop, replace = heapq.heappush, heapq.heappop, heapq.heapreplace

        for i, it in enumerate(iters):
            rec = next(it, None)
            if rec is not None:
                push(heap, (rec.t_ns, i, seq, rec))
                seq += 1
                frontier.append((rec.t_ns, i))
        heapq.heapify(frontier)

        while frontier:
            limit = frontier[0][0] - window
            while heap and heap[0][0] <= limit:
                t, i, _, rec = pop(heap)
                if t == last_released[i]:
                    stats[i].duplicate += 1
                    continue
                last_released[i] = t
                released_t = t
                yield names[i], rec
            newest, i = frontier[0]
            rec = next(iters[i], None)
            if rec is None:
                pop(frontier)
                continue
            t = rec.t_ns
            if t < released_t or (t == released_t and t == last_released[i]):
                if t == last_released[i]:
                    stats[i].duplicate += 1
                else:
                    stats[i].late += 1
                    if not warned_late[i]:
                        warned_late[i] = True
                        log.warning("stream %r: record at t_ns=%d arrived after t_ns=%d was dispatched "
                                    "(beyond the %d ns reordering window); dropped", names[i], t, released_t, window)
                continue
            push(heap, (t, i, seq, rec))
            seq += 1
            if t > newest:
                replace(frontier, (t, i))
        while heap:
            t, i, _, rec = pop(heap)
            if t == last_released[i]:
                stats[i].duplicate += 1
                continue
            last_released[i] = t
            yield names[i], rec

    def counted(self) -> Iterator[tuple[str, Record]]:
        """Like iterating, but also keeps ``stats`` (delivered, first and last time) up to date."""
        for name, rec in self:
            st = self.stats[name]
            st.delivered += 1
            if st.first_t_ns is None:
                st.first_t_ns = rec.t_ns
            st.last_t_ns = rec.t_ns
            yield name, rec

    def _paced(self, merged: Iterator[tuple[str, Record]]) -> Iterator[tuple[str, Record]]:
        wall0: float | None = None
        t0 = 0
        for name, rec in merged:
            now = self.clock()
            if wall0 is None:
                wall0, t0 = now, rec.t_ns
            due = wall0 + (rec.t_ns - t0) / 1e9 / self.speed
            if now < due:
                self.sleep(due - now)
            elif name in self.droppable and (now - due) * 1e9 > self.max_lag_ns:
                self.stats[name].dropped += 1
                continue
            yield name, rec
