"""The fusion engine: IMU-driven prediction, gated updates, lag buffer with replay, odom and map outputs.

No I/O and no records here: :class:`FusionEngine` takes plain arrays and returns plain results; the
node (``node.py``) turns records into calls.

Time keeping: the filter sits at ``t_ns`` with the last IMU sample held (zero-order hold) until the
next one.  A measurement between two samples propagates the filter to its own time first.  A
measurement older than the filter (up to ``max_lag_s``) is *replayed*: the engine restores the
snapshot taken before the first later event, applies it, and re-runs the later events in order.

Outputs (REP-105): ``map`` is the filter's estimate (it takes every update, so it may jump); ``odom``
integrates only the filter's *prediction* increments ``(x⁻ ⊖ x)`` in the body frame, so it never jumps.
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.filters import Filter, MeasurementModel, make_filter
from fusionkit.core.filters.inertial import ImuInput, ImuNoise, ImuProcessModel
from fusionkit.core.state import State

F = NDArray[np.float64]


@dataclass
class _Event:
    t_ns: int
    kind: str  # "imu" or "meas"
    payload: Any
    snapshot: tuple[State, F, int, ImuInput | None] | None = None


@dataclass
class Measurement:
    """One measurement ready for the filter: model, value, noise, gate, and who it came from."""

    source: str
    model: MeasurementModel
    z: Any
    R: F
    gate: float | None
    on_apply: Callable[[Filter, Any], None] | None = None  # e.g. initialise a map block from z
    init_only: bool = False  # on_apply uses z up: no update with it


@dataclass
class UpdateStats:
    accepted: int = 0
    rejected: int = 0
    replayed: int = 0
    too_old: int = 0
    per_source: dict[str, list[int]] = field(default_factory=dict)


class FusionEngine:
    """Holds the filter, the history for replay and the odom integrator."""

    def __init__(self, filter_kind: str, x0: State, P0: F, noise: ImuNoise, gravity_m_s2: float,
                 max_lag_ns: int, t0_ns: int) -> None:
        self.flt: Filter = make_filter(filter_kind, x0, P0)
        self.model = ImuProcessModel(x0.layout, noise, gravity_m_s2)
        self.t_ns = t0_ns
        self.u: ImuInput | None = None
        self.max_lag_ns = max_lag_ns
        self.history: deque[_Event] = deque()
        self.stats = UpdateStats()
        self.odom_p = x0["p"].copy()
        self.odom_R = x0["R"].copy()
        self._replaying = False

    # -- propagation ------------------------------------------------------------------------------
    def _propagate_to(self, t_ns: int) -> None:
        dt = (t_ns - self.t_ns) * 1e-9
        if dt > 0 and self.u is not None:
            before = self.flt.x
            self.flt.predict(self.model, self.u, dt)
            if not self._replaying:
                after = self.flt.x
                Rb = before["R"]
                self.odom_p = self.odom_p + self.odom_R @ (Rb.T @ (after["p"] - before["p"]))
                self.odom_R = self.odom_R @ (Rb.T @ after["R"])
        if t_ns > self.t_ns:
            self.t_ns = t_ns

    def _snapshot(self) -> tuple[State, F, int, ImuInput | None]:
        return (self.flt.x.copy(), self.flt.P.copy(), self.t_ns, self.u)

    def _restore(self, snap: tuple[State, F, int, ImuInput | None]) -> None:
        x, P, t, u = snap
        self.flt.x = x.copy()
        self.flt.P = P.copy()
        self.t_ns, self.u = t, u

    def _record(self, ev: _Event) -> None:
        if self.max_lag_ns <= 0:
            return
        ev.snapshot = self._snapshot()
        self.history.append(ev)
        cutoff = self.t_ns - self.max_lag_ns
        while self.history and self.history[0].t_ns < cutoff:
            self.history.popleft()

    def _apply_imu(self, t_ns: int, u: ImuInput) -> None:
        self._propagate_to(t_ns)
        self.u = u

    def _apply_meas(self, t_ns: int, m: Measurement, count: bool = True) -> bool:
        self._propagate_to(t_ns)
        if m.on_apply is not None:
            m.on_apply(self.flt, m.z)
        if m.init_only:
            return True
        res = self.flt.update(m.model, m.z, m.R, m.gate)
        if count:
            counts = self.stats.per_source.setdefault(m.source, [0, 0])
            counts[0 if res.accepted else 1] += 1
            if res.accepted:
                self.stats.accepted += 1
            else:
                self.stats.rejected += 1
        return res.accepted

    # -- public -----------------------------------------------------------------------------------
    def imu(self, t_ns: int, gyro_rad_s: F, accel_m_s2: F, gyro_saturated: bool = False,
            degraded: bool = False) -> str:
        """Advance to this IMU sample and hold it until the next one (an older sample is replayed in)."""
        u = ImuInput(np.asarray(gyro_rad_s, dtype=float), np.asarray(accel_m_s2, dtype=float), gyro_saturated,
                     degraded)
        ev = _Event(t_ns, "imu", u)
        if t_ns >= self.t_ns:
            self._record(ev)
            self._apply_imu(t_ns, u)
            return "accepted"
        return self._insert(ev)

    def measure(self, t_ns: int, m: Measurement) -> str:
        """Fuse ``m`` at its own time: ``"accepted"``, ``"rejected"``, or ``"too_old"`` (beyond the lag)."""
        ev = _Event(t_ns, "meas", m)
        if t_ns >= self.t_ns:
            self._record(ev)
            return "accepted" if self._apply_meas(t_ns, m) else "rejected"
        return self._insert(ev)

    def _insert(self, ev: _Event) -> str:
        """Apply an event older than the filter: restore, apply, replay what came after it."""
        t_ns = ev.t_ns
        first = self.history[0].snapshot if self.history else None
        if first is None or first[2] > t_ns:
            self.stats.too_old += 1
            return "too_old"
        times = [e.t_ns for e in self.history]
        i = bisect.bisect_right(times, t_ns)
        later = list(self.history)[i:]
        snap = later[0].snapshot if later else None
        if snap is None:  # nothing after it: cannot happen while t_ns < self.t_ns
            self.stats.too_old += 1
            return "too_old"
        self._restore(snap)
        for _ in range(len(later)):
            self.history.pop()
        self.stats.replayed += 1
        self._replaying = True  # odom already holds these increments
        ok = True
        try:
            self._record(_Event(t_ns, ev.kind, ev.payload))
            if ev.kind == "imu":
                self._apply_imu(t_ns, ev.payload)
            else:
                ok = self._apply_meas(t_ns, ev.payload)
            for e in later:
                self._record(_Event(e.t_ns, e.kind, e.payload))
                if e.kind == "imu":
                    self._apply_imu(e.t_ns, e.payload)
                else:
                    self._apply_meas(e.t_ns, e.payload, count=False)
        finally:
            self._replaying = False
        return "accepted" if ok else "rejected"

    def pose_covariance(self) -> F:
        """6x6 covariance over (x, y, z, rx, ry, rz) from the p and R blocks of P."""
        lay = self.flt.layout
        idx = lay.indices(["p", "R"])
        return np.asarray(self.flt.P[np.ix_(idx, idx)])
