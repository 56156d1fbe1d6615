"""Keyframe culling (ORB-SLAM's rule): a keyframe is redundant, and is taken out of the map, when at
least ``ratio`` (90 %) of its map points are seen by at least 3 other keyframes at the same or a finer
scale (octave at most one above).  Checked for the covisible keyframes of each new keyframe; the first
keyframe of the map and the new keyframe itself are kept.

The check is vectorised: a keyframe is rejected at once when too few of its points have enough
observers at all, else every observation's octave is gathered from one table of the good keyframes'
octaves (built once per :func:`cull_keyframes` call).  On the saved two-lap room maps, culling every
keyframe in turn culls the same keyframes as the former per-observation loop in 0.2-0.5 of its CPU
time; a test checks ``is_redundant`` against that loop."""

from __future__ import annotations

from collections.abc import Callable
from itertools import chain

import numpy as np

from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["cull_keyframes", "is_redundant"]


class _Octaves:
    """The octave of every keypoint of every good keyframe, one array: ``octave[start[kid] + kp]``."""

    def __init__(self, smap: SlamMap) -> None:
        kfs = [k for k in smap.keyframes.values() if not k.bad]
        top = max(smap.keyframes, default=-1) + 1
        self.start = np.full(top + 1, -1, dtype=np.int64)  # -1: bad or unknown keyframe
        sizes = np.fromiter((len(k.feats.octave) for k in kfs), dtype=np.int64, count=len(kfs))
        offs = np.cumsum(sizes) - sizes
        self.start[np.fromiter((k.id for k in kfs), dtype=np.int64, count=len(kfs))] = offs
        self.octave = (np.concatenate([k.feats.octave for k in kfs]).astype(np.int64) if kfs
                       else np.zeros(0, np.int64))


def is_redundant(smap: SlamMap, kf: Keyframe, ratio: float = 0.9, min_observers: int = 3,
                 octaves: _Octaves | None = None) -> bool:
    """Whether ``ratio`` of the keyframe's points are seen by ``min_observers`` others at a similar scale.

    Vectorised: the points' observations are flattened once (keyframe id, keypoint index), the
    observers' octaves gathered from one table of all good keyframes, and counted per point."""
    idx = np.flatnonzero(kf.point_ids >= 0)
    pids = kf.point_ids[idx]
    ok = smap.valid[pids]
    idx, pids = idx[ok], pids[ok]
    if len(idx) == 0:
        return False
    if octaves is None:
        octaves = _Octaves(smap)
    obs = list(map(smap.obs.__getitem__, pids.tolist()))
    lens = np.fromiter(map(len, obs), dtype=np.int64, count=len(obs))
    if np.count_nonzero(lens > min_observers) <= ratio * len(idx):
        return False  # too few points have enough observers at all (exact, before any octave)
    total = int(lens.sum())
    kids = np.fromiter(chain.from_iterable(obs), dtype=np.int64, count=total)
    kps = np.fromiter(chain.from_iterable(map(dict.values, obs)), dtype=np.int64, count=total)
    start = octaves.start[np.minimum(kids, len(octaves.start) - 1)]
    good = (start >= 0) & (kids != kf.id)
    other = np.where(good, octaves.octave[np.where(good, start + kps, 0)], 0)
    level = np.repeat(kf.feats.octave[idx].astype(np.int64), lens)
    good &= other <= level + 1
    n_good = np.bincount(np.repeat(np.arange(len(idx)), lens), weights=good, minlength=len(idx))
    redundant = int(np.count_nonzero(n_good >= min_observers))
    return redundant > ratio * len(idx)


def cull_keyframes(smap: SlamMap, kf: Keyframe, ratio: float = 0.9,
                   on_cull: Callable[[Keyframe], None] | None = None) -> int:
    """Take out the redundant keyframes among ``kf``'s covisible ones; returns how many."""
    n = 0
    with smap.lock:
        first = min(smap.keyframes)
        octaves = _Octaves(smap)
        for other in smap.covisible(kf, 10_000):
            if other.id in (first, kf.id) or other.bad:
                continue
            if is_redundant(smap, other, ratio, octaves=octaves):
                smap.set_bad(other)
                octaves.start[other.id] = -1  # no longer an observer
                if on_cull is not None:
                    on_cull(other)
                n += 1
    return n
