"""Profiling reports from ``profile.csv`` (``fusionkit run --profile``): the study's Tables 9, C.10, C.11.

Per node: cycle durations (one cycle = one ``process`` call) with mean, 5th and 95th percentile and the
expected maximum frequency ``1 / mean``; and the call hierarchy of the node's named tasks with totals
and their share of the node's cycle time.

A node that emits synchronously runs its subscribers inside its own cycle; the router records that
cycle inclusive of them.  Here each cycle's *own* time subtracts the cycles of other nodes nested in
it (found from the recorded start times and durations), so a node is not charged for its consumers.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.errors import InputError
from fusionkit.io.atomic import atomic_write_text

__all__ = ["NodeProfile", "TaskRow", "profile_rows", "read_profile", "summarize_profile", "write_profile_report"]

Mat = NDArray[np.float64]


@dataclass(frozen=True)
class TaskRow:
    """One named task of a node: totals over the run and its share of the node's cycle time."""

    path: str
    calls: int
    total_s: float
    mean_s: float
    p5_s: float
    p95_s: float
    pct_of_cycle: float

    @property
    def depth(self) -> int:
        return self.path.count("/")


@dataclass
class NodeProfile:
    """Cycle statistics of one node and its task hierarchy (parents before children)."""

    node: str
    cycles_s: Mat  # own time of each cycle
    inclusive_s: Mat  # as recorded, including nested nodes
    tasks: list[TaskRow] = field(default_factory=list)

    @property
    def mean_s(self) -> float:
        return float(np.mean(self.cycles_s)) if len(self.cycles_s) else float("nan")

    def pct(self, q: float) -> float:
        return float(np.percentile(self.cycles_s, q)) if len(self.cycles_s) else float("nan")

    @property
    def max_hz(self) -> float:
        """Expected maximum frequency: cycles per second if the node did nothing else, 1 / mean."""
        m = self.mean_s
        return 1.0 / m if m > 0 else float("inf")


def read_profile(path: str | Path) -> tuple[list[str], list[str], Mat, Mat]:
    """``node``, ``path``, ``start_s``, ``duration_s`` columns of a profile csv."""
    path = Path(path)
    nodes: list[str] = []
    paths: list[str] = []
    start: list[float] = []
    dur: list[float] = []
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = csv.reader(f)
            header = next(rows, None)
            if header != ["node", "path", "start_s", "duration_s"]:
                raise InputError(f"{path}:1: expected the header node,path,start_s,duration_s, got {header!r}")
            for lineno, row in enumerate(rows, 2):
                if not row:
                    continue
                if len(row) != 4:
                    raise InputError(f"{path}:{lineno}: expected 4 columns (node,path,start_s,duration_s), "
                                     f"got {len(row)}")
                try:
                    s, d = float(row[2]), float(row[3])
                except ValueError:
                    raise InputError(f"{path}:{lineno}: expected numbers for start_s and duration_s, "
                                     f"got {row[2]!r}, {row[3]!r}") from None
                if not (math.isfinite(s) and math.isfinite(d)) or d < 0:
                    raise InputError(f"{path}:{lineno}: expected a finite start and a duration >= 0")
                nodes.append(row[0])
                paths.append(row[1])
                start.append(s)
                dur.append(d)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return nodes, paths, np.array(start), np.array(dur)


def _own_cycle_times(start: Mat, dur: Mat) -> Mat:
    """Each cycle's duration minus the cycles that ran inside it (directly nested ones only)."""
    order = np.lexsort((-dur, start))
    own = dur.copy()
    stack: list[int] = []
    for k in order.tolist():
        while stack and start[k] >= start[stack[-1]] + dur[stack[-1]]:
            stack.pop()
        if stack:
            own[stack[-1]] -= dur[k]
        stack.append(k)
    return np.maximum(own, 0.0)


