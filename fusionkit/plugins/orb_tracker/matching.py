"""Descriptor matching, all vectorized: windowed search (projection), and brute force with ratio test.

Distances are Hamming distances between 256-bit ORB descriptors (0..256).  ORB-SLAM's thresholds:
50 for a confident match, 100 for a match guided by a good geometric prediction.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from fusionkit.plugins.orb_tracker.features import Features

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


#: Side of the cells of a frame's keypoint grid (ideal pixels): the window search's bins.
GRID_CELL_PX = 8.0


class _KeypointGrid:
    """A frame's keypoints binned in square cells, sorted by cell: the keypoints of a run of cells in
    one row of the grid are one contiguous slice of ``order``."""

    def __init__(self, un: NDArray[np.float64], octave: NDArray[np.int32], cell: float = GRID_CELL_PX) -> None:
        self.cell = cell
        self.x0 = float(un[:, 0].min())
        self.y0 = float(un[:, 1].min())
        cx = ((un[:, 0] - self.x0) / cell).astype(np.int64)
        cy = ((un[:, 1] - self.y0) / cell).astype(np.int64)
        self.gw = int(cx.max()) + 1
        self.gh = int(cy.max()) + 1
        cid = cy * self.gw + cx
        self.order = np.argsort(cid, kind="stable")
        self.start = np.zeros(self.gw * self.gh + 1, dtype=np.int64)
        np.cumsum(np.bincount(cid, minlength=self.gw * self.gh), out=self.start[1:])
        self.x = un[self.order, 0].copy()
        self.y = un[self.order, 1].copy()
        self.octave = octave[self.order]


def _tree(feats: Features) -> cKDTree:
    tree = getattr(feats, "_tree", None)
    if tree is None:
        tree = cKDTree(feats.un) if len(feats) else None
        feats._tree = tree  # type: ignore[attr-defined]
    return tree


def _grid(feats: Features) -> _KeypointGrid:
    grid = getattr(feats, "_grid", None)
    if grid is None:
        grid = _KeypointGrid(feats.un, feats.octave)
        feats._grid = grid  # type: ignore[attr-defined]
    return grid


def _candidates_kdtree(tree: cKDTree, uv: NDArray[np.float64], radius: NDArray[np.float64], k: int,
                       n: int, r_max: float) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """The ``k`` nearest keypoints of each query within ``r_max`` (k-d tree), ``(M, k)`` distances (inf:
    none) and indices.  (The tree's order of keypoints at equal distances depends on ``r_max``, which
    prunes its search: a subset of queries gives the same rows only with the same ``r_max``.)"""
    # the nearest few first; only queries whose few all lie in the window ask for all k
    k0 = min(k, 8)
    d_px, idx = tree.query(uv, k=k0, distance_upper_bound=r_max)
    d_px = np.asarray(d_px, dtype=np.float64).reshape(len(uv), k0)
    idx = np.asarray(idx).reshape(len(uv), k0)
    if k > k0:
        more = np.flatnonzero(d_px[:, -1] <= radius)
        d_px = np.hstack([d_px, np.full((len(uv), k - k0), np.inf)])
        idx = np.hstack([idx, np.full((len(uv), k - k0), n, dtype=idx.dtype)])
        if len(more):
            d2, i2 = tree.query(uv[more], k=k, distance_upper_bound=r_max)
            d_px[more] = np.asarray(d2).reshape(len(more), k)
            idx[more] = np.asarray(i2).reshape(len(more), k)
    return d_px, idx


def _match_rows_tree(uv: NDArray[np.float64], desc: NDArray[np.uint8], feats: Features,
                     radius: NDArray[np.float64], oct_lo: NDArray[np.int64] | None,
                     oct_hi: NDArray[np.int64] | None, available: NDArray[np.bool_] | None, k: int,
                     max_dist: int, ratio: float, ratio_same_level: bool,
                     r_max: float) -> tuple[NDArray[np.bool_], IntArr, NDArray[np.int64]]:
    """Per query: (matched, best keypoint, its distance), candidates from the k-d tree (the reference).

    The candidates of a query fill a row of ``k`` columns in the tree's order of distance; the best and
    second best are taken by one ``argsort`` of the row, so equal descriptor distances go to whichever
    the sort puts first.
    """
    d_px, idx = _candidates_kdtree(_tree(feats), uv, radius, k, len(feats), r_max)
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
    return (best <= max_dist) & passes, idx_c[rows, order[:, 0]], best


def _match_rows_grid(uv: NDArray[np.float64], desc: NDArray[np.uint8], feats: Features,
                     radius: NDArray[np.float64], oct_lo: NDArray[np.int64] | None,
                     oct_hi: NDArray[np.int64] | None, available: NDArray[np.bool_] | None, k: int,
                     max_dist: int, ratio: float, ratio_same_level: bool) -> tuple[NDArray[np.bool_], IntArr,
                                                                                NDArray[np.int64], IntArr]:
    """:func:`_match_rows_tree`'s answer from the cell grid, for the queries where it is certain.

    The keypoints in a query's window are read from the grid cells it covers.  Where at most ``k`` lie in
    the window, the tree's ``k`` nearest hold them all, and the best candidate and the second distance
    follow from the distances alone, whatever their order, unless two candidates tie for the best (or,
    with ``ratio_same_level``, for the second, on different octaves).  Those queries, the ones with more
    than ``k`` keypoints in the window and the ones with a keypoint at the tree's distance bound are
    returned in the fourth array, for the tree to answer.
    """
    grid = _grid(feats)
    m = len(uv)
    r_max = float(np.max(radius))
    pad = radius * (1.0 + 1e-9) + 1e-9  # cell ranges a little wide: the exact test comes after
    inv = 1.0 / grid.cell

    def cells(c: NDArray[np.float64], sign: float, origin: float, size: int) -> NDArray[np.int64]:
        # cell index of the window's edge, clipped to [-1, size] before the integer cast (far points)
        return np.clip(np.floor((c + sign * pad - origin) * inv), -1, size).astype(np.int64)

    cx_lo = np.maximum(cells(uv[:, 0], -1.0, grid.x0, grid.gw), 0)
    cx_hi = np.minimum(cells(uv[:, 0], 1.0, grid.x0, grid.gw), grid.gw - 1)
    cy_lo = np.maximum(cells(uv[:, 1], -1.0, grid.y0, grid.gh), 0)
    cy_hi = np.minimum(cells(uv[:, 1], 1.0, grid.y0, grid.gh), grid.gh - 1)
    finite = np.asarray(np.isfinite(uv).all(axis=1), dtype=bool)
    n_rows = np.where((cx_hi >= cx_lo) & finite, np.maximum(cy_hi - cy_lo + 1, 0), 0)
    # one span of cell-sorted keypoints per (query, cell row), then one pair per keypoint of the span
    span_q = np.repeat(np.arange(m), n_rows)
    first_span = np.cumsum(n_rows) - n_rows
    base = (cy_lo[span_q] + (np.arange(len(span_q)) - first_span[span_q])) * grid.gw
    a = grid.start[base + cx_lo[span_q]]
    lens = grid.start[base + cx_hi[span_q] + 1] - a
    pair_q = np.repeat(span_q, lens)
    pos = np.repeat(a - (np.cumsum(lens) - lens), lens) + np.arange(len(pair_q))
    # distances as the tree computes them: the square root of (u - x)^2 + (v - y)^2
    dx = np.ascontiguousarray(uv[:, 0]).take(pair_q) - grid.x.take(pos)
    dy = np.ascontiguousarray(uv[:, 1]).take(pair_q) - grid.y.take(pos)
    d = np.sqrt(dx * dx + dy * dy)
    inside = d <= radius.take(pair_q)
    unsure = np.logical_not(finite)
    unsure[pair_q[inside & (d >= r_max * (1.0 - 1e-12))]] = True  # at the tree's bound (it keeps d < r_max)
    cand = inside.copy()
    if oct_lo is not None and oct_hi is not None:
        o = grid.octave.take(pos)
        cand &= (o >= oct_lo.take(pair_q)) & (o <= oct_hi.take(pair_q))
    if available is not None:
        cand &= available.take(grid.order).take(pos)
    count = np.bincount(pair_q, weights=inside, minlength=m).astype(np.int64)
    crowded = count > k
    if crowded.any():
        # more than k keypoints in the window: the tree keeps the k nearest, found here by sorting the
        # pairs of those queries by query and distance; a tie between the k-th and the next is left open
        sel = np.flatnonzero(inside & crowded.take(pair_q))
        key = pair_q[sel] * (2.0 * r_max + 2.0) + d[sel]  # (rounding may merge keys, never swap them)
        by_key = np.argsort(key)
        sq, key = pair_q[sel[by_key]], key[by_key]
        n_in = count[crowded]  # the crowded queries come in increasing order, each with its pairs
        rank = np.arange(len(sq)) - np.repeat(np.cumsum(n_in) - n_in, n_in)
        last = np.flatnonzero(rank == k - 1)  # the k-th nearest (every crowded query has a k+1-th)
        unsure[sq[last[key[last] == key[last + 1]]]] = True
        cand[sel[by_key[rank >= k]]] = False
    keep = np.flatnonzero(cand)
    pq, pj = pair_q.take(keep), grid.order.take(pos.take(keep))
    best = np.full(m, 10_000, dtype=np.int64)
    second = np.full(m, 10_000, dtype=np.int64)
    t = np.zeros(m, dtype=np.intp)
    if len(pq):
        x = np.bitwise_xor(np.take(np.ascontiguousarray(desc).view(np.uint64), pq, axis=0),
                           np.take(np.ascontiguousarray(feats.desc).view(np.uint64), pj, axis=0))
        c = np.bitwise_count(x)
        hd = c[:, 0].astype(np.int64) + c[:, 1] + c[:, 2] + c[:, 3]
        # the pairs come grouped by query: minima by segments
        starts = np.flatnonzero(np.r_[True, pq[1:] != pq[:-1]])
        gq = pq[starts]
        best[gq] = np.minimum.reduceat(hd, starts)
        is_min = hd == best[pq]
        n_min = np.bincount(pq[is_min], minlength=m)
        t[pq[is_min]] = pj[is_min]
        unsure |= (n_min >= 2) & (best <= max_dist)  # a tie for the best: the sort's order decides
        hd2 = np.where(is_min, 10_000, hd)
        second[gq] = np.minimum.reduceat(hd2, starts)
        passes = (best < ratio * second) | (second >= 10_000)
        if ratio_same_level:
            is2 = (hd2 == second[pq]) & (second[pq] < 10_000)
            same2 = is2 & (feats.octave[pj] == feats.octave[t[pq]])
            n2 = np.bincount(pq[is2], minlength=m)
            ns = np.bincount(pq[same2], minlength=m)
            # the second's octave decides only when the ratio fails; with several seconds on mixed
            # octaves, which one the sort puts first decides
            unsure |= (ns > 0) & (ns < n2) & ~passes & (best <= max_dist)
            passes |= ns == 0
    else:
        passes = np.ones(m, dtype=bool)
    return (best <= max_dist) & passes, t, best, np.flatnonzero(unsure)


def match_windowed(uv: NDArray[np.float64], desc: NDArray[np.uint8], feats: Features,
                   radius: NDArray[np.float64], *, oct_lo: NDArray[np.int64] | None = None,
                   oct_hi: NDArray[np.int64] | None = None, max_dist: int = TH_HIGH, ratio: float = 0.9,
                   available: NDArray[np.bool_] | None = None, k: int = 24,
                   ratio_same_level: bool = False, use_tree: bool = False) -> tuple[IntArr, IntArr]:
    """Match M predicted positions (ideal pixels, with descriptors) to the frame's keypoints nearby.

    A candidate is one of the ``k`` keypoints nearest to ``uv[i]`` that lies within ``radius[i]`` and,
    when given, has an octave in ``[oct_lo[i], oct_hi[i]]``; the best is kept if its distance is at
    most ``max_dist`` and below ``ratio`` times the second best (with ``ratio_same_level``, only when
    both are on the same pyramid level, as ORB-SLAM does).  Each keypoint goes to one query at most.
    The windows are read from a cell grid of the keypoints, and a k-d tree answers the queries the grid
    leaves open (:func:`_match_rows_grid`); ``use_tree`` answers them all by the tree (the reference:
    the matches are the same).
    Returns (query indices, keypoint indices).
    """
    empty = np.zeros(0, dtype=np.intp)
    if len(feats) == 0 or len(uv) == 0:
        return empty, empty
    k = min(k, len(feats))
    r_max = float(np.max(radius))
    args = (oct_lo, oct_hi, available, k, max_dist, ratio, ratio_same_level)
    if use_tree or k < 2:
        ok, t, best = _match_rows_tree(uv, desc, feats, radius, *args, r_max)
    else:
        ok, t, best, unsure = _match_rows_grid(uv, desc, feats, radius, *args)
        if len(unsure):
            lo = None if oct_lo is None else oct_lo[unsure]
            hi = None if oct_hi is None else oct_hi[unsure]
            ok[unsure], t[unsure], best[unsure] = _match_rows_tree(
                uv[unsure], desc[unsure], feats, radius[unsure], lo, hi, available, k, max_dist, ratio,
                ratio_same_level, r_max)
    q = np.flatnonzero(ok)
    q, t, _ = unique_best(q, t[q], best[q])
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
    x = np.bitwise_xor(np.take(np.ascontiguousarray(desc_q).view(np.uint64), qi, axis=0),
                       np.take(np.ascontiguousarray(desc_t).view(np.uint64), ti, axis=0))
    c = np.bitwise_count(x)
    d = c[:, 0].astype(np.int64) + c[:, 1] + c[:, 2] + c[:, 3]
    # by query, distance, train index (lexsort((ti, d, qi))'s order): one sort of the three packed in an int64
    nt = int(ti.max()) + 1
    key = (qi.astype(np.int64) * 257 + d) * nt + ti
    key.sort()
    qs = key // (257 * nt)
    ds = key // nt - qs * 257
    ts = key - (key // nt) * nt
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
