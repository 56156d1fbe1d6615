"""Run a validated pipeline on a recording: the engine behind ``fusionkit run``.

Writes into the output directory, as the run goes:

* ``trajectory.tum``: every pose of ``output.trajectory``, one flushed line each, as produced;
* ``trajectory_cov.csv``: ``t_s`` and the 36 entries of each pose's 6x6 covariance (x, y, z, rx, ry,
  rz; row-major), streamed beside the trajectory for the poses that carry one (NEES in ``eval``);
* ``trajectory_status.csv``: ``t_s,status`` of each pose ("ok", "initializing", "lost", ...), streamed,
  so evaluation can tell placeholder poses (a tracker not yet initialized) from estimates;
* ``truth.tum``: the recording's ground truth, where it has one (never shown to estimators);
* ``run.json``: inputs, message counts per stream, dropped frames, wall time, time per node;
  written atomically at the end (also when the run fails or is interrupted).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fusionkit import __version__
from fusionkit.core.config import PipelineConfig, load_pipeline, source_of, validate_params
from fusionkit.core.graph import Graph, Router, build_graph
from fusionkit.core.node import RecordingReader
from fusionkit.core.profiling import Profiler
from fusionkit.core.scheduler import Scheduler
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.errors import GraphError, InputError
from fusionkit.io.atomic import atomic_write_text
from fusionkit.io.trajectory import TumStreamWriter, t_ns_to_str
from fusionkit.plugin import Registry, make_registry

__all__ = ["RunResult", "open_reader", "run_pipeline"]

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    """What a run produced (also written as run.json)."""

    summary: dict[str, Any]
    output_dir: Path | None
    poses: list[PoseEstimate] = field(default_factory=list)
    router: Router | None = None


def open_reader(source: str, cfg: PipelineConfig, registry: Registry) -> RecordingReader:
    """Open ``source`` with the configured reader, or the first whose ``probe`` accepts it."""
    name = cfg.input.reader
    if name == "auto":
        matches = sorted((info for info in registry.readers.values() if info.cls.probe(source)),
                         key=lambda i: (-getattr(i.cls, "priority", 0), i.name))
        if not matches:
            known = ", ".join(sorted(registry.readers)) or "none"
            raise InputError(f"{source}: no reader recognises this input (readers: {known}); "
                             "name one in input.reader")
        info = matches[0]
    else:
        info = registry.reader(name)
    cfg_source, located = source_of(cfg)
    conf = validate_params(info.cls.Config, cfg.input.params, source=cfg_source, prefix=["input", "params"],
                           located=located)
    reader: RecordingReader = info.cls(source, conf)
    return reader


def _check_streams(graph: Graph, reader: RecordingReader, source: str) -> dict[str, str]:
    """Map pipeline input streams to the reader's streams, checking presence, type and truth."""
    offered = reader.streams()
    mapping: dict[str, str] = {}
    for sname, decl in graph.config.input.streams.items():
        src = decl.source_in(offered, sname)
        info = offered.get(src)
        if info is None:
            known = ", ".join(sorted(offered)) or "none"
            raise InputError(f"{source}: pipeline stream {sname!r} wants {src!r}, which the recording does not "
                             f"have (it has: {known})")
        want = graph.record_types[decl.type]
        have = graph.record_types.get(info.type_name)
        if have is None or not issubclass(have, want):
            raise InputError(f"{source}: stream {src!r} carries {info.type_name!r} records, "
                             f"pipeline stream {sname!r} expects {decl.type!r}")
        if info.is_truth and not decl.allow_truth:
            raise GraphError(f"{source}: stream {src!r} is ground truth; estimators never see it unless "
                             f"input.streams.{sname}.allow_truth is true")
        mapping[sname] = src
    return mapping


class _PoseLines:
    """Streams one flushed line per pose beside the trajectory (``line`` returns None to skip a pose).

    The file is created with its header at the first line, or at once with ``eager``."""

    def __init__(self, path: Path, header: str, line: Callable[[PoseEstimate], str | None], *,
                 eager: bool = False) -> None:
        self.path, self.header, self.line = path, header, line
        self._f: Any = None
        if eager:
            self._open()

    def _open(self) -> None:
        self._f = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        self._f.write(self.header)
        self._f.flush()

    def write(self, pose: PoseEstimate) -> None:
        text = self.line(pose)
        if text is None:
            return
        if self._f is None:
            self._open()
        self._f.write(text)
        self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def _covariance_line(pose: PoseEstimate) -> str | None:
    C = None if pose.covariance is None else np.asarray(pose.covariance, dtype=float)
    if C is None or C.shape != (6, 6):
        return None
    return t_ns_to_str(pose.t_ns) + "," + ",".join(repr(float(v)) for v in C.ravel()) + "\n"


