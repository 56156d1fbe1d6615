"""The tracker's fast paths against plain reference implementations on synthetic data: the window
matcher and grid bucketing."""

from __future__ import annotations

import numpy as np
import pytest

from fusionkit.plugins.orb_tracker.features import Features, bucket_keypoints, hamming
from fusionkit.plugins.orb_tracker.matching import match_windowed, unique_best


def _reference_match(uv: np.ndarray, desc: np.ndarray, feats: Features, radius: np.ndarray,
                     oct_lo: np.ndarray, oct_hi: np.ndarray, max_dist: int, ratio: float,
                     available: np.ndarray | None, ratio_same_level: bool) -> set[tuple[int, int]]:
    """Every keypoint tested against every query, one query at a time: of the 24 nearest keypoints (any
    octave), those in the window and the octave range."""
    qs, ts, ds = [], [], []
    for i in range(len(uv)):
        d2 = ((feats.un - uv[i]) ** 2).sum(1)
        nearest = np.zeros(len(d2), dtype=bool)
        nearest[np.argsort(d2, kind="stable")[:24]] = True
        cand = np.flatnonzero(nearest & (d2 <= radius[i] ** 2) & (feats.octave >= oct_lo[i])
                              & (feats.octave <= oct_hi[i]))
        if available is not None:
            cand = cand[available[cand]]
        if len(cand) == 0:
            continue
        dist = hamming(np.broadcast_to(desc[i], (len(cand), 32)), feats.desc[cand])
        order = np.lexsort((d2[cand], dist))
        best = dist[order[0]]
        if len(cand) > 1:
            second = dist[order[1]]
            same = feats.octave[cand[order[0]]] == feats.octave[cand[order[1]]]
            if not best < ratio * second and (same or not ratio_same_level):
                continue
        if best <= max_dist:
            qs.append(i)
            ts.append(int(cand[order[0]]))
            ds.append(int(best))
    q, t, _ = unique_best(np.array(qs, np.intp), np.array(ts, np.intp), np.array(ds, np.int64))
    return set(zip(q.tolist(), t.tolist(), strict=True))


@pytest.mark.parametrize("seed,ratio,same_level,use_available", [(0, 0.8, True, True), (1, np.inf, False, False),
                                                                 (2, 0.9, False, True)])
