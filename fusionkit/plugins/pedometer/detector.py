"""Step detection from the accelerometer magnitude, and the Weinberg stride model (no I/O).

Pipeline, streamed over blocks of samples (the result does not depend on how the stream is cut):

1. ``|a|`` of each sample, linearly resampled onto a uniform grid at ``rate_hz`` (phones sample
   irregularly);
2. a Butterworth band-pass (``band_hz``) removes gravity and the slow drift and keeps the walking
   rhythm;
3. peaks: local maxima of the filtered signal above an adaptive threshold, ``threshold_factor``
   times its running RMS (time constant ``rms_time_constant_s``), and above ``min_peak_m_s2``;
4. a minimum step interval: of two peaks closer than ``min_step_interval_s`` only the higher counts,
   so a step is confirmed ``min_step_interval_s`` after its peak.

Stride (Weinberg 2002): ``L = K * (a_max - a_min) ** 0.25`` with ``a_max - a_min`` the peak-to-trough
range of the filtered magnitude over the step; ``K`` is calibrated from a walked distance with
:func:`calibrate_weinberg_k`.

``scipy.signal`` is imported by :class:`StepDetector`, not with this module, so that loading the plugins
(``make_registry``) does not pay for it when no pedometer runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]

__all__ = ["DetectorParams", "StepDetector", "calibrate_weinberg_k", "weinberg_stride"]


@dataclass(frozen=True)
class DetectorParams:
    rate_hz: float = 100.0
    band_hz: tuple[float, float] = (0.5, 3.0)
    filter_order: int = 2
    threshold_factor: float = 0.6
    min_peak_m_s2: float = 0.3
    rms_time_constant_s: float = 2.0
    min_step_interval_s: float = 0.3


def weinberg_stride(range_m_s2: F | float, k: float) -> F:
    """Stride length, m, from the peak-to-trough acceleration range over a step, m/s^2."""
    return np.asarray(k * np.maximum(np.asarray(range_m_s2, dtype=float), 0.0) ** 0.25)


def calibrate_weinberg_k(ranges_m_s2: F, distance_m: float) -> float:
    """The Weinberg ``K`` that makes the strides of these steps add up to ``distance_m``."""
    r = np.asarray(ranges_m_s2, dtype=float)
    total = float(np.sum(np.maximum(r, 0.0) ** 0.25))
    if total <= 0.0 or distance_m <= 0.0:
        raise ValueError("calibration needs at least one step with a positive range and a positive distance")
    return distance_m / total


class StepDetector:
    """Streamed step detector: feed ``(t_ns, accel)`` blocks, get ``(t_ns, range_m_s2)`` of each step."""

    def __init__(self, p: DetectorParams) -> None:
        self.p = p
        self.step_ns = 1e9 / p.rate_hz
        from scipy.signal import butter

        self.sos = butter(p.filter_order, [b / (0.5 * p.rate_hz) for b in p.band_hz], btype="band",
                         output="sos")
        self.zi: F | None = None
        alpha = 1.0 / (p.rms_time_constant_s * p.rate_hz)
        self._rms_b, self._rms_a = np.array([alpha]), np.array([1.0, alpha - 1.0])
        self._rms_zi: F | None = None
        self._t_prev: int | None = None    # last raw sample (for interpolation across blocks)
        self._m_prev = 0.0
        self._t0: int | None = None       # time of grid sample 0
        self._k_next = 0                  # index of the next grid sample to produce
        self._y_tail = np.zeros(0)        # last two filtered values (peak test across blocks)
        self._lo = np.inf                 # lowest filtered value since the last step (trough)
        self._pending: tuple[int, float, float] | None = None  # (t_ns, peak value, trough before it)
        self.samples = 0

    def process(self, t_ns: NDArray[np.int64], accel: F) -> list[tuple[int, float]]:
        """Steps confirmed by these samples (strictly increasing ``t_ns``)."""
        from scipy.signal import lfilter, sosfilt, sosfilt_zi

        m = np.sqrt(np.einsum("ij,ij->i", accel, accel))
        self.samples += len(m)
        if len(m) == 0:
            return []
        if self._t0 is None:
            self._t0 = int(t_ns[0])
            self._t_prev, self._m_prev = int(t_ns[0]), float(m[0])
        assert self._t_prev is not None
        t_all = np.concatenate([[self._t_prev], t_ns]).astype(np.float64) - self._t0
        m_all = np.concatenate([[self._m_prev], m])
        k_last = int(np.floor(t_all[-1] / self.step_ns))
        self._t_prev, self._m_prev = int(t_ns[-1]), float(m[-1])
        if k_last < self._k_next:
            return []
        kk = np.arange(self._k_next, k_last + 1)
        self._k_next = k_last + 1
        tg = np.asarray(kk * self.step_ns, dtype=np.float64)
        x = np.interp(tg, t_all, m_all)
        if self.zi is None:
            self.zi = sosfilt_zi(self.sos) * x[0]
            self._rms_zi = np.array([0.0])
        y, self.zi = sosfilt(self.sos, x, zi=self.zi)
        ms, self._rms_zi = lfilter(self._rms_b, self._rms_a, y * y, zi=self._rms_zi)
        return self._peaks(tg, y, np.sqrt(ms))

    def _peaks(self, tg: F, y: F, rms: F) -> list[tuple[int, float]]:
        p = self.p
        yy = np.concatenate([self._y_tail, y])
        off = len(self._y_tail)
        self._y_tail = yy[-2:]
        # yy[j] is a peak when yy[j-1] < yy[j] >= yy[j+1]; j indexes yy, sample j - off of this block
        j = np.flatnonzero((yy[1:-1] > yy[:-2]) & (yy[1:-1] >= yy[2:])) + 1
        idx = j - off  # index into this block (may be -1 for the last sample of the previous block)
        thr = np.maximum(p.min_peak_m_s2, p.threshold_factor * rms[np.maximum(idx, 0)])
        keep = yy[j] > thr
        out: list[tuple[int, float]] = []
        min_ns = p.min_step_interval_s * 1e9
        t0 = float(self._t0 or 0)
        cand_t = t0 + np.where(idx >= 0, tg[np.maximum(idx, 0)], tg[0] - self.step_ns)
        # troughs: running minimum between peaks (lowest value since the last accepted peak)
        start = 0
        for jj_, ok, tc in zip(j, keep, cand_t, strict=True):
            jj = int(jj_)
            seg = yy[start:jj + 1]
            if len(seg):
                self._lo = min(self._lo, float(seg.min()))
            start = jj + 1
            if not ok:
                continue
            val = float(yy[jj])
            if self._pending is not None:
                pt, pv, plo = self._pending
                if tc - pt < min_ns:
                    if val > pv:
                        self._pending = (int(tc), val, plo)
                    continue
                out.append((pt, pv - plo))
            self._pending = (int(tc), val, self._lo)
            self._lo = np.inf
        if start < len(yy):
            self._lo = min(self._lo, float(yy[start:].min()))
        if self._pending is not None and t0 + tg[-1] - self._pending[0] >= min_ns:
            out.append((self._pending[0], self._pending[1] - self._pending[2]))
            self._pending = None
        return out

    def finish(self) -> list[tuple[int, float]]:
        """The stream has ended: the step still waiting for its interval counts."""
        if self._pending is None:
            return []
        pt, pv, plo = self._pending
        self._pending = None
        return [(pt, pv - plo)]
