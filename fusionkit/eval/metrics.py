"""ATE, RPE, scale, drift, coverage and NEES of an estimated trajectory against a reference.

Conventions follow evo (github.com/MichaelGrupp/evo) so the numbers agree with it:

* association: for each pose of the shorter trajectory, the nearest-in-time pose of the longer one
  within ``max_diff_s`` (ties go to the earlier pose);
* ATE translation: ``|p_ref - S p_est|`` after alignment ``S``; rotation: the angle of
  ``R_est^T R_ref``;
* RPE between poses ``i`` and ``j``: ``E = (T_ref_i^-1 T_ref_j)^-1 (T_est_i^-1 T_est_j)``, translation
  ``|t(E)|`` and rotation angle of ``R(E)``; consecutive pairs start at the first pose, the next pair
  starts where the last one ended.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fusionkit.core.frames import Sim3
from fusionkit.errors import InputError

__all__ = [
    "Coverage",
    "DeltaSpec",
    "Drift",
    "Poses",
    "RpeResult",
    "Stats",
    "ape",
    "associate",
    "coverage",
    "drift",
    "nees",
    "parse_delta",
    "rpe",
    "rpe_pairs",
]

Mat = NDArray[np.float64]
DeltaUnit = Literal["m", "s", "f"]


@dataclass(frozen=True)
class Stats:
    """Summary of an error array (same definitions as evo's ``get_all_statistics``)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @staticmethod
    def of(err: Mat) -> Stats:
        e = np.asarray(err, dtype=float)
        if e.size == 0:
            nan = float("nan")
            return Stats(nan, nan, nan, nan, nan, nan, 0)
        return Stats(float(np.sqrt(np.mean(e * e))), float(np.mean(e)), float(np.median(e)),
                     float(np.std(e)), float(np.min(e)), float(np.max(e)), int(e.size))

    def as_dict(self) -> dict[str, float]:
        return {"rmse": self.rmse, "mean": self.mean, "median": self.median, "std": self.std,
                "min": self.min, "max": self.max, "n": self.n}


@dataclass(frozen=True)
class Poses:
    """Times (ns), positions (N, 3) and rotation matrices (N, 3, 3) ``R_world_body``."""

    t_ns: NDArray[np.int64]
    p: Mat
    R: Mat

    def __len__(self) -> int:
        return len(self.t_ns)

    @staticmethod
    def from_quat(t_ns: NDArray[np.int64], p: Mat, quat_xyzw: Mat) -> Poses:
        q = np.asarray(quat_xyzw, dtype=float).reshape(-1, 4)
        R = Rotation.from_quat(q).as_matrix() if len(q) else np.zeros((0, 3, 3))
        return Poses(np.asarray(t_ns, dtype=np.int64), np.asarray(p, dtype=float).reshape(-1, 3), R)

    def take(self, idx: NDArray[np.intp]) -> Poses:
        return Poses(self.t_ns[idx], self.p[idx], self.R[idx])

    def transformed(self, S: Sim3) -> Poses:
        """``S`` applied to every pose (rotation unscaled, translation scaled): evo's Sim(3) alignment."""
        return Poses(self.t_ns, S.apply(self.p), S.R @ self.R)

    def planar(self) -> Poses:
        """Projected on the x-y plane: z = 0 and only the yaw (``atan2(R10, R00)``) kept."""
        yaw = np.arctan2(self.R[:, 1, 0], self.R[:, 0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.zeros_like(self.R)
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        p = self.p.copy()
        p[:, 2] = 0.0
        return Poses(self.t_ns, p, R)

    def path_length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.p, axis=0), axis=1)))