def test_grid_matcher_equals_the_brute_force_reference(seed: int, ratio: float, same_level: bool,
                                                       use_available: bool) -> None:
    rng = np.random.default_rng(seed)
    n, m = 1000, 700
    un = rng.uniform([-20.0, -10.0], [770.0, 490.0], (n, 2))  # undistorted pixels run past the image
    octave = rng.choice(8, n, p=np.array([0.3, 0.2, 0.15, 0.1, 0.08, 0.07, 0.05, 0.05])).astype(np.int32)
    base = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    feats = Features(un, un, octave, np.ones(n, np.float32), base)
    # queries: noisy copies of some keypoints (with flipped descriptor bits), and unrelated ones
    src = rng.choice(n, m, replace=False)
    uv = un[src] + rng.normal(0.0, 3.0, (m, 2))
    uv[: m // 5] = rng.uniform([0.0, 0.0], [752.0, 480.0], (m // 5, 2))
    desc = base[src].copy()
    flips = rng.random((m, 32, 8)) < 0.08
    desc ^= np.packbits(flips, axis=2).reshape(m, 32)
    octq = octave[src].astype(np.int64)
    radius = 4.0 * 1.2 ** octq * rng.choice([1.0, 4.0, 15.0], m)
    available = rng.random(n) > 0.2 if use_available else None
    q, t = match_windowed(uv, desc, feats, radius, oct_lo=octq - 1, oct_hi=octq + 1, max_dist=100, ratio=ratio,
                          available=available, ratio_same_level=same_level)
    got = set(zip(q.tolist(), t.tolist(), strict=True))
    want = _reference_match(uv, desc, feats, radius, octq - 1, octq + 1, 100, ratio, available, same_level)
    assert len(want) > 200  # the case is not trivial
    assert got == want


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_grid_window_search_gives_the_k_d_trees_matches(seed: int) -> None:
    """The cell-grid search against the k-d tree reference (``use_tree``), array for array, where the tree's
    order decides: crowded windows (more than 24 keypoints), keypoints at equal distances (duplicated
    positions), equal descriptor distances (few distinct descriptors), windows outside the image."""
    rng = np.random.default_rng(seed)
    n, m = 900, 800
    un = rng.uniform([-20.0, -10.0], [770.0, 490.0], (n, 2))
    un[:250] = rng.uniform([100.0, 100.0], [160.0, 140.0], (250, 2))  # a crowded patch
    un[250:300] = un[300:350]  # keypoints at the same place (equal distances to any query)
    un[350:380] = np.round(un[350:380])
    octave = rng.integers(0, 8, n).astype(np.int32)
    palette = rng.integers(0, 256, (12, 32), dtype=np.uint8)  # few descriptors: many equal distances
    base = palette[rng.integers(0, 12, n)]
    feats = Features(un, un, octave, np.ones(n, np.float32), base)
    src = rng.integers(0, n, m)
    uv = un[src] + rng.normal(0.0, 4.0, (m, 2))
    uv[:40] = np.round(uv[:40])  # symmetric to the rounded keypoints
    uv[40:60] = rng.uniform([-400.0, -400.0], [1200.0, 900.0], (20, 2))
    uv[60] = [1e300, -1e300]
    desc = palette[rng.integers(0, 12, m)].copy()
    desc[::3, 0] ^= 1
    octq = octave[src].astype(np.int64)
    radius = rng.choice([4.0, 10.0, 30.0, 60.0], m) * 1.2 ** octq
    available = rng.random(n) > 0.1
    n_cases = 0
    for ratio, same_level, avail, lo in ((0.8, True, available, octq - 1), (np.inf, False, None, octq - 1),
                                         (0.9, False, available, None), (0.75, True, None, octq - 2)):
        kw = {"oct_lo": lo, "oct_hi": None if lo is None else lo + 2, "max_dist": 100, "ratio": ratio,
              "available": avail, "ratio_same_level": same_level}
        q, t = match_windowed(uv, desc, feats, radius, **kw)  # type: ignore[arg-type]
        q_ref, t_ref = match_windowed(uv, desc, feats, radius, use_tree=True, **kw)  # type: ignore[arg-type]
        assert q.tolist() == q_ref.tolist() and t.tolist() == t_ref.tolist()
        n_cases += len(q)
    assert n_cases > 400  # the cases are not trivial


def test_grid_matcher_empty_inputs() -> None:
    feats = Features(np.array([[10.0, 10.0]]), np.array([[10.0, 10.0]]), np.zeros(1, np.int32),
                     np.ones(1, np.float32), np.zeros((1, 32), np.uint8))
    q, t = match_windowed(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), feats, np.zeros(0))
    assert len(q) == len(t) == 0
    q, t = match_windowed(np.array([[11.0, 10.0]]), np.zeros((1, 32), np.uint8), feats, np.array([2.0]))
    assert q.tolist() == [0] and t.tolist() == [0]
    q, _ = match_windowed(np.array([[14.0, 10.0]]), np.zeros((1, 32), np.uint8), feats, np.array([2.0]))
    assert len(q) == 0  # outside the window


