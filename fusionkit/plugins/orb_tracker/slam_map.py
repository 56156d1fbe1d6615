"""The map: keyframes and map points, shared by tracking and local mapping under one lock.

Map points live in growable numpy arrays (position, descriptor, counters) so tracking can project and
match the local map without per-point Python loops; each point's observations (keyframe id -> keypoint
index) are a small dict used by the back end.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass, field
from itertools import chain

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import inv_se3
from fusionkit.plugins.orb_tracker.features import Features

__all__ = ["Keyframe", "SlamMap"]

Arr = NDArray[np.float64]


@dataclass
class Keyframe:
    """A frame kept in the map: its pose ``T_c_w``, features and the map point of each keypoint (-1: none)."""

    id: int
    t_ns: int
    T_c_w: Arr
    feats: Features
    point_ids: NDArray[np.int64]
    bad: bool = False
    covis: dict[int, int] = field(default_factory=dict)
    #: the camera's rotation rate when the keyframe was taken (tracking's motion model), rad/s
    turn_rate_rad_s: float = 0.0
    #: an external (IMU) prior on this keyframe's motion from an earlier one: ``(other_id, T_p, information)``
    #: with ``T_c_w @ other.T_c_w^-1`` expected to be ``T_p`` (map units), information 6x6 over ``[rho | phi]``
    motion_prior: tuple[int, Arr, Arr] | None = None

    @property
    def centre_w(self) -> Arr:
        return inv_se3(self.T_c_w)[:3, 3]


class SlamMap:
    """Keyframes by id and map points by index (arrays grow by doubling)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.lock = threading.RLock()
        self.keyframes: dict[int, Keyframe] = {}
        self._next_kf = 0
        self.n = 0
        self.pos = np.zeros((capacity, 3))
        self.desc = np.zeros((capacity, 32), np.uint8)
        self.valid = np.zeros(capacity, bool)
        self.visible = np.zeros(capacity, np.int64)
        self.found = np.zeros(capacity, np.int64)
        self.first_kf = np.zeros(capacity, np.int64)
        self.ref_dist = np.ones(capacity)  # distance at which the point was created
        self.ref_octave = np.zeros(capacity, np.int64)  # octave of the creating keypoint
        self.obs: list[dict[int, int]] = []

    # ---- keyframes
    def new_keyframe_id(self) -> int:
        with self.lock:
            self._next_kf += 1
            return self._next_kf - 1

    def add_keyframe(self, kf: Keyframe) -> None:
        with self.lock:
            self.keyframes[kf.id] = kf

    def good_keyframes(self) -> list[Keyframe]:
        return [kf for kf in self.keyframes.values() if not kf.bad]

    # ---- points
    def _grow(self, need: int) -> None:
        cap = len(self.pos)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in ("pos", "desc", "valid", "visible", "found", "first_kf", "ref_dist", "ref_octave"):
            old = getattr(self, name)
            arr = np.zeros((new, *old.shape[1:]), old.dtype)
            arr[:cap] = old
            setattr(self, name, arr)
        self.ref_dist[cap:] = 1.0

    def add_points(self, X_w: Arr, desc: NDArray[np.uint8], kf_a: Keyframe, idx_a: NDArray[np.intp],
                   kf_b: Keyframe, idx_b: NDArray[np.intp]) -> NDArray[np.int64]:
        """New points seen by two keyframes (keypoint indices ``idx_a``, ``idx_b``); returns their ids."""
        with self.lock:
            k = len(X_w)
            ids = np.arange(self.n, self.n + k, dtype=np.int64)
            self._grow(self.n + k)
            self.pos[ids] = X_w
            self.desc[ids] = desc
            self.valid[ids] = True
            self.visible[ids] = 1
            self.found[ids] = 1
            self.first_kf[ids] = kf_b.id
            self.ref_dist[ids] = np.maximum(np.linalg.norm(X_w - kf_b.centre_w, axis=1), 1e-6)
            self.ref_octave[ids] = kf_b.feats.octave[idx_b]
            for ia, ib in zip(idx_a.tolist(), idx_b.tolist(), strict=True):
                self.obs.append({kf_a.id: ia, kf_b.id: ib})
            kf_a.point_ids[idx_a] = ids
            kf_b.point_ids[idx_b] = ids
            self.n += k
            return ids

    def add_observations(self, kf: Keyframe) -> None:
        """Register every point the keyframe's ``point_ids`` name as observed by it."""
        with self.lock:
            idx = np.flatnonzero(kf.point_ids >= 0)
            pids = kf.point_ids[idx]
            ok = self.valid[pids]
            kf.point_ids[idx[~ok]] = -1
            for pid, i in zip(pids[ok].tolist(), idx[ok].tolist(), strict=True):
                self.obs[pid][kf.id] = i
            self.desc[pids[ok]] = kf.feats.desc[idx[ok]]  # the newest view matches the next frames best

    def erase_point(self, pid: int) -> None:
        with self.lock:
            if not self.valid[pid]:
                return
            self.valid[pid] = False
            for kid, i in self.obs[pid].items():
                kf = self.keyframes.get(kid)
                if kf is not None and kf.point_ids[i] == pid:
                    kf.point_ids[i] = -1
            self.obs[pid] = {}

    def erase_observation(self, pid: int, kf_id: int) -> None:
        with self.lock:
            i = self.obs[pid].pop(kf_id, None)
            kf = self.keyframes.get(kf_id)
            if i is not None and kf is not None and kf.point_ids[i] == pid:
                kf.point_ids[i] = -1
            if len(self.obs[pid]) < 2:
                self.erase_point(pid)

    def replace_point(self, old: int, new: int) -> None:
        """Merge point ``old`` into ``new`` (loop fusion): ``old``'s observations move to ``new``."""
        with self.lock:
            if old == new or not self.valid[old] or not self.valid[new]:
                return
            for kid, i in list(self.obs[old].items()):
                kf = self.keyframes.get(kid)
                if kf is None or kf.point_ids[i] != old:
                    continue
                if kid in self.obs[new]:
                    kf.point_ids[i] = -1
                else:
                    kf.point_ids[i] = new
                    self.obs[new][kid] = i
            self.visible[new] += self.visible[old]
            self.found[new] += self.found[old]
            self.obs[old] = {}
            self.valid[old] = False

    def set_bad(self, kf: Keyframe) -> None:
        """Take a keyframe out of the map (keyframe culling): its observations go, it stays as ``bad``."""
        with self.lock:
            kf.bad = True
            for i in np.flatnonzero(kf.point_ids >= 0).tolist():
                self.erase_observation(int(kf.point_ids[i]), kf.id)
            for other in self.keyframes.values():
                other.covis.pop(kf.id, None)
            kf.covis = {}

    def n_obs(self, pids: NDArray[np.int64]) -> NDArray[np.int64]:
        return np.fromiter(map(len, map(self.obs.__getitem__, pids.tolist())), dtype=np.int64, count=len(pids))

    # ---- covisibility
    def covisible(self, kf: Keyframe, n: int) -> list[Keyframe]:
        """The ``n`` keyframes sharing most points with ``kf`` (most first)."""
        with self.lock:
            pids = kf.point_ids[kf.point_ids >= 0]
            # one C-level count over the keyframe ids of all observations (same counts and order as a loop)
            counter: Counter[int] = Counter(chain.from_iterable(map(self.obs.__getitem__, pids.tolist())))
            counter.pop(kf.id, None)
            kf.covis = dict(counter)
            out = []
            for kid, _ in counter.most_common():
                other = self.keyframes.get(kid)
                if other is not None and not other.bad:
                    out.append(other)
                if len(out) >= n:
                    break
            return out

    def tracked_points(self, kf: Keyframe, min_obs: int = 2) -> int:
        """Points of ``kf`` observed by at least ``min_obs`` keyframes."""
        with self.lock:
            pids = kf.point_ids[kf.point_ids >= 0]
            return int(np.count_nonzero(self.n_obs(pids) >= min_obs))

    def median_depth(self, kf: Keyframe) -> float:
        with self.lock:
            pids = kf.point_ids[kf.point_ids >= 0]
            if len(pids) == 0:
                return 1.0
            X = self.pos[pids] @ kf.T_c_w[:3, :3].T + kf.T_c_w[:3, 3]
            return float(np.median(X[:, 2]))