def associate(t_a_ns: NDArray[np.int64], t_b_ns: NDArray[np.int64], max_diff_s: float,
              offset_b_s: float = 0.0) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(ia, ib)`` of matched poses: for each pose of the shorter trajectory, the nearest pose
    of the other within ``max_diff_s`` (``offset_b_s`` is added to ``t_b`` first).  Returned in the
    order of the shorter trajectory's poses."""
    a = np.asarray(t_a_ns, dtype=np.int64)
    b = np.asarray(t_b_ns, dtype=np.int64) + round(offset_b_s * 1e9)
    max_ns = round(max_diff_s * 1e9)
    swap = len(b) <= len(a)  # evo iterates over the shorter one (the second when equal)
    short, long_ = (b, a) if swap else (a, b)
    if len(short) == 0 or len(long_) == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    order = np.argsort(long_, kind="stable")
    ls = long_[order]
    idx = np.searchsorted(ls, short, side="right")
    hi = np.minimum(idx, len(ls) - 1)
    diff_ub = ls[hi] - short
    lo = np.maximum(hi - 1, 0)
    diff_lb = np.where(hi > 0, short - ls[lo], np.iinfo(np.int64).max)
    in_range = (short >= ls[0] - max_ns) & (short <= ls[-1] + max_ns)
    less = diff_ub < diff_lb
    for k in np.nonzero(in_range & (diff_ub == diff_lb) & (diff_ub <= max_ns))[0]:
        # an exact tie in nanoseconds: decide it in float seconds, as evo (and any tool reading the
        # file's decimal seconds) does; int / int is correctly rounded, like parsing the text
        sh, up, dn = int(short[k]) / 10**9, int(ls[hi[k]]) / 10**9, int(ls[lo[k]]) / 10**9
        less[k] = (up - sh) < (sh - dn)
    use_ub = in_range & (diff_ub <= max_ns) & less
    use_lb = in_range & ~use_ub & (diff_lb <= max_ns) & (diff_lb <= diff_ub)
    ok = use_ub | use_lb
    i_short = np.nonzero(ok)[0]
    i_long = order[np.where(use_ub, hi, lo)[ok]]
    if swap:
        return i_long.astype(np.intp), i_short.astype(np.intp)
    return i_short.astype(np.intp), i_long.astype(np.intp)


def rotation_angles_rad(R: Mat) -> Mat:
    """Angle (rad, in [0, pi]) of each rotation matrix in an (N, 3, 3) stack.

    ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``: accurate near 0 and near pi, unlike ``arccos``.
    """
    if len(R) == 0:
        return np.zeros(0)
    s = 0.5 * np.sqrt((R[:, 2, 1] - R[:, 1, 2]) ** 2 + (R[:, 0, 2] - R[:, 2, 0]) ** 2
                      + (R[:, 1, 0] - R[:, 0, 1]) ** 2)
    c = 0.5 * (R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0)
    return np.asarray(np.arctan2(s, c))


def _T(R: Mat) -> Mat:
    return np.transpose(R, (0, 2, 1))


def ape(est: Poses, ref: Poses) -> tuple[Mat, Mat]:
    """Per-pose translation error (m) and rotation error (rad) of associated, aligned poses."""
    e_t = np.linalg.norm(ref.p - est.p, axis=1)
    e_R = _T(est.R) @ ref.R  # R_est^T R_ref
    return e_t, rotation_angles_rad(e_R)


@dataclass(frozen=True)
class DeltaSpec:
    """An RPE step: ``value`` metres of path (``m``), seconds (``s``) or frames (``f``)."""

    value: float
    unit: DeltaUnit

    def __str__(self) -> str:
        v = int(self.value) if float(self.value).is_integer() else self.value
        return f"{v}{self.unit}"


_DELTA_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(m|s|f|frames?)\s*$")


def parse_delta(text: str) -> DeltaSpec:
    """``"10m"``, ``"1s"``, ``"5f"`` -> DeltaSpec; anything else is an InputError."""
    m = _DELTA_RE.match(text)
    if not m:
        raise InputError(f"RPE delta {text!r}: expected a positive number with a unit, e.g. 10m (metres "
                         "of path), 1s (seconds) or 5f (frames)")
    value = float(m.group(1))
    unit: DeltaUnit = "f" if m.group(2).startswith("f") else m.group(2)  # type: ignore[assignment]
    if value <= 0 or (unit == "f" and not value.is_integer()):
        raise InputError(f"RPE delta {text!r}: expected a positive {'whole ' if unit == 'f' else ''}number")
    return DeltaSpec(value, unit)


def _path_all_pairs(p: Mat, delta_m: float, tol_m: float) -> NDArray[np.intp]:
    """Every pose ``i`` paired with the later pose whose path distance from it is nearest ``delta_m``
    (the first such pose on a tie), kept when within ``tol_m`` of it."""
    D = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    n = len(D)
    i = np.arange(n - 1)
    k = np.searchsorted(D, D[i] + delta_m, side="left")
    best = np.full(len(i), -1, dtype=np.intp)
    best_err = np.full(len(i), np.inf)
    # the nearest path distance is at k - 1 or k; look one further each way for rounding, and take the
    # first index of a run of equal distances (a standstill), as an argmin over the whole tail does
    for off in (-2, -1, 0, 1):
        j = k + off
        ok = (j > i) & (j < n)
        jj = np.where(ok, j, i + 1)
        jj = np.maximum(np.searchsorted(D, D[jj], side="left"), i + 1)
        err = np.abs((D[jj] - D[i]) - delta_m)
        better = ok & ((err < best_err) | ((err == best_err) & (jj < best)))
        best = np.where(better, jj, best)
        best_err = np.where(better, err, best_err)
    keep = (best >= 0) & (best_err <= tol_m)
    return np.stack([i[keep], best[keep]], axis=1).astype(np.intp)


