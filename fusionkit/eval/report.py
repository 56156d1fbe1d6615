"""Evaluation reports: ``eval.json`` (every figure), ``eval.md`` (tables and plots), terminal lines."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from fusionkit.eval.evaluate import EvalResult
from fusionkit.io.atomic import atomic_write_text

__all__ = ["eval_rows", "write_eval_report"]


def _f(x: float | None, nd: int = 4) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.{nd}g}" if abs(x) < 1e4 else f"{x:.1f}"


def eval_rows(res: EvalResult) -> list[tuple[str, str]]:
    """The headline figures as (name, value) rows, for the terminal and the report."""
    a, c, d = res.ate, res.coverage, res.drift
    rows = [
        ("poses (est / ref / matched)", f"{res.n_est} / {res.n_ref} / {len(res.est)}"),
        ("alignment", res.options.align + (" (planar x, y, yaw)" if res.options.planar else "")),
        ("ATE RMSE / mean / median / max [m]", f"{_f(a.rmse)} / {_f(a.mean)} / {_f(a.median)} / {_f(a.max)}"),
        ("ATE rotation RMSE [deg]", _f(res.ate_rot_deg.rmse)),
    ]
    for r in res.rpes:
        t = r.trans
        rows.append((f"RPE {r.delta} ({len(r.pairs)} pairs) RMSE / mean / max [m]",
                     f"{_f(t.rmse)} / {_f(t.mean)} / {_f(t.max)}"))
        rows.append((f"RPE {r.delta} rotation RMSE [deg]; per path length [%]",
                     f"{_f(r.rot_deg.rmse)}; {_f(r.trans_pct_of_length)}"))
    rows += [
        ("Sim(3) scale; scale error [%]", f"{_f(res.sim3_scale, 6)}; {_f(res.scale_error_pct)}"),
        ("drift: end error [m] / path [m] / % of distance",
         f"{_f(d.end_error_m)} / {_f(d.path_length_m)} / {_f(d.pct_of_distance)}"),
        ("coverage of truth span [%]", f"{_f(c.fraction * 100.0)} of {_f(c.span_s)} s"),
        ("largest gap [s] (at [s])", f"{_f(c.largest_gap_s)} (at {_f(c.largest_gap_start_s)})"),
    ]
    if res.nees_pos is not None:
        import numpy as np

        rows.append((f"mean position NEES ({res.nees_dof} expected)", _f(float(np.mean(res.nees_pos)))))
        if res.nees_rot is not None:
            rows.append(("mean orientation NEES (3 expected)", _f(float(np.mean(res.nees_rot)))))
    return rows


def write_eval_report(res: EvalResult, out: str | Path, *, plots: bool = True, prefix: str = "eval") -> dict[str, Path]:
    """Write ``{prefix}.json``, ``{prefix}.md`` and (``plots``) the PNGs into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if plots:
        from fusionkit.eval.plots import eval_plots

        files.update(eval_plots(res, out, prefix))
    data: dict[str, Any] = res.as_dict()
    data["plots"] = {k: v.name for k, v in files.items()}
    atomic_write_text(out / f"{prefix}.json", json.dumps(data, indent=2) + "\n")
    files["json"] = out / f"{prefix}.json"
    lines = [f"# Trajectory evaluation: {Path(res.names.get('est', 'estimate')).name}", "",
             f"- estimate: `{res.names.get('est', '?')}`", f"- reference: `{res.names.get('ref', '?')}`",
             f"- association: nearest time within {res.options.max_diff_s} s"
             + (f", offset {res.options.offset_s} s" if res.options.offset_s else ""), "",
             "| figure | value |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in eval_rows(res)]
    if res.coverage.gaps:
        lines += ["", "Gaps longer than "
                  f"{res.coverage.gap_threshold_s:.3g} s (start s from truth start, length s): "
                  + ", ".join(f"{s:.2f} (+{d:.2f})" for s, d in res.coverage.gaps[:20])
                  + (" ..." if len(res.coverage.gaps) > 20 else "")]
    if res.notes:
        lines += ["", "Notes:", *[f"- {n}" for n in res.notes]]
    titles = {"xy": "Truth and estimate in the XY plane", "error": "Position error over time",
              "axes": "Position per axis", "nees": "NEES over time"}
    for key in ("xy", "error", "axes", "nees"):
        if key in files:
            lines += ["", f"## {titles[key]}", "", f"![{key}]({files[key].name})"]
    atomic_write_text(out / f"{prefix}.md", "\n".join(lines) + "\n")
    files["md"] = out / f"{prefix}.md"
    return files
