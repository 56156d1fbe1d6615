"""Keyframe culling (ORB-SLAM's rule): a keyframe is redundant, and is taken out of the map, when at
least ``ratio`` (90 %) of its map points are seen by at least 3 other keyframes at the same or a finer
scale (octave at most one above).  Checked for the covisible keyframes of each new keyframe; the first
keyframe of the map and the new keyframe itself are kept."""

from __future__ import annotations

from collections.abc import Callable
from itertools import chain

import numpy as np

from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["cull_keyframes", "is_redundant"]


def is_redundant(smap: SlamMap, kf: Keyframe, ratio: float = 0.9, min_observers: int = 3) -> bool:
    """Whether ``ratio`` of the keyframe's points are seen by ``min_observers`` others at a similar scale.

    The observations of the points with more than ``min_observers`` of them are gathered into flat arrays
    (keyframe id, keypoint index, owning point) and counted at once; the same count as a loop over them."""
    idx = np.flatnonzero(kf.point_ids >= 0)
    pids = kf.point_ids[idx]
    ok = smap.valid[pids]
    idx, pids = idx[ok], pids[ok]
    if len(idx) == 0:
        return False
    n_obs = smap.n_obs(pids)
    many = n_obs > min_observers
    if not many.any():
        return False
    obs = list(map(smap.obs.__getitem__, pids[many].tolist()))
    counts = n_obs[many]
    total = int(counts.sum())
    kids = np.fromiter(chain.from_iterable(obs), dtype=np.int64, count=total)  # a dict iterates its keys
    kp = np.fromiter(chain.from_iterable(map(dict.values, obs)), dtype=np.int64, count=total)
    owner = np.repeat(np.arange(len(obs)), counts)
    level = kf.feats.octave[idx[many]].astype(np.int64)
    octave = np.full(total, np.iinfo(np.int64).max)  # observations that cannot count stay above any level
    for kid in np.unique(kids).tolist():
        other = smap.keyframes.get(kid)
        if kid == kf.id or other is None or other.bad:
            continue
        sel = np.flatnonzero(kids == kid)
        octave[sel] = other.feats.octave[kp[sel]]
    seen = np.bincount(owner[octave <= level[owner] + 1], minlength=len(obs))
    redundant = int(np.count_nonzero(seen >= min_observers))
    return redundant > ratio * len(idx)


def cull_keyframes(smap: SlamMap, kf: Keyframe, ratio: float = 0.9,
                   on_cull: Callable[[Keyframe], None] | None = None) -> int:
    """Take out the redundant keyframes among ``kf``'s covisible ones; returns how many."""
    n = 0
    with smap.lock:
        first = min(smap.keyframes)
        for other in smap.covisible(kf, 10_000):
            if other.id in (first, kf.id) or other.bad:
                continue
            if is_redundant(smap, other, ratio):
                smap.set_bad(other)
                if on_cull is not None:
                    on_cull(other)
                n += 1
    return n
