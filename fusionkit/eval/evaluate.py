"""One evaluation: associate, align, and every metric of :mod:`fusionkit.eval.metrics` at once."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import Sim3
from fusionkit.errors import InputError
from fusionkit.eval.align import ALIGNMENTS, align
from fusionkit.eval.metrics import (
    Coverage,
    DeltaSpec,
    Drift,
    Poses,
    RpeResult,
    Stats,
    ape,
    associate,
    coverage,
    drift,
    nees,
    rpe,
)
from fusionkit.io.trajectory import Trajectory

__all__ = ["EvalOptions", "EvalResult", "evaluate"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvalOptions:
    """How to compare: association, alignment, RPE steps, planar mode, coverage gap."""

    align: str = "se3"
    align_first_n: int | None = None
    max_diff_s: float = 0.01
    offset_s: float = 0.0
    deltas: tuple[DeltaSpec, ...] = (DeltaSpec(1.0, "s"),)
    pairs_from: Literal["est", "ref"] = "est"
    all_pairs: bool = False
    planar: bool = False
    gap_s: float | None = None


@dataclass
class EvalResult:
    """Everything one evaluation measured; ``est``/``ref`` are the associated (aligned) poses."""

    options: EvalOptions
    n_est: int
    n_ref: int
    est: Poses
    ref: Poses
    alignment: Sim3
    ate_m: NDArray[np.float64]
    ate_rot_rad: NDArray[np.float64]
    rpes: list[RpeResult]
    coverage: Coverage
    drift: Drift
    sim3_scale: float | None
    nees_pos: NDArray[np.float64] | None = None
    nees_rot: NDArray[np.float64] | None = None
    nees_dof: int = 3  # of the position NEES (3, or 2 in planar mode)
    notes: list[str] = field(default_factory=list)
    names: dict[str, str] = field(default_factory=dict)

    @property
    def ate(self) -> Stats:
        return Stats.of(self.ate_m)

    @property
    def ate_rot_deg(self) -> Stats:
        return Stats.of(np.degrees(self.ate_rot_rad))

    @property
    def scale_error_pct(self) -> float | None:
        """Estimate lengths against truth lengths from the Sim(3) fit, % (+: estimate too long)."""
        return None if self.sim3_scale is None else (1.0 / self.sim3_scale - 1.0) * 100.0

    def as_dict(self) -> dict[str, Any]:
        a = self.alignment
        out: dict[str, Any] = {
            "names": self.names,
            "options": {"align": self.options.align, "align_first_n": self.options.align_first_n,
                        "max_diff_s": self.options.max_diff_s, "offset_s": self.options.offset_s,
                        "planar": self.options.planar, "pairs_from": self.options.pairs_from,
                        "all_pairs": self.options.all_pairs},
            "poses": {"estimate": self.n_est, "reference": self.n_ref, "matched": len(self.est)},
            "alignment": {"scale": a.s, "R": a.R.tolist(), "t_m": a.t.tolist()},
            "ate_m": self.ate.as_dict(),
            "ate_rot_deg": self.ate_rot_deg.as_dict(),
            "rpe": [{"delta": str(r.delta), "pairs": len(r.pairs), "trans_m": r.trans.as_dict(),
                     "rot_deg": r.rot_deg.as_dict(), "trans_pct_of_length": r.trans_pct_of_length}
                    for r in self.rpes],
            "sim3_scale": self.sim3_scale,
            "scale_error_pct": self.scale_error_pct,
            "drift": {"path_length_m": self.drift.path_length_m, "end_error_m": self.drift.end_error_m,
                      "pct_of_distance": self.drift.pct_of_distance},
            "coverage": {"span_s": self.coverage.span_s, "covered_s": self.coverage.covered_s,
                         "fraction": self.coverage.fraction, "largest_gap_s": self.coverage.largest_gap_s,
                         "largest_gap_start_s": self.coverage.largest_gap_start_s,
                         "gap_threshold_s": self.coverage.gap_threshold_s, "gaps": self.coverage.gaps},
            "notes": self.notes,
        }
        if self.nees_pos is not None:
            out["nees_pos"] = {**Stats.of(self.nees_pos).as_dict(), "dof": self.nees_dof}
        if self.nees_rot is not None:
            out["nees_rot"] = Stats.of(self.nees_rot).as_dict()
        return out


def _poses(traj: Trajectory) -> Poses:
    order = np.argsort(traj.t_ns, kind="stable")
    if not np.all(order == np.arange(len(order))):
        log.warning("trajectory is not in time order; sorted it")
    return Poses.from_quat(traj.t_ns[order], traj.p_m[order], traj.quat_xyzw[order])


def evaluate(est: Trajectory, ref: Trajectory, options: EvalOptions | None = None, *,
             covariance: NDArray[np.float64] | None = None, names: dict[str, str] | None = None) -> EvalResult:
    """Compare ``est`` with ``ref``.

    :param covariance: (N, 3, 3) or (N, 6, 6) per pose of ``est`` (same order, time-sorted), for NEES;
        without it NEES is skipped with a note.
    """
    o = options or EvalOptions()
    names = dict(names or {})
    est_name, ref_name = names.get("est", "estimate"), names.get("ref", "reference")
    if o.align not in ALIGNMENTS:
        raise InputError(f"unknown alignment {o.align!r}; expected one of {', '.join(ALIGNMENTS)}")
    if len(est) == 0:
        raise InputError(f"{est_name}: no poses")
    if len(ref) == 0:
        raise InputError(f"{ref_name}: no poses")
    E = _poses(est)
    R = _poses(ref)
    ie, ir = associate(E.t_ns, R.t_ns, o.max_diff_s, -o.offset_s)
    if len(ie) == 0:
        raise InputError(
            f"{est_name} ({E.t_ns[0] / 1e9:.3f}..{E.t_ns[-1] / 1e9:.3f} s) and {ref_name} "
            f"({R.t_ns[0] / 1e9:.3f}..{R.t_ns[-1] / 1e9:.3f} s): no poses within {o.max_diff_s} s of each "
            "other (no overlapping time; try --max-diff or --offset)")
    Em, Rm = E.take(ie), R.take(ir)
    if o.planar:
        Em, Rm = Em.planar(), Rm.planar()
    if len(Em) < 2:
        raise InputError(f"{est_name} vs {ref_name}: only {len(Em)} associated pose; need at least 2")
    S = align(o.align, Em.p, Rm.p, Em.R, Rm.R, first_n=o.align_first_n)
    Ea = Em.transformed(S)
    ate_t, ate_r = ape(Ea, Rm)
    rpes = [rpe(Ea, Rm, d, pairs_from=o.pairs_from, all_pairs=o.all_pairs) for d in o.deltas]
    notes: list[str] = []
    for r in rpes:
        if len(r.pairs) == 0:
            notes.append(f"RPE {r.delta}: the trajectory is shorter than one step; no pairs")
    sim3: float | None = None
    if o.align == "sim3":
        sim3 = S.s
    elif len(Em) >= 3:
        try:
            from fusionkit.eval.align import umeyama

            sim3 = umeyama(Em.p, Rm.p, with_scale=True).s
        except InputError as exc:
            notes.append(f"scale: no Sim(3) fit ({exc})")
    res = EvalResult(o, len(E), len(R), Ea, Rm, S, ate_t, ate_r, rpes,
                     coverage(E.t_ns, R.t_ns, o.gap_s), drift(Em, Rm), sim3, notes=notes, names=names)
    if covariance is not None:
        C = np.asarray(covariance, dtype=float)
        if len(C) != len(est) or C.shape[1:] not in ((3, 3), (6, 6)):
            raise InputError(f"covariance: expected {len(est)} matrices of 3x3 or 6x6, got shape {C.shape}")
        order = np.argsort(est.t_ns, kind="stable")
        C = C[order][ie]
        if o.planar:  # x, y only (2 DoF); the projected orientation has no covariance to match
            C2 = C[:, :2, :2]
            e = Ea.p[:, :2] - Rm.p[:, :2]
            Rz = S.R[:2, :2]
            C2 = (S.s**2) * (Rz @ C2 @ Rz.T)
            try:
                res.nees_pos = np.einsum("ni,ni->n", e, np.linalg.solve(C2, e[..., None])[..., 0])
                res.nees_dof = 2
            except np.linalg.LinAlgError:
                notes.append("NEES: skipped, a pose covariance is singular")
            notes.append("NEES: planar mode, position x, y only (2 DoF)")
        else:
            try:
                res.nees_pos, res.nees_rot = nees(Ea, Rm, C, S)
            except np.linalg.LinAlgError:
                notes.append("NEES: skipped, a pose covariance is singular")
    else:
        notes.append("NEES: skipped, the estimate has no covariance (TUM/KITTI files carry none; "
                     "pass --cov FILE)")
    return res