def rpe_pairs(poses: Poses, delta: DeltaSpec, *, all_pairs: bool = False,
              rel_tol: float = 0.1) -> NDArray[np.intp]:
    """(K, 2) index pairs ``(i, j)`` of the RPE segments of ``poses``.

    Consecutive mode: the first segment starts at pose 0; a segment ends at the first pose where the
    path travelled (``m``, summed step by step), the time elapsed (``s``) or the frame count (``f``)
    reaches ``delta``; the next one starts there.  ``all_pairs``: every pose starts a segment, ending
    ``delta`` later (``s``, ``f``) or at the pose whose path distance is nearest ``delta`` within
    ``rel_tol * delta`` (``m``, as evo).
    """
    n = len(poses)
    if n < 2:
        return np.zeros((0, 2), dtype=np.intp)
    if delta.unit == "f":
        k = int(delta.value)
        if all_pairs:
            i = np.arange(0, n - k)
            return np.stack([i, i + k], axis=1).astype(np.intp)
        ids = np.arange(0, n, k)
    elif delta.unit == "s":
        t = poses.t_ns
        d_ns = round(delta.value * 1e9)
        if all_pairs:
            jj = np.searchsorted(t, t + d_ns, side="left")
            ok = jj < n
            return np.stack([np.nonzero(ok)[0], jj[ok]], axis=1).astype(np.intp)
        out = [0]
        while True:
            nxt = int(np.searchsorted(t, t[out[-1]] + d_ns, side="left"))
            if nxt >= n:
                break
            out.append(max(nxt, out[-1] + 1))
        ids = np.array(out)
    else:
        if all_pairs:
            return _path_all_pairs(poses.p, float(delta.value), rel_tol * float(delta.value))
        steps = np.linalg.norm(np.diff(poses.p, axis=0), axis=1).tolist()
        out = [0]
        acc = 0.0
        d = float(delta.value)
        for k, step in enumerate(steps, start=1):  # summed step by step, as evo does
            acc += step
            if acc >= d:
                out.append(k)
                acc = 0.0
        ids = np.array(out)
    return np.stack([ids[:-1], ids[1:]], axis=1).astype(np.intp)


@dataclass(frozen=True)
class RpeResult:
    """RPE for one delta: translation (m) and rotation (rad) errors of each segment."""

    delta: DeltaSpec
    pairs: NDArray[np.intp]
    trans_m: Mat
    rot_rad: Mat
    ref_length_m: Mat  # path length of the reference over each segment

    @property
    def trans(self) -> Stats:
        return Stats.of(self.trans_m)

    @property
    def rot_deg(self) -> Stats:
        return Stats.of(np.degrees(self.rot_rad))

    @property
    def trans_pct_of_length(self) -> float:
        """Translation error per metre of reference path, %: the segments' errors over their path lengths,
        summed (a length-weighted mean), so that segments of a standing start, with next to no path,
        cannot blow it up (a per-segment mean of ratios printed 4e11 % there)."""
        total = float(np.sum(self.ref_length_m))
        return float(np.sum(self.trans_m) / total * 100.0) if total > 0 else float("nan")


def _relative(P: Poses, i: NDArray[np.intp], j: NDArray[np.intp]) -> tuple[Mat, Mat]:
    """``T_i^-1 T_j`` for each pair: rotation (K, 3, 3) and translation (K, 3)."""
    Ri_T = _T(P.R[i])
    return Ri_T @ P.R[j], (Ri_T @ (P.p[j] - P.p[i])[..., None])[..., 0]


def rpe(est: Poses, ref: Poses, delta: DeltaSpec, *, pairs_from: Literal["est", "ref"] = "est",
        all_pairs: bool = False) -> RpeResult:
    """RPE of associated poses for one delta; segments are cut on ``pairs_from`` (evo: est)."""
    pairs = rpe_pairs(est if pairs_from == "est" else ref, delta, all_pairs=all_pairs)
    i, j = pairs[:, 0], pairs[:, 1]
    Rq, tq = _relative(ref, i, j)
    Rp, tp = _relative(est, i, j)
    # E = Q_rel^-1 P_rel: t(E) = Rq^T (tp - tq), whose norm is |tp - tq|; R(E) = Rq^T Rp
    trans = np.linalg.norm(tp - tq, axis=1)
    rot = rotation_angles_rad(_T(Rq) @ Rp)
    steps = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref.p, axis=0), axis=1))])
    return RpeResult(delta, pairs, trans, rot, steps[j] - steps[i])


