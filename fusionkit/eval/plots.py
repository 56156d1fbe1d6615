"""PNG plots for reports (matplotlib's Agg canvas: no display, no global pyplot state)."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit.io.atomic import atomic_write_bytes

__all__ = ["figure", "save_figure"]


def figure(nrows: int = 1, ncols: int = 1, *, size: tuple[float, float] = (8.0, 6.0), **kw: Any) -> tuple[Any, Any]:
    """A new Agg figure and its axes (``Figure.subplots``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` as PNG atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def _t(t_ns: np.ndarray, t0: int) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - t0) / 1e9


def eval_plots(res: Any, out: Path, prefix: str = "eval") -> dict[str, Path]:
    """XY plane (truth and estimate), ATE over time, per-axis positions and, with covariance, NEES."""
    from scipy.stats import chi2

    files: dict[str, Path] = {}
    t0 = int(res.ref.t_ns[0])
    t = _t(res.est.t_ns, t0)
    est_name, ref_name = res.names.get("est", "estimate"), res.names.get("ref", "reference")

    def one(name: str, draw: Callable[[], Any]) -> None:
        fig = draw()
        files[name] = save_figure(fig, out / f"{prefix}_{name}.png")

    def xy() -> Any:
        fig, ax = figure(size=(7.0, 7.0))
        ax.plot(res.ref.p[:, 0], res.ref.p[:, 1], "k-", lw=1.2, label=f"truth ({Path(ref_name).name})")
        ax.plot(res.est.p[:, 0], res.est.p[:, 1], "-", color="tab:red", lw=1.0,
                label=f"estimate ({Path(est_name).name}), {res.options.align} aligned")
        ax.plot(res.ref.p[0, 0], res.ref.p[0, 1], "ko", ms=5)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title(f"XY plane, ATE RMSE {res.ate.rmse:.4g} m")
        return fig

    def err() -> Any:
        fig, ax = figure(size=(9.0, 4.0))
        ax.plot(t, res.ate_m, "-", color="tab:red", lw=1.0, label="ATE")
        ax.axhline(res.ate.rmse, color="k", ls="--", lw=0.8, label=f"RMSE {res.ate.rmse:.4g} m")
        ax.set_xlabel("time since truth start [s]")
        ax.set_ylabel("position error [m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        return fig

    def axes() -> Any:
        fig, axs = figure(3, 1, size=(9.0, 7.0), sharex=True)
        tr = _t(res.ref.t_ns, t0)
        for k, name in enumerate("xyz"):
            axs[k].plot(tr, res.ref.p[:, k], "k-", lw=1.0, label="truth")
            axs[k].plot(t, res.est.p[:, k], "-", color="tab:red", lw=1.0, label="estimate")
            axs[k].set_ylabel(f"{name} [m]")
            axs[k].grid(True, alpha=0.3)
        axs[0].legend(loc="best", fontsize=8)
        axs[2].set_xlabel("time since truth start [s]")
        return fig

    one("xy", xy)
    one("error", err)
    one("axes", axes)
    if res.nees_pos is not None:
        def nees() -> Any:
            fig, ax = figure(size=(9.0, 4.0))
            dof = res.nees_dof
            ax.semilogy(t, res.nees_pos, "-", lw=0.8, label=f"position NEES ({dof} DoF)")
            if res.nees_rot is not None:
                ax.semilogy(t, res.nees_rot, "-", lw=0.8, label="orientation NEES (3 DoF)")
            lo, hi = chi2.ppf([0.025, 0.975], dof)
            ax.axhline(dof, color="k", lw=0.8, label=f"expected ({dof})")
            ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label="95% band of one sample")
            ax.set_xlabel("time since truth start [s]")
            ax.set_ylabel("NEES")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
            return fig

        one("nees", nees)
    return files