def summarize_profile(path: str | Path) -> list[NodeProfile]:
    """Per node cycle statistics and task hierarchy from a profile csv."""
    nodes, paths, start, dur = read_profile(path)
    if not nodes:
        raise InputError(f"{path}: no timing records (was the run made with --profile?)")
    node_arr = np.array(nodes)
    path_arr = np.array(paths)
    is_cycle = path_arr == "cycle"
    own = np.full(len(dur), np.nan)
    # cycles nest only within one thread: nodes timed off the main thread are named node@thread
    thread_of = np.array([n.partition("@")[2] for n in nodes])
    for th in sorted(set(thread_of.tolist())):
        sel = is_cycle & (thread_of == th)
        own[sel] = _own_cycle_times(start[sel], dur[sel])
    out = []
    for node in sorted(set(nodes)):
        m = node_arr == node
        cyc = m & is_cycle
        prof = NodeProfile(node, own[cyc], dur[cyc])
        cycle_total = float(np.sum(own[cyc]))
        task_paths = sorted(set(path_arr[m & ~is_cycle].tolist()))
        rows: dict[str, TaskRow] = {}
        for tp in task_paths:
            d = dur[m & (path_arr == tp)]
            rows[tp] = TaskRow(tp, len(d), float(d.sum()), float(d.mean()), float(np.percentile(d, 5)),
                               float(np.percentile(d, 95)),
                               float(d.sum() / cycle_total * 100.0) if cycle_total > 0 else float("nan"))
        prof.tasks = _tree_order(rows)
        out.append(prof)
    return out


def _tree_order(rows: dict[str, TaskRow]) -> list[TaskRow]:
    """Parents before their children; siblings by total time, largest first."""
    children: dict[str, list[TaskRow]] = {}
    for r in rows.values():
        parent = r.path.rpartition("/")[0]
        if parent and parent not in rows:
            parent = ""
        children.setdefault(parent, []).append(r)
    ordered: list[TaskRow] = []

    def walk(parent: str) -> None:
        for r in sorted(children.get(parent, []), key=lambda r: -r.total_s):
            ordered.append(r)
            walk(r.path)

    walk("")
    return ordered


def profile_rows(profiles: list[NodeProfile]) -> list[dict[str, Any]]:
    """Rows of ``profile_summary.csv``: one ``cycle`` row per node, then its tasks."""
    rows: list[dict[str, Any]] = []
    for p in profiles:
        rows.append({"node": p.node, "path": "cycle", "depth": 0, "calls": len(p.cycles_s),
                     "total_s": float(np.sum(p.cycles_s)), "mean_s": p.mean_s, "p5_s": p.pct(5),
                     "p95_s": p.pct(95), "pct_of_cycle": 100.0, "max_hz": p.max_hz,
                     "inclusive_mean_s": float(np.mean(p.inclusive_s)) if len(p.inclusive_s) else float("nan")})
        for t in p.tasks:
            rows.append({"node": p.node, "path": t.path, "depth": t.depth + 1, "calls": t.calls,
                         "total_s": t.total_s, "mean_s": t.mean_s, "p5_s": t.p5_s, "p95_s": t.p95_s,
                         "pct_of_cycle": t.pct_of_cycle, "max_hz": "", "inclusive_mean_s": ""})
    return rows


def write_profile_report(profiles: list[NodeProfile], out: str | Path, *, plots: bool = True) -> dict[str, Path]:
    """``profile_summary.csv`` and ``profile_hist.png`` (cycle-duration histogram per node)."""
    import io

    out = Path(out)
    files: dict[str, Path] = {}
    rows = profile_rows(profiles)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "profile_summary.csv", buf.getvalue())
    files["csv"] = out / "profile_summary.csv"
    if plots:
        from fusionkit.eval.plots import figure, save_figure

        with_cycles = [p for p in profiles if len(p.cycles_s)]
        if with_cycles:
            fig, axs = figure(len(with_cycles), 1, size=(8.0, 2.6 * len(with_cycles)), squeeze=False)
            for ax, p in zip(axs[:, 0], with_cycles, strict=True):
                us = p.cycles_s * 1e6
                ax.hist(us, bins=60, color="tab:blue", alpha=0.8)
                for q, ls in ((5, ":"), (95, ":")):
                    ax.axvline(p.pct(q) * 1e6, color="k", ls=ls, lw=0.8)
                ax.axvline(p.mean_s * 1e6, color="tab:red", lw=1.0, label=f"mean {p.mean_s * 1e6:.1f} us")
                ax.set_title(f"{p.node}: {len(us)} cycles, p5/p95 dotted", fontsize=9)
                ax.set_xlabel("cycle duration (own time) [us]")
                ax.legend(loc="best", fontsize=8)
            files["hist"] = save_figure(fig, out / "profile_hist.png")
    return files
