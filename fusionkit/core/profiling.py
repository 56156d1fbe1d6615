"""Timing instrumentation: per-node cycle durations and named tasks, nearly free when off.

A *cycle* is one call of a node's ``process``; a *task* is a named span inside it (``with
ctx.task("orb_extract"):``).  Tasks nest; each record keeps its path (``track/orb_extract``).  When
the profiler is disabled, :meth:`Profiler.task` returns one shared no-op context manager.

Threads: each thread nests its own tasks.  A task timed in a thread other than the main one is
recorded under ``node@thread`` (``tracker@local_mapping``), and its outermost tasks count as that
thread's cycles, so reports give the cycle times per node *and* thread.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

__all__ = ["Profiler", "TaskRecord"]

_NULL = contextlib.nullcontext()


@dataclass(frozen=True, slots=True)
class TaskRecord:
    """One timed span: which node (``node@thread`` off the main thread), the task path, when it
    started (s, perf counter) and how long it took."""

    node: str
    path: str
    start_s: float
    duration_s: float


@dataclass
class Profiler:
    """Collects :class:`TaskRecord` s when ``enabled``."""

    enabled: bool = False
    records: list[TaskRecord] = field(default_factory=list)
    _local: threading.local = field(default_factory=threading.local)

    def task(self, node: str, name: str) -> contextlib.AbstractContextManager[None]:
        """Time the enclosed block as ``name`` of ``node`` (a no-op when disabled)."""
        if not self.enabled:
            return _NULL
        return self._timed(node, name)

    def _stack(self) -> list[str]:
        stack: list[str] | None = getattr(self._local, "stack", None)
        if stack is None:
            stack = self._local.stack = []
        return stack

    @contextlib.contextmanager
    def _timed(self, node: str, name: str) -> Iterator[None]:
        stack = self._stack()
        thread = threading.current_thread()
        worker = thread is not threading.main_thread()
        if worker:
            node = f"{node}@{thread.name}"
        outermost = not stack
        stack.append(name)
        path = "/".join(stack)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            stack.pop()
            self.records.append(TaskRecord(node, path, t0, dt))  # list.append is atomic
            if worker and outermost:
                self.records.append(TaskRecord(node, "cycle", t0, dt))

    def add_cycle(self, node: str, start_s: float, duration_s: float) -> None:
        """Record one whole ``process`` call of ``node`` (path ``"cycle"``)."""
        if self.enabled:
            self.records.append(TaskRecord(node, "cycle", start_s, duration_s))
