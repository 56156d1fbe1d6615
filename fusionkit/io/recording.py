"""What every recording reader shares: the bad-record policy, skip counters, and stream statistics.

Bad records (a NaN or infinite value where a number is needed, a time older than the previous record
of the same stream, a missing image file) are handled by one policy, chosen per reader with its
``on_bad_record`` parameter:

* ``"skip"`` (default): log a warning naming the file and the record (the first few of each kind
  per stream, then a summary at the end of the stream), skip the record, count it in
  :attr:`RecordGuard.skipped`;
* ``"error"``: raise :class:`fusionkit.errors.InputError` naming the file and the record.

Records with the *same* time as the previous one pass (the scheduler counts them as duplicates).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.types import (
    GpsFix,
    ImuSample,
    MagneticFieldSample,
    PoseEstimate,
    Record,
    TwistEstimate,
)
from fusionkit.errors import InputError

__all__ = ["BadRecordPolicy", "RecordGuard", "StreamSummary", "nonfinite_field", "summarize_times"]

log = logging.getLogger("fusionkit.io")

BadRecordPolicy = Literal["skip", "error"]

#: Fields that must be finite, per record type (others, e.g. laser ranges, may hold inf/NaN by design).
FINITE_FIELDS: Mapping[type, tuple[str, ...]] = {
    ImuSample: ("accel_m_s2", "gyro_rad_s"),
    PoseEstimate: ("p_m", "quat_xyzw"),
    TwistEstimate: ("linear_m_s", "angular_rad_s"),
    GpsFix: ("latitude_deg", "longitude_deg"),
    MagneticFieldSample: ("field_T",),
}

_WARN_FIRST = 3


def nonfinite_field(rec: Record, allow: Iterable[str] = ()) -> str | None:
    """The first field of ``rec`` that must be finite and is not, or None."""
    if type(rec) is ImuSample and not allow:  # the high-rate case, checked without the generic loop
        acc, gyr = rec.accel_m_s2, rec.gyro_rad_s
        if type(acc) is np.ndarray and type(gyr) is np.ndarray and acc.size == 3 and gyr.size == 3:
            if not math.isfinite(sum(acc.tolist())):
                return "accel_m_s2"
            if not math.isfinite(sum(gyr.tolist())):
                return "gyro_rad_s"
            return None
    allowed = set(allow)
    for name in FINITE_FIELDS.get(type(rec), ()):
        if name in allowed:
            continue
        v = getattr(rec, name)
        if v is None:
            continue
        if isinstance(v, np.ndarray) and v.size <= 16:
            # NaN and inf propagate through a sum (cheaper than np.isfinite(v).all() on small vectors;
            # a sum beyond 1.8e308 would also count as non-finite, far past any physical value)
            if not math.isfinite(sum(v.ravel().tolist())):
                return name
        elif isinstance(v, float | int):
            if not math.isfinite(v):
                return name
        elif not np.isfinite(np.asarray(v, dtype=float)).all():
            return name
    return None


class RecordGuard:
    """Applies the bad-record policy to one reader's streams and counts what it skipped."""

    def __init__(self, policy: BadRecordPolicy = "skip") -> None:
        self.policy = policy
        #: stream -> reason -> number of records skipped
        self.skipped: dict[str, dict[str, int]] = {}

    def bad(self, stream: str, reason: str, where: str, detail: str) -> None:
        """Report one bad record at ``where`` (``file: record``); raises under the "error" policy."""
        if self.policy == "error":
            raise InputError(f"{where}: {detail}")
        counts = self.skipped.setdefault(stream, {})
        n = counts.get(reason, 0) + 1
        counts[reason] = n
        if n <= _WARN_FIRST:
            log.warning("%s: %s; record skipped%s", where, detail,
                        " (further ones are counted, not logged)" if n == _WARN_FIRST else "")

    def total(self, stream: str | None = None) -> int:
        if stream is not None:
            return sum(self.skipped.get(stream, {}).values())
        return sum(sum(c.values()) for c in self.skipped.values())

    def filter(self, stream: str, items: Iterable[tuple[Any, Record]],
               locate: Callable[[Any], str] = str, allow_nonfinite: Iterable[str] = ()) -> Iterator[Record]:
        """Yield the good records of ``items`` (``(place, record)`` pairs), in the order given.

        ``locate(place)`` turns a place (a line number, a message index) into the ``file: record``
        text of a message; it is called only for bad records.
        """
        allow = tuple(allow_nonfinite)
        last: int | None = None
        for place, rec in items:
            bad_field = nonfinite_field(rec, allow)
            if bad_field is not None:
                self.bad(stream, "nonfinite", locate(place), f"{bad_field} is not finite")
                continue
            if last is not None and rec.t_ns < last:
                self.bad(stream, "backwards", locate(place),
                         f"time goes backwards ({rec.t_ns} ns after {last} ns, "
                         f"{(last - rec.t_ns) / 1e6:.3f} ms)")
                continue
            last = rec.t_ns
            yield rec
        counts = self.skipped.get(stream, {})
        if sum(counts.values()) > _WARN_FIRST:
            log.warning("stream %r: %s records skipped (%s)", stream, sum(counts.values()),
                        ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))


@dataclass(frozen=True)
class StreamSummary:
    """What ``fusionkit inspect`` reports of one stream."""

    count: int
    t0_ns: int | None
    t1_ns: int | None
    rate_hz: float | None
    max_gap_s: float | None
    max_gap_at_ns: int | None

    @property
    def span_s(self) -> float | None:
        return None if self.t0_ns is None or self.t1_ns is None else (self.t1_ns - self.t0_ns) / 1e9

    def as_dict(self) -> dict[str, Any]:
        return {"count": self.count, "t0_ns": self.t0_ns, "t1_ns": self.t1_ns, "span_s": self.span_s,
                "rate_hz": self.rate_hz, "max_gap_s": self.max_gap_s, "max_gap_at_ns": self.max_gap_at_ns}


def summarize_times(t_ns: NDArray[np.int64] | Iterable[int]) -> StreamSummary:
    """Count, span, mean rate ((n-1)/span) and the largest gap between consecutive times."""
    t = np.asarray(list(t_ns) if not isinstance(t_ns, np.ndarray) else t_ns, dtype=np.int64)
    n = len(t)
    if n == 0:
        return StreamSummary(0, None, None, None, None, None)
    t0, t1 = int(t.min()), int(t.max())
    rate = (n - 1) / ((t1 - t0) / 1e9) if n > 1 and t1 > t0 else None
    if n > 1:
        d = np.diff(t)
        k = int(np.argmax(d))
        return StreamSummary(n, t0, t1, rate, float(d[k]) / 1e9, int(t[k]))
    return StreamSummary(n, t0, t1, rate, None, None)