def test_bucketing_keeps_the_strongest_of_each_cell_then_the_strongest_left() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform([0.0, 0.0], [752.0, 480.0], (1200, 2))
    xy[:400] = rng.uniform([0.0, 0.0], [90.0, 60.0], (400, 2))  # one crowded corner
    resp = np.round(rng.uniform(0, 1, 1200), 2).astype(np.float32)  # with ties
    keep = bucket_keypoints(xy, resp, 1000, 752, 480, 16, 8)
    assert len(keep) == 1000 and np.all(np.diff(keep) > 0)
    cell = (np.minimum(xy[:, 1] * 8 / 480, 7).astype(int) * 16 + np.minimum(xy[:, 0] * 16 / 752, 15).astype(int))
    quota = -(-1000 // 128)
    first = []  # reference: the quota strongest of each cell (ties by index) ...
    for c in range(128):
        idx = np.flatnonzero(cell == c)
        first += idx[np.argsort(-resp[idx], kind="stable")[:quota]].tolist()
    rest = np.setdiff1d(np.arange(1200), first)  # ... then the strongest of the rest
    fill = rest[np.argsort(-resp[rest], kind="stable")[: 1000 - len(first)]]
    assert len(first) < 1000
    assert keep.tolist() == sorted(first + fill.tolist())


def test_lattice_undistortion_is_the_camera_models_bit_for_bit() -> None:
    """ORB keypoints lie on one lattice per pyramid level; the table gives exactly the camera model's ideal
    pixels there, and positions off the lattice (or of a level beyond the table) go to the model."""
    import cv2

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.plugins.orb_tracker.features import OrbExtractor, lattice_undistortion

    K = np.array([[300.0, 0.0, 161.3], [0.0, 298.0, 119.7], [0.0, 0.0, 1.0]])
    cam = CameraModel(K, "pinhole", np.array([-0.28, 0.074, 1.9e-4, 1.8e-5]))
    rng = np.random.default_rng(5)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (0, 0), 1.5)
    feats = OrbExtractor(500).extract(img, cam)
    assert len(feats) > 300 and len(set(feats.octave.tolist())) >= 6  # (a small image: few on the top level)
    assert np.array_equal(feats.un, cam.undistort_px(feats.px))
    lattice = lattice_undistortion(cam, 320, 240, 1.2, 8)
    s = lattice.scale[feats.octave]
    assert np.array_equal(np.rint(feats.px / s[:, None]).astype(np.float32) * s[:, None], feats.px)  # on it
    px = feats.px.copy()
    px[::3] += 0.25  # off the lattice
    octave = feats.octave.copy()
    octave[1::7] = 9  # a level the table does not have
    assert np.array_equal(lattice.undistort(px, octave), cam.undistort_px(px))


def test_match_pairs_equals_a_per_query_reference() -> None:
    """The packed-key sort of match_pairs against a plain loop: per query, the pair of least distance (the
    lower train index on ties) if it passes the ceiling and the ratio to the next; then one per train."""
    from fusionkit.plugins.orb_tracker.matching import match_pairs

    rng = np.random.default_rng(7)
    palette = rng.integers(0, 256, (40, 32), dtype=np.uint8)  # few descriptors: many equal distances
    dq, dt = palette[rng.integers(0, 40, 300)], palette[rng.integers(0, 40, 400)]
    dt[::2, 5] ^= 3
    qi = rng.integers(0, 300, 6000).astype(np.intp)
    ti = rng.integers(0, 400, 6000).astype(np.intp)
    pairs = np.unique(np.stack([qi, ti], axis=1), axis=0)
    perm = rng.permutation(len(pairs))  # in any order
    qi, ti = pairs[perm, 0], pairs[perm, 1]
    for ratio, max_dist in ((0.9, 50), (0.75, 100), (2.0, 256)):  # (2: ties for the best pass)
        q, t = match_pairs(dq, dt, qi, ti, ratio=ratio, max_dist=max_dist)
        rq, rt, rd = [], [], []
        for i in np.unique(qi).tolist():
            cand = np.sort(ti[qi == i])
            d = hamming(np.broadcast_to(dq[i], (len(cand), 32)), dt[cand])
            o = np.lexsort((cand, d))
            second = d[o[1]] if len(cand) > 1 else 10_000
            if d[o[0]] <= max_dist and d[o[0]] < ratio * second:
                rq.append(i)
                rt.append(int(cand[o[0]]))
                rd.append(int(d[o[0]]))
        want_q, want_t, _ = unique_best(np.array(rq, np.intp), np.array(rt, np.intp), np.array(rd, np.int64))
        assert len(want_q) > 20
        assert q.tolist() == want_q.tolist() and t.tolist() == want_t.tolist()
