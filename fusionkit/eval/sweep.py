"""Frame-rate sweep: run a pipeline on a recording while keeping only every k-th record of one stream,
and find the effective rate at which tracking is lost (the study's designed, never-run test).

The decimation wraps the recording's reader (same name, schema and streams), so any pipeline and any
reader work unchanged; the truth stream is never decimated.  For each ``k`` the table gives the
effective rate, the truth's rotation between kept records, pose coverage and ATE.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fusionkit.core.config import PipelineConfig, load_pipeline
from fusionkit.core.node import RecordingReader, StreamInfo
from fusionkit.core.types import PoseEstimate, Record
from fusionkit.errors import InputError
from fusionkit.eval.evaluate import EvalOptions, evaluate
from fusionkit.io.trajectory import Trajectory
from fusionkit.plugin import PluginInfo, Registry, make_registry

__all__ = ["SweepRow", "decimating_reader", "sweep"]

log = logging.getLogger(__name__)


def decimating_reader(base: Any, stream: str, keep_every: int, seen: list[int]) -> type:
    """A reader class like ``base`` whose ``stream`` yields only every ``keep_every``-th record.

    The times of the records it lets through are appended to ``seen``.
    """

    class Decimated:
        reader_name: ClassVar[str] = base.reader_name
        Config: ClassVar[Any] = base.Config
        priority: ClassVar[int] = getattr(base, "priority", 0)

        @classmethod
        def probe(cls, source: str) -> bool:
            return bool(base.probe(source))

        def __init__(self, source: str, config: Any) -> None:
            self._inner: RecordingReader = base(source, config)
            if stream not in self._inner.streams():
                raise InputError(f"{source}: no stream {stream!r} to decimate "
                                 f"(streams: {', '.join(self._inner.streams())})")

        def streams(self) -> Mapping[str, StreamInfo]:
            out = dict(self._inner.streams())
            info = out[stream]
            if info.count is not None:
                out[stream] = replace(info, count=(info.count + keep_every - 1) // keep_every)
            return out

        def iter_stream(self, name: str) -> Iterator[Record]:
            it = self._inner.iter_stream(name)
            if name != stream:
                return it
            return self._keep(itertools.islice(it, 0, None, keep_every))

        def _keep(self, it: Iterator[Record]) -> Iterator[Record]:
            for rec in it:
                seen.append(rec.t_ns)
                yield rec

        def frames(self) -> list[tuple[str, str, Any]]:
            return self._inner.frames()

        def span_ns(self) -> tuple[int, int] | None:
            fn = getattr(self._inner, "span_ns", None)
            return fn() if callable(fn) else None

        def close(self) -> None:
            self._inner.close()

    Decimated.__name__ = f"Decimated{base.__name__}"
    return Decimated


@dataclass
class SweepRow:
    """One decimation: what was kept and how the pipeline did."""

    keep_every: int
    records_kept: int
    rate_hz: float
    rot_median_deg: float
    rot_max_deg: float
    poses: int
    coverage: float
    ate_rmse_m: float
    lost_fraction: float  # poses whose status is not "ok"
    tracking: bool
    reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def _rotation_between(truth: Trajectory, t_ns: np.ndarray) -> np.ndarray:
    """Truth rotation angle (deg) between consecutive kept record times inside the truth span."""
    tt = truth.t_ns
    t = t_ns[(t_ns >= tt[0]) & (t_ns <= tt[-1])]
    if len(t) < 2:
        return np.zeros(0)
    R = Slerp(tt.astype(float), Rotation.from_quat(truth.quat_xyzw))(t.astype(float))
    return np.degrees((R[:-1].inv() * R[1:]).magnitude())


def sweep(config: PipelineConfig | str | Path, source: str, stream: str, keeps: Sequence[int], *,
          truth: Trajectory | None = None, options: EvalOptions | None = None, output_dir: str | Path | None = None,
          min_coverage: float = 0.9, max_ate_m: float | None = None, max_lost: float = 0.1,
          registry: Registry | None = None) -> list[SweepRow]:
    """Run ``config`` on ``source`` once per ``k`` in ``keeps``, keeping every k-th record of ``stream``.

    Tracking counts as kept when coverage of the truth span >= ``min_coverage``, the fraction of poses
    not "ok" <= ``max_lost`` and (if given) ATE RMSE <= ``max_ate_m``.
    """
    from fusionkit.eval.sources import recording_truth
    from fusionkit.runner import open_reader, run_pipeline

    cfg = config if isinstance(config, PipelineConfig) else load_pipeline(config)
    base_reg = registry if registry is not None else make_registry()
    if stream not in cfg.input.streams:
        raise InputError(f"sweep: the pipeline has no input stream {stream!r} "
                         f"(it has: {', '.join(cfg.input.streams) or 'none'})")
    probe = open_reader(source, cfg, base_reg)
    src_stream = cfg.input.streams[stream].source_in(probe.streams(), stream)
    reader_cls = type(probe)
    probe.close()
    if truth is None:
        truth = recording_truth(source)
    opts = options or EvalOptions(align="se3")
    bad = [k for k in keeps if int(k) < 1]
    if bad or not keeps:
        raise InputError(f"sweep: decimations must be whole numbers >= 1, got {list(keeps)!r}")
    rows: list[SweepRow] = []
    full_rate: float | None = None
    for k in keeps:
        seen: list[int] = []
        cls = decimating_reader(reader_cls, src_stream, int(k), seen)
        info = base_reg.readers[reader_cls.reader_name]
        reg = Registry(nodes=base_reg.nodes, readers={**base_reg.readers, info.name: PluginInfo(
            info.name, info.kind, cls, info.plugin, info.distribution, info.version, info.builtin)},
            record_types=base_reg.record_types, plugin_manager=base_reg.plugin_manager)
        run_cfg = cfg.model_copy(update={"input": cfg.input.model_copy(update={"reader": info.name})})
        out = Path(output_dir) / f"keep_{k}" if output_dir is not None else None
        res = run_pipeline(run_cfg, source, out, registry=reg, keep_poses=True)
        t_seen = np.array(seen, dtype=np.int64)
        rate = (len(t_seen) - 1) / ((t_seen[-1] - t_seen[0]) / 1e9) if len(t_seen) > 1 else 0.0
        if full_rate is None:
            full_rate = rate * k
        rot = _rotation_between(truth, t_seen)
        poses: list[PoseEstimate] = res.poses
        row = SweepRow(int(k), len(t_seen), rate, float(np.median(rot)) if len(rot) else float("nan"),
                       float(np.max(rot)) if len(rot) else float("nan"), len(poses), 0.0, float("nan"), 1.0,
                       False)
        if len(poses) < 3:
            row.reason = f"{len(poses)} poses"
        else:
            est = Trajectory.from_poses(poses)
            cov = None
            if all(p.covariance is not None and np.shape(p.covariance) == (6, 6) for p in poses):
                cov = np.array([p.covariance for p in poses])
            try:
                ev = evaluate(est, truth, opts, covariance=cov, names={"est": f"keep every {k}", "ref": "truth"})
            except InputError as exc:
                row.reason = str(exc)
            else:
                row.coverage = ev.coverage.fraction
                row.ate_rmse_m = ev.ate.rmse
                row.lost_fraction = sum(p.status != "ok" for p in poses) / len(poses)
                if ev.nees_pos is not None:
                    row.extra["nees_pos_mean"] = float(np.mean(ev.nees_pos))
                reasons = []
                if row.coverage < min_coverage:
                    reasons.append(f"coverage {row.coverage:.0%} < {min_coverage:.0%}")
                if row.lost_fraction > max_lost:
                    reasons.append(f"{row.lost_fraction:.0%} poses not ok")
                if max_ate_m is not None and row.ate_rmse_m > max_ate_m:
                    reasons.append(f"ATE {row.ate_rmse_m:.3g} m > {max_ate_m:g} m")
                row.tracking = not reasons
                row.reason = "; ".join(reasons)
        log.info("sweep keep every %d: %.2f Hz, tracking %s %s", k, rate, row.tracking, row.reason)
        rows.append(row)
    return rows


def lost_at(rows: Sequence[SweepRow]) -> SweepRow | None:
    """The highest-rate decimation at which tracking was lost (None when it never was)."""
    lost = [r for r in rows if not r.tracking]
    return max(lost, key=lambda r: r.rate_hz) if lost else None


def sweep_table(rows: Sequence[SweepRow]) -> list[dict[str, Any]]:
    return [{"keep_every": r.keep_every, "records_kept": r.records_kept, "rate_hz": r.rate_hz,
             "rot_median_deg": r.rot_median_deg, "rot_max_deg": r.rot_max_deg, "poses": r.poses,
             "coverage": r.coverage, "ate_rmse_m": r.ate_rmse_m, "lost_fraction": r.lost_fraction,
             "tracking": r.tracking, "reason": r.reason} for r in rows]
