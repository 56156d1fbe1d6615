"""Keyframe culling (ORB-SLAM's rule): a keyframe is redundant, and is taken out of the map, when at
least ``ratio`` (90 %) of its map points are seen by at least 3 other keyframes at the same or a finer
scale (octave at most one above).  Checked for the covisible keyframes of each new keyframe; the first
keyframe of the map and the new keyframe itself are kept."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fusionkit.plugins.orb_tracker.slam_map import Keyframe, SlamMap

__all__ = ["cull_keyframes", "is_redundant"]


def is_redundant(smap: SlamMap, kf: Keyframe, ratio: float = 0.9, min_observers: int = 3) -> bool:
    """Whether ``ratio`` of the keyframe's points are seen by ``min_observers`` others at a similar scale."""
    idx = np.flatnonzero(kf.point_ids >= 0)
    pids = kf.point_ids[idx]
    ok = smap.valid[pids]
    idx, pids = idx[ok], pids[ok]
    if len(idx) == 0:
        return False
    redundant = 0
    for i, pid in zip(idx.tolist(), pids.tolist(), strict=True):
        obs = smap.obs[pid]
        if len(obs) <= min_observers:
            continue
        level = int(kf.feats.octave[i])
        n = 0
        for kid, j in obs.items():
            if kid == kf.id:
                continue
            other = smap.keyframes.get(kid)
            if other is not None and not other.bad and int(other.feats.octave[j]) <= level + 1:
                n += 1
                if n >= min_observers:
                    redundant += 1
                    break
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