@dataclass(frozen=True)
class Drift:
    """End-point error after aligning the first poses, against the reference's path length."""

    path_length_m: float
    end_error_m: float

    @property
    def pct_of_distance(self) -> float:
        return self.end_error_m / self.path_length_m * 100.0 if self.path_length_m > 0 else float("nan")


def drift(est: Poses, ref: Poses) -> Drift:
    """Drift of associated poses: align the first pose, measure the last one."""
    T_ref0 = np.eye(4)
    T_est0 = np.eye(4)
    T_ref0[:3, :3], T_ref0[:3, 3] = ref.R[0], ref.p[0]
    T_est0[:3, :3], T_est0[:3, 3] = est.R[0], est.p[0]
    T = T_ref0 @ np.linalg.inv(T_est0)
    p_end = T[:3, :3] @ est.p[-1] + T[:3, 3]
    return Drift(ref.path_length_m(), float(np.linalg.norm(p_end - ref.p[-1])))


@dataclass(frozen=True)
class Coverage:
    """How much of the reference's time span has estimates."""

    span_s: float
    covered_s: float
    largest_gap_s: float
    largest_gap_start_s: float  # seconds from the reference's start
    gap_threshold_s: float
    gaps: list[tuple[float, float]] = field(default_factory=list)  # (start, length) s from ref start

    @property
    def fraction(self) -> float:
        return self.covered_s / self.span_s if self.span_s > 0 else float("nan")


def coverage(t_est_ns: NDArray[np.int64], t_ref_ns: NDArray[np.int64], gap_s: float | None = None) -> Coverage:
    """Fraction of ``[first, last]`` reference time with estimates no further apart than ``gap_s``.

    ``gap_s`` defaults to three times the estimate's median pose interval.  The stretches before the
    first and after the last estimate count as gaps when longer than ``gap_s``.
    """
    t0, t1 = int(np.min(t_ref_ns)), int(np.max(t_ref_ns))
    te = np.sort(np.asarray(t_est_ns, dtype=np.int64))
    inside = te[(te >= t0) & (te <= t1)]
    if gap_s is None:
        gap_s = 3.0 * float(np.median(np.diff(te))) / 1e9 if len(te) > 1 else 0.0
    span = (t1 - t0) / 1e9
    if len(inside) == 0:
        return Coverage(span, 0.0, span, 0.0, gap_s, [(0.0, span)])
    edges = np.concatenate([[t0], inside, [t1]])
    d = np.diff(edges) / 1e9
    is_gap = d > gap_s
    gaps = [(float((edges[k] - t0) / 1e9), float(d[k])) for k in np.nonzero(is_gap)[0]]
    k = int(np.argmax(d))
    return Coverage(span, float(np.sum(d[~is_gap])), float(d[k]), float((edges[k] - t0) / 1e9), gap_s, gaps)


def nees(est: Poses, ref: Poses, cov: Mat, S: Sim3) -> tuple[Mat, Mat | None]:
    """Normalized estimation error squared of aligned, associated poses.

    ``cov``: (N, 3, 3) position or (N, 6, 6) (x, y, z, rx, ry, rz; rotation in the body's tangent
    space) covariances of the *unaligned* estimate; positions are rotated and scaled by ``S``.
    Returns position NEES (3 DoF) and, for 6x6 input, orientation NEES (3 DoF).
    """
    C = np.asarray(cov, dtype=float)
    Cp = C[:, :3, :3]
    Cp = (S.s**2) * np.einsum("ij,njk,lk->nil", S.R, Cp, S.R)
    e = est.p - ref.p
    nees_p = np.einsum("ni,ni->n", e, np.linalg.solve(Cp, e[..., None])[..., 0])
    if C.shape[1] < 6:
        return nees_p, None
    dth = Rotation.from_matrix(np.einsum("nji,njk->nik", est.R, ref.R)).as_rotvec()
    Cr = C[:, 3:6, 3:6]
    nees_r = np.einsum("ni,ni->n", dth, np.linalg.solve(Cr, dth[..., None])[..., 0])
    return nees_p, nees_r
