"""``fusionkit run``, ``demo``, ``validate``, ``plugins`` and ``schema``."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from fusionkit.errors import ConfigError


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="run a pipeline on a recording")
    p.add_argument("config", help="pipeline YAML")
    p.add_argument("--input", "-i", required=True, help="recording: a folder, a bag, a log, or synthetic:walk")
    p.add_argument("--output", "-o", required=True, help="run directory (trajectory.tum, run.json, ...)")
    p.add_argument("--profile", action="store_true", help="record per-node task timings (profile.csv)")
    add_blas_threads_option(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="the main job on the embedded default: a simulated helmet walk")
    p.add_argument("--output", "-o", default="runs/demo", help="run directory (default: runs/demo)")
    p.add_argument("--seconds", type=float, default=30.0, help="length of the simulated walk, s")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("validate", help="check pipeline files without running them")
    p.add_argument("configs", nargs="+", help="pipeline YAML files")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("plugins", help="list the plugins: name, kind, version, origin")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("schema", help="print a plugin's parameter schema as JSON Schema")
    p.add_argument("plugin", help="plugin or reader name")
    p.set_defaults(func=cmd_schema)


def add_blas_threads_option(p: argparse.ArgumentParser) -> None:
    """``--blas-threads N``, shared by every command that runs pipelines (``run``, ``sweep``)."""
    p.add_argument("--blas-threads", type=int, default=1, metavar="N",
                   help="threads for numpy/scipy's BLAS and OpenMP pools (default 1: the pipeline's own threads "
                        "already share the cores; 0 leaves the libraries' defaults)")


def _thread_limits(n: int) -> contextlib.AbstractContextManager[object]:
    """Cap the BLAS/OpenMP pools (threadpoolctl): spinning pool threads compete with the pipeline's own."""
    if n < 0:
        raise ConfigError(f"--blas-threads: expected 0 (library default) or a positive count, got {n}")
    if n == 0:
        return contextlib.nullcontext()
    import numpy  # noqa: F401  (load the BLAS library so that its pool can be limited)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n)


def cmd_run(args: argparse.Namespace) -> int:
    from fusionkit.runner import run_pipeline

    with _thread_limits(args.blas_threads):
        res = run_pipeline(args.config, args.input, args.output, progress=not args.quiet, profile=args.profile)
    if not args.quiet:
        _print_summary(res.summary, Path(args.output))
    return 0


def demo_config_path() -> Path:
    """The embedded default pipeline shipped inside the package."""
    return Path(str(resources.files("fusionkit") / "data" / "demo.yaml"))


def cmd_demo(args: argparse.Namespace) -> int:
    from fusionkit.runner import run_pipeline

    if args.seconds <= 0:
        raise ConfigError(f"--seconds: expected a positive length, got {args.seconds!r}")
    source = f"synthetic:walk?seconds={args.seconds}"
    out = Path(args.output)
    res = run_pipeline(demo_config_path(), source, out, progress=not args.quiet)
    if not args.quiet:
        _print_summary(res.summary, out)
        _print_accuracy(out)
    return 0


def _print_accuracy(out: Path) -> None:
    """ATE (SE3 alignment only: no scale fitted) and the Sim(3) scale error against the walk's truth."""
    from fusionkit.eval.evaluate import EvalOptions, evaluate
    from fusionkit.eval.sources import drop_placeholders
    from fusionkit.io.trajectory import read_tum

    if not (out / "truth.tum").is_file():
        return
    est, _ = drop_placeholders(read_tum(out / "trajectory.tum"), out)  # poses before the IMU is calibrated
    res = evaluate(est, read_tum(out / "truth.tum"), EvalOptions(align="se3"))
    scale = res.scale_error_pct
    print(f"against the simulated truth: ATE RMSE {res.ate.rmse:.3f} m (SE3 alignment, no scale fitted)"
          + (f", scale error {scale:+.2f} %" if scale is not None else "")
          + f"; `fusionkit eval --est {out}` for the full report")


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=False)
    table = Table(title=f"fusionkit run: {summary['pipeline']['name']} ({summary['status']})")
    table.add_column("stream")
    table.add_column("delivered", justify="right")
    table.add_column("late", justify="right")
    table.add_column("duplicate", justify="right")
    table.add_column("dropped", justify="right")
    for name, st in summary.get("streams", {}).items():
        table.add_row(name, str(st["delivered"]), str(st["late"]), str(st["duplicate"]), str(st["dropped"]))
    console.print(table)
    rt = summary.get("realtime_factor")
    console.print(f"poses written: {summary.get('poses_written', 0)} -> {out / 'trajectory.tum'}")
    console.print(f"wall time {summary['wall_time_s']:.2f} s" + (f", {rt:.1f}x real time" if rt else ""))


def cmd_validate(args: argparse.Namespace) -> int:
    from fusionkit.core.config import load_pipeline
    from fusionkit.core.graph import build_graph
    from fusionkit.plugin import make_registry

    registry = make_registry()
    for path in args.configs:
        build_graph(load_pipeline(path), registry)
        print(f"{path}: ok")
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    from fusionkit.plugin import make_registry

    reg = make_registry()
    rows = [{"name": i.name, "kind": i.kind, "version": i.version, "origin": i.origin,
             "distribution": i.distribution, "plugin": i.plugin} for i in reg.all()]
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="fusionkit plugins")
    for col in ("name", "kind", "version", "origin"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["kind"], r["version"], r["origin"])
    Console().print(table)
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from fusionkit.errors import PluginError
    from fusionkit.plugin import make_registry

    reg = make_registry()
    if args.plugin in reg.nodes:
        cls = reg.nodes[args.plugin].cls
    elif args.plugin in reg.readers:
        cls = reg.readers[args.plugin].cls
    else:
        reg.node(args.plugin)  # raises with a near miss
        raise PluginError(f"unknown plugin {args.plugin!r}")
    json.dump(cls.Config.model_json_schema(), sys.stdout, indent=2)
    print()
    return 0
