"""Timing instrumentation: per-node cycle durations and named tasks, nearly free when off.

A *cycle* is one call of a node's ``process``; a *task* is a named span inside it (``with
ctx.task("orb_extract"):``).  Tasks nest; each record keeps its path (``track/orb_extract``).  When
the profiler is disabled, :meth:`Profiler.task` returns one shared no-op context manager.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

__all__ = ["Profiler", "TaskRecord"]

_NULL = contextlib.nullcontext()


@dataclass(frozen=True, slots=True)
class TaskRecord:
    """One timed span: which node, the task path, when it started (s, perf counter) and how long."""

    node: str
    path: str
    start_s: float
    duration_s: float


@dataclass
class Profiler:
    """Collects :class:`TaskRecord` s when ``enabled``."""

    enabled: bool = False
    records: list[TaskRecord] = field(default_factory=list)
    _stack: list[str] = field(default_factory=list)

    def task(self, node: str, name: str) -> contextlib.AbstractContextManager[None]:
        """Time the enclosed block as ``name`` of ``node`` (a no-op when disabled)."""
        if not self.enabled:
            return _NULL
        return self._timed(node, name)

    @contextlib.contextmanager
    def _timed(self, node: str, name: str) -> Iterator[None]:
        self._stack.append(name)
        path = "/".join(self._stack)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            self._stack.pop()
            self.records.append(TaskRecord(node, path, t0, dt))

    def add_cycle(self, node: str, start_s: float, duration_s: float) -> None:
        """Record one whole ``process`` call of ``node`` (path ``"cycle"``)."""
        if self.enabled:
            self.records.append(TaskRecord(node, "cycle", start_s, duration_s))
