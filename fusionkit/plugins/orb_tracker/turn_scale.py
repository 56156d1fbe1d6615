"""The map's scale carried through fast turns by the walking speed (a kinematic prior, no IMU).

In a fast turn (a walker rounding a corner at 2-4 rad/s) a monocular map cannot hold its scale: the
camera sweeps past everything it had mapped within a few frames, the points of the new view are
triangulated from keyframes a few centimetres apart in motion-blurred images, and their depths, and
with them the map scale after the turn, come out several times too short (measured on the simulated
square walk: x1/4 in one corner).  What does survive a short turn is the walker's speed.  So:

* before a turn, the speed in map units per second is measured on the straight frames;
* after it, once the turn rate has stayed low for ``settle_frames``, the speed is measured again;
* when the two differ by more than ``tolerance``, what the turn created from the step where the speed
  first moved past the two speeds' midpoint on (the keyframes and the map points made since) is scaled
  about the camera centre before that step, by the ratio of the speeds.

It assumes the speed is about the same just before and just after a turn of well under a second;
turns slower than ``rate_rad_s`` (a car, a slow look around) are left alone.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["TurnCorrection", "TurnScaleKeeper", "rescale_turn"]

Arr = NDArray[np.float64]


@dataclass(frozen=True)
class TurnCorrection:
    """Scale ``s`` about ``pivot_w`` for keyframes with id >= ``first_kf`` and the points they see that
    were made in the turn (index >= ``first_point``)."""

    s: float
    pivot_w: Arr
    first_kf: int
    first_point: int

    def moved(self, T_c_w: Arr) -> Arr:
        """A pose after the correction: its camera centre scaled about the pivot, its rotation kept."""
        out = np.array(T_c_w, dtype=float, copy=True)
        c = -T_c_w[:3, :3].T @ T_c_w[:3, 3]
        out[:3, 3] = -T_c_w[:3, :3] @ (self.pivot_w + self.s * (c - self.pivot_w))
        return out


def rescale_turn(smap: SlamMap, corr: TurnCorrection, keyframes: list[Keyframe],
                 point_ids: list[NDArray[np.int64]]) -> tuple[int, int, int]:
    """Apply ``corr`` to the map (the caller holds ``smap.lock``): the keyframes of ``keyframes`` with
    id >= ``corr.first_kf`` and the points they (and ``point_ids``, e.g. the last frame's) see that
    were made in the turn.  The older keyframes' views of those points no longer fit and are cut, or
    bundle adjustment would pull the points halfway back (measured); a point keeps at least one view.
    Returns the keyframes and points moved and the observations cut."""
    kfs = [kf for kf in keyframes if kf.id >= corr.first_kf]
    seen = np.concatenate([kf.point_ids for kf in kfs] + list(point_ids) + [np.zeros(0, np.int64)])
    sel = np.unique(seen[seen >= corr.first_point])
    sel = sel[smap.valid[sel]]
    p, s = corr.pivot_w, corr.s
    smap.pos[sel] = p + s * (smap.pos[sel] - p)
    smap.ref_dist[sel] *= s
    for kf in kfs:
        kf.T_c_w = corr.moved(kf.T_c_w)
    cut = 0
    for pid in sel.tolist():
        obs = smap.obs[pid]
        for kid in [k for k in obs if k < corr.first_kf]:
            if len(obs) < 2:
                break
            i = obs.pop(kid)
            old = smap.keyframes.get(kid)
            if old is not None and old.point_ids[i] == pid:
                old.point_ids[i] = -1
            cut += 1
    return len(kfs), len(sel), cut


@dataclass
class _Turn:
    v0: float  # speed before the turn, map units / s
    first_point: int  # map points at its start
    checks: int = 0  # speed checks done after it
    steps: list[tuple[float, Arr, int, int]] = field(default_factory=list)  # speed, centre, kf id, points
    after: list[float] = field(default_factory=list)  # speeds since the turn rate fell (or the last check)


class TurnScaleKeeper:
    """The state machine of the module docstring: one :meth:`step` per tracked frame."""

    def __init__(self, rate_rad_s: float, *, settle_frames: int = 4, tolerance: float = 1.15,
                 history: int = 10, min_history: int = 5, follow_ups: int = 3) -> None:
        self.rate_rad_s = rate_rad_s
        self.settle_frames = settle_frames
        self.tolerance = tolerance
        self.min_history = min_history
        self.follow_ups = follow_ups
        self._speeds: deque[float] = deque(maxlen=history)  # straight-frame speeds, map units / s
        self._last: tuple[int, Arr, int, int] | None = None  # t_ns, centre, next kf id, map points
        self._turn: _Turn | None = None
        self.corrections: list[float] = []

    def reset(self) -> None:
        """Tracking was lost (or the map replaced): start again from the next straight frames."""
        self._speeds.clear()
        self._last = None
        self._turn = None

    def step(self, t_ns: int, centre_w: Arr, turn_rate_rad_s: float, next_kf_id: int,
             n_points: int) -> TurnCorrection | None:
        """A tracked frame at ``t_ns`` (camera centre, turn rate over the last step); ``next_kf_id`` and
        ``n_points`` are the map's counters once this frame's keyframe (if any) is in.  Returns the
        correction to apply, if one is due."""
        prev, self._last = self._last, (t_ns, np.asarray(centre_w, dtype=float).copy(), next_kf_id, n_points)
        if prev is None or t_ns <= prev[0]:
            return None
        speed = float(np.linalg.norm(centre_w - prev[1])) / ((t_ns - prev[0]) * 1e-9)
        fast = turn_rate_rad_s > self.rate_rad_s
        if self._turn is None:
            if not fast:
                self._speeds.append(speed)
                return None
            if len(self._speeds) < self.min_history:
                return None
            self._turn = _Turn(float(np.median(self._speeds)), prev[3])
        turn = self._turn
        turn.steps.append((speed, prev[1], prev[2], prev[3]))
        if fast:
            turn.after.clear()
            return None
        turn.after.append(speed)
        if len(turn.after) < self.settle_frames * (1 if turn.checks == 0 else 2):
            return None
        after, steps = turn.after, turn.steps
        # what the turn left may pull the scale back later: look again (follow-ups), else done
        self._turn = (_Turn(turn.v0, turn.first_point, turn.checks + 1) if turn.checks < self.follow_ups
                      else None)
        v0, v1 = turn.v0, float(np.median(after))
        self._speeds.clear()
        self._speeds.extend(after)
        if v1 <= 0 or not np.isfinite(v1):
            return None
        s = v0 / v1
        if max(s, 1.0 / s) <= self.tolerance:
            return None
        # where the scale changed: the first step since the turn (or the last check) whose speed is past
        # the two speeds' midpoint
        mid = float(np.sqrt(v0 * v1))
        j = next(k for k, st in enumerate(steps) if (st[0] < mid if s > 1 else st[0] > mid))
        _, pivot, first_kf, _ = steps[j]
        self.corrections.append(s)
        self._speeds.clear()
        self._speeds.extend(v * s for v in after)
        self._last = (t_ns, pivot + s * (self._last[1] - pivot), next_kf_id, n_points)
        return TurnCorrection(s, pivot, first_kf, turn.first_point)
