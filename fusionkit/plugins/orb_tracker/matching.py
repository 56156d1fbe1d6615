"""Descriptor matching, all vectorized: windowed search (projection), and brute force with ratio test.

Distances are Hamming distances between 256-bit ORB descriptors (0..256).  ORB-SLAM's thresholds:
50 for a confident match, 100 for a match guided by a good geometric prediction.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from fusionkit.plugins.orb_tracker.features import Features, hamming

__all__ = [
    "TH_HIGH",
    "TH_LOW",
    "match_brute_force",
    "match_pairs",
    "match_windowed",
    "orientation_consistent",
    "unique_best",
]

TH_LOW = 50
TH_HIGH = 100

IntArr = NDArray[np.intp]


def unique_best(q: IntArr, t: IntArr, dist: NDArray[np.int64]) -> tuple[IntArr, IntArr, NDArray[np.int64]]:
    """Keep, for each train index claimed by several queries, only the closest pair."""
    if len(q) == 0:
        return q, t, dist
    d = np.asarray(dist, dtype=np.int64)
    span = int(d.max()) - int(d.min()) + 1
    order = np.argsort(t.astype(np.int64) * span + (d - d.min()), kind="stable")  # by t, then distance
    t_sorted = t[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = t_sorted[1:] != t_sorted[:-1]
    keep = order[first]
    return q[keep], t[keep], dist[keep]


def _tree(feats: Features) -> cKDTree:
    tree = getattr(feats, "_tree", None)
    if tree is None:
        tree = cKDTree(feats.un) if len(feats) else None
        feats._tree = tree  # type: ignore[attr-defined]
    return tree


def match_windowed(uv: NDArray[np.float64], desc: NDArray[np.uint8], feats: Features,
                   radius: NDArray[np.float64], *, oct_lo: NDArray[np.int64] | None = None,
                   oct_hi: NDArray[np.int64] | None = None, max_dist: int = TH_HIGH, ratio: float = 0.9,
                   available: NDArray[np.bool_] | None = None, k: int = 24,
                   ratio_same_level: bool = False) -> tuple[IntArr, IntArr]:
    """Match M predicted positions (ideal pixels, with descriptors) to the frame's keypoints nearby.

    A candidate lies within ``radius[i]`` of ``uv[i]`` and, when given, has an octave in
    ``[oct_lo[i], oct_hi[i]]``; the best is kept if its distance is at most ``max_dist`` and below
    ``ratio`` times the second best (with ``ratio_same_level``, only when both are on the same
    pyramid level, as ORB-SLAM does).  Each keypoint goes to one query at most.
    Returns (query indices, keypoint indices).
    """
    empty = np.zeros(0, dtype=np.intp)
    tree = _tree(feats)
    if tree is None or len(uv) == 0:
        return empty, empty
    k = min(k, len(feats))
    r_max = float(np.max(radius))
    # the nearest few first; only queries whose few all lie in the window ask for all k
    k0 = min(k, 8)
    d_px, idx = tree.query(uv, k=k0, distance_upper_bound=r_max)
    d_px = np.asarray(d_px, dtype=np.float64).reshape(len(uv), k0)
    idx = np.asarray(idx).reshape(len(uv), k0)
    if k > k0:
        more = np.flatnonzero(d_px[:, -1] <= radius)
        d_px = np.hstack([d_px, np.full((len(uv), k - k0), np.inf)])
        idx = np.hstack([idx, np.full((len(uv), k - k0), len(feats), dtype=idx.dtype)])
        if len(more):
            d2, i2 = tree.query(uv[more], k=k, distance_upper_bound=r_max)
            d_px[more] = np.asarray(d2).reshape(len(more), k)
            idx[more] = np.asarray(i2).reshape(len(more), k)
    valid = d_px <= radius[:, None]
    idx_c = np.where(valid, idx, 0)
    if oct_lo is not None and oct_hi is not None:
        o = feats.octave[idx_c]
        valid &= (o >= oct_lo[:, None]) & (o <= oct_hi[:, None])
    if available is not None:
        valid &= available[idx_c]
    # descriptor distances of the candidates in the window only
    vq, vk = np.nonzero(valid)
    dist = np.full(valid.shape, 10_000, dtype=np.int64)
    # (np.take: the same rows as fancy indexing, several times faster for these 2-D gathers)
    x = np.bitwise_xor(np.take(np.ascontiguousarray(desc).view(np.uint64), vq, axis=0),
                       np.take(np.ascontiguousarray(feats.desc).view(np.uint64), idx_c[vq, vk], axis=0))
    c = np.bitwise_count(x)
    dist[vq, vk] = c[:, 0].astype(np.int64) + c[:, 1] + c[:, 2] + c[:, 3]
    order = np.argsort(dist, axis=1)
    rows = np.arange(len(uv))
    best = dist[rows, order[:, 0]]
    second = dist[rows, order[:, 1]] if k > 1 else np.full(len(uv), 10_000)
    passes = (best < ratio * second) | (second >= 10_000)
    if ratio_same_level and k > 1:
        same = feats.octave[idx_c[rows, order[:, 0]]] == feats.octave[idx_c[rows, order[:, 1]]]
        passes |= ~same
    ok = (best <= max_dist) & passes
    q = np.flatnonzero(ok)
    t = idx_c[q, order[q, 0]]
    q, t, _ = unique_best(q, t, best[q])
    return q, t


def match_pairs(desc_q: NDArray[np.uint8], desc_t: NDArray[np.uint8], qi: IntArr, ti: IntArr, *,
                ratio: float = 0.75, max_dist: int = TH_LOW) -> tuple[IntArr, IntArr]:
    """Best match per query among the candidate pairs ``(qi[k], ti[k])`` (a sparse mask), ratio-tested.

    Cheaper than a masked brute force when few pairs are allowed: only those distances are computed.
    The pairs may come in any order (equal distances go to the lower train index).
    """
    empty = np.zeros(0, dtype=np.intp)
    if len(qi) == 0:
        return empty, empty
    d = hamming(desc_q[qi], desc_t[ti])
    order = np.lexsort((ti, d, qi))
    qs, ts, ds = qi[order], ti[order], d[order]
    first = np.ones(len(qs), dtype=bool)
    first[1:] = qs[1:] != qs[:-1]
    starts = np.flatnonzero(first)
    has_second = np.zeros(len(starts), dtype=bool)
    nxt = starts + 1
    has_second[nxt < len(qs)] = ~first[nxt[nxt < len(qs)]]
    second = np.full(len(starts), 10_000, dtype=np.int64)
    second[has_second] = ds[nxt[has_second]]
    best = ds[starts]
    ok = (best <= max_dist) & (best < ratio * second)
    q, t, dd = qs[starts[ok]], ts[starts[ok]], best[ok]
    q, t, _ = unique_best(q, t, dd)
    return q, t


_BF = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)


def match_brute_force(desc_q: NDArray[np.uint8], desc_t: NDArray[np.uint8], *, ratio: float = 0.75,
                      max_dist: int = TH_LOW, mask: NDArray[np.bool_] | None = None) -> tuple[IntArr, IntArr]:
    """All-pairs descriptor matching (cv2) with Lowe's ratio test and a distance ceiling.

    ``mask`` (Q x T, optional) says which pairs may match (e.g. a spatial window or epipolar band).
    """
    empty = np.zeros(0, dtype=np.intp)
    if len(desc_q) == 0 or len(desc_t) < 2:
        return empty, empty
    pairs = _BF.knnMatch(desc_q, desc_t, k=2, mask=None if mask is None else mask.astype(np.uint8))
    q = np.array([m[0].queryIdx for m in pairs if len(m) >= 1], dtype=np.intp)
    t = np.array([m[0].trainIdx for m in pairs if len(m) >= 1], dtype=np.intp)
    d1 = np.array([m[0].distance for m in pairs if len(m) >= 1])
    d2 = np.array([m[1].distance if len(m) == 2 else 10_000 for m in pairs if len(m) >= 1])
    if len(q) == 0:
        return empty, empty
    ok = (d1 <= max_dist) & ((d1 < ratio * d2) | (d2 >= 10_000))
    q, t, d = q[ok], t[ok], np.asarray(d1[ok], dtype=np.int64)
    q, t, _ = unique_best(q, t, d)
    return q, t


def orientation_consistent(angle_q: NDArray[np.float32], angle_t: NDArray[np.float32], bins: int = 30,
                           keep: int = 3) -> NDArray[np.bool_]:
    """Mask of matches whose keypoint rotation falls in the ``keep`` most common of ``bins`` histogram bins.

    A rigid camera motion turns all keypoints of a frame by about the same angle, so outliers stand out.
    """
    if len(angle_q) == 0:
        return np.zeros(0, dtype=bool)
    rot = np.mod(np.asarray(angle_t, float) - np.asarray(angle_q, float), 360.0)
    b = np.minimum((rot * bins / 360.0).astype(np.int64), bins - 1)
    counts = np.bincount(b, minlength=bins)
    top = np.argsort(-counts)[:keep]
    top = top[counts[top] >= 0.1 * counts[top[0]]]
    kept = np.zeros(bins, dtype=bool)
    kept[top] = True
    return kept[b]