def _status_line(pose: PoseEstimate) -> str:
    return f"{t_ns_to_str(pose.t_ns)},{pose.status}\n"


class _Progress:
    """A rich progress bar on stderr that appears only once a run has taken a couple of seconds.

    Progress is the fraction of the recording's time span dispatched when the reader knows its span,
    else the fraction of its announced message count.
    """

    def __init__(self, enabled: bool, span: tuple[int, int] | None, total: int | None = None) -> None:
        self.enabled = enabled and ((span is not None and span[1] > span[0]) or bool(total))
        self.span = span if span is not None and span[1] > span[0] else None
        self.total = total
        self.seen = 0
        self.t_start = time.monotonic()
        self._bar: Any = None
        self._task: Any = None
        self._next_check = 0

    def update(self, t_ns: int) -> None:
        if not self.enabled:
            return
        self.seen += 1
        self._next_check -= 1
        if self._next_check > 0:
            return
        self._next_check = 500
        if self.span is not None:
            frac = (t_ns - self.span[0]) / (self.span[1] - self.span[0])
        else:
            frac = self.seen / (self.total or 1)
        frac = min(1.0, max(0.0, frac))
        if self._bar is None:
            if time.monotonic() - self.t_start < 2.0:
                return
            from rich.progress import Progress

            self._bar = Progress(transient=True)
            self._bar.start()
            self._task = self._bar.add_task("running", total=1000)
        self._bar.update(self._task, completed=int(frac * 1000))

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def run_pipeline(
    config: PipelineConfig | str | Path,
    source: str,
    output_dir: str | Path | None,
    *,
    registry: Registry | None = None,
    progress: bool = False,
    profile: bool = False,
    on_pose: Callable[[PoseEstimate], None] | None = None,
    keep_poses: bool = False,
) -> RunResult:
    """Validate ``config``, open ``source``, dispatch every record, write the outputs.

    :param on_pose: called for every pose written to the trajectory (tests, live displays).
    :param keep_poses: also return the trajectory's poses in memory.
    """
    cfg = config if isinstance(config, PipelineConfig) else load_pipeline(config)
    registry = registry if registry is not None else make_registry()
    graph = build_graph(cfg, registry)
    out = Path(output_dir) if output_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    reader = open_reader(source, cfg, registry)
    t_wall0 = time.time()
    t_perf0 = time.perf_counter()
    summary: dict[str, Any] = {
        "fusionkit_version": __version__,
        "pipeline": {"name": cfg.name, "config": source_of(cfg)[0]},
        "input": {"source": source, "reader": type(reader).reader_name},
        "status": "running",
        "started_unix_s": t_wall0,
    }
    result = RunResult(summary, out)
    writer: TumStreamWriter | None = None
    side_writers: list[_PoseLines] = []
    pm = registry.plugin_manager
    prog: _Progress | None = None
    router: Router | None = None
    sched: Scheduler | None = None
    try:
        mapping = _check_streams(graph, reader, source)
        tree = graph.tree
        for parent, child, T in reader.frames():
            if not tree.has_frame(child) or not tree.has_frame(parent):
                tree.set_static(parent, child, np.asarray(T, dtype=float))
        missing = [f for f in cfg.input.frames if not tree.has_frame(f)]
        if missing:
            raise InputError(f"{source}: the recording's calibration has no frame {missing[0]!r} "
                             f"(input.frames expects it)")
        profiler = Profiler(enabled=profile)
        get_calibration = getattr(reader, "calibration", None)  # optional: readers of calibrated recordings
        calibration = get_calibration() if callable(get_calibration) else None
        router = Router(graph, profiler=profiler, tree=tree, output_dir=out, calibration=calibration)
        result.router = router
        if cfg.output.trajectory is not None:
            if out is not None:
                writer = TumStreamWriter(out / "trajectory.tum")
                router.tap(cfg.output.trajectory, writer.write)  # type: ignore[arg-type]
                side_writers = [
                    _PoseLines(out / "trajectory_cov.csv",
                               "# t_s, then the 6x6 covariance of (x, y, z, rx, ry, rz), row-major\n",
                               _covariance_line),
                    _PoseLines(out / "trajectory_status.csv", "# t_s,status\n", _status_line, eager=True),
                ]
                for side in side_writers:
                    router.tap(cfg.output.trajectory, side.write)  # type: ignore[arg-type]
            if keep_poses:
                router.tap(cfg.output.trajectory, result.poses.append)  # type: ignore[arg-type]
            if on_pose is not None:
                router.tap(cfg.output.trajectory, on_pose)  # type: ignore[arg-type]
        if out is not None:
            _write_truth(reader, out)
        sc = cfg.scheduler
        sched = Scheduler(
            [(s, reader.iter_stream(src)) for s, src in mapping.items()],
            reorder_window_ns=int(sc.reorder_window_ms * 1e6), mode=sc.mode, speed=sc.speed,
            max_lag_ns=int(sc.max_lag_ms * 1e6), droppable=frozenset(sc.droppable),
        )
        span_fn = getattr(reader, "span_ns", None)
        offered = reader.streams()
        counts = [offered[src].count for src in mapping.values()]
        total = sum(c for c in counts if c) if all(c is not None for c in counts) else None
        prog = _Progress(progress, span_fn() if callable(span_fn) else None, total)
        if pm is not None:
            pm.hook.fusionkit_on_pipeline_start(pipeline=graph, output_dir=out)
        publish = router.publish
        update = prog.update
        for sname, rec in sched.counted():
            publish(sname, rec)
            update(rec.t_ns)
        router.close()
        summary["status"] = "ok"
    except KeyboardInterrupt:
        summary["status"] = "interrupted"
        raise
    except BaseException as exc:
        summary["status"] = "error"
        summary["error"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        if prog is not None:
            prog.close()
        if writer is not None:
            writer.close()
        for side in side_writers:
            side.close()
        with contextlib.suppress(Exception):
            reader.close()
        summary.update(_summarize(router, sched, writer, t_perf0, result))
        if pm is not None:
            with contextlib.suppress(Exception):
                pm.hook.fusionkit_on_pipeline_end(pipeline=graph, output_dir=out, summary=summary)
        if out is not None:
            atomic_write_text(out / "run.json", json.dumps(summary, indent=2, default=_json_default) + "\n")
            if profile and router is not None:
                _write_profile(router.profiler, out)
    return result


def _summarize(router: Router | None, sched: Scheduler | None, writer: TumStreamWriter | None,
               t_perf0: float, result: RunResult) -> dict[str, Any]:
    wall = time.perf_counter() - t_perf0
    streams = {n: st.as_dict() for n, st in sched.stats.items()} if sched is not None else {}
    data: dict[str, Any] = {
        "wall_time_s": wall,
        "streams": streams,
        "messages_in": sum(int(s["delivered"] or 0) for s in streams.values()),
        "dropped_frames": sum(int(s["dropped"] or 0) for s in streams.values()),
        "poses_written": writer.count if writer is not None else len(result.poses),
    }
    first = [s["first_t_ns"] for s in streams.values() if s["first_t_ns"] is not None]
    last = [s["last_t_ns"] for s in streams.values() if s["last_t_ns"] is not None]
    if first and last:
        span = (max(last) - min(first)) / 1e9
        data["recording_span_s"] = span
        data["realtime_factor"] = span / wall if wall > 0 else None
    if router is not None:
        data["nodes"] = {n: {"time_s": router.time_s[n], "calls": router.calls[n],
                             "counters": router.contexts[n].counters} for n in router.time_s}
        data["published"] = dict(router.published)
    return data


def _write_truth(reader: RecordingReader, out: Path) -> None:
    truth = [s for s in reader.streams().values() if s.is_truth and s.type_name == "pose"]
    if not truth:
        return
    with TumStreamWriter(out / ".truth.tum.partial") as w:
        for rec in reader.iter_stream(truth[0].name):
            if isinstance(rec, PoseEstimate):
                w.write(rec)
    (out / ".truth.tum.partial").replace(out / "truth.tum")


def _write_profile(profiler: Profiler, out: Path) -> None:
    rows = ["node,path,start_s,duration_s"]
    rows += [f"{r.node},{r.path},{r.start_s:.9f},{r.duration_s:.9f}" for r in profiler.records]
    atomic_write_text(out / "profile.csv", "\n".join(rows) + "\n")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer | np.floating):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def iter_records(reader: RecordingReader, name: str) -> Iterator[Record]:
    """Convenience for tools: one stream's records."""
    return reader.iter_stream(name)
