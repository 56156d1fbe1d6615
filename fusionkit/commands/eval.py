"""``fusionkit eval``, ``characterize``, ``profile`` and ``sweep``: measuring estimators and recordings."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

from fusionkit.commands.pipeline import _thread_limits, add_blas_threads_option
from fusionkit.errors import InputError


def register(sub: Any) -> None:
    p = sub.add_parser("eval", help="ATE, RPE, scale, drift and coverage of a trajectory against truth")
    p.add_argument("--est", required=True, help="estimate: a trajectory file or a run directory "
                                                "(DIR/trajectory.tum)")
    p.add_argument("--ref", help="reference: a trajectory file, a run directory with truth.tum, or a recording "
                                 "with ground truth (default: the --est run directory's truth.tum)")
    p.add_argument("--est-format", help="estimate file format (tum, kitti, euroc, bag, ...; default: guessed)")
    p.add_argument("--ref-format", help="reference file format (default: guessed)")
    p.add_argument("--times", help="KITTI pose files: times.txt (seconds per line) for both trajectories")
    p.add_argument("--est-topic", help="bags: the estimate's pose topic (default: the only pose topic)")
    p.add_argument("--ref-topic", help="bags: the reference's pose topic (default: the only pose topic, or the "
                                       "recording's ground truth)")
    p.add_argument("--align", default="se3", choices=["none", "se3", "sim3", "posyaw", "first"],
                   help="alignment of the estimate onto the reference (default: se3 Umeyama)")
    p.add_argument("--align-first-n", type=int, help="fit the alignment on the first N associated poses only")
    p.add_argument("--max-diff", type=float, default=0.01, help="max time difference to associate poses, s "
                                                                "(default 0.01)")
    p.add_argument("--offset", type=float, default=0.0, help="time offset added to the estimate's times, s")
    p.add_argument("--rpe", action="append", metavar="DELTA",
                   help="RPE step: 10m (metres of path), 1s (seconds) or 5f (frames); repeatable "
                        "(default: 1s)")
    p.add_argument("--pairs-from", choices=["est", "ref"], default="est",
                   help="trajectory whose path cuts the RPE segments (evo's default: est)")
    p.add_argument("--all-pairs", action="store_true", help="RPE: every pose starts a segment")
    p.add_argument("--planar", action="store_true", help="2D estimators: compare x, y and yaw only")
    p.add_argument("--gap", type=float, help="coverage: pose intervals longer than this are gaps, s "
                                             "(default: 3x the estimate's median interval)")
    p.add_argument("--keep-placeholders", action="store_true",
                   help="run directory: also evaluate poses whose status is initializing or lost (placeholders)")
    p.add_argument("--cov", help="csv of the estimate's covariance per pose (t_s + 9 or 36 entries) for NEES")
    p.add_argument("--output", "-o", help="where to write eval.md, eval.json and the plots "
                                          "(default: the run directory, or none for files)")
    p.add_argument("--no-plots", action="store_true", help="write no PNGs")
    p.add_argument("--json", action="store_true", help="print eval.json to stdout instead of the table")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("characterize", help="motion of a recording (study Tables 6/7) and gyro saturation")
    p.add_argument("recording", help="a recording with ground truth (a reader's input, e.g. synthetic:walk), "
                                     "a run directory with truth.tum, or a trajectory file")
    p.add_argument("--format", help="trajectory file format (default: guessed)")
    p.add_argument("--imu-stream", help="the recording's IMU stream (default: the first imu stream)")
    p.add_argument("--truth", help="ground truth from this trajectory file instead of the recording's")
    p.add_argument("--param", action="append", metavar="KEY=VALUE",
                   help="reader parameter (input.params), e.g. truth_file=gt.csv for a EuRoC folder; repeatable")
    p.add_argument("--cutoff", type=float, default=5.0, help="low-pass cutoff on the truth, Hz (0: none)")
    p.add_argument("--static-speed", type=float, default=0.05, help="static below this speed, m/s")
    p.add_argument("--static-rate", type=float, default=0.1, help="static below this angular rate, rad/s")
    p.add_argument("--min-static", type=float, default=1.0, help="shortest static period reported, s")
    p.add_argument("--gyro-rating", type=float, help="the gyro's rated range, rad/s (for the finding)")
    p.add_argument("--output", "-o", help="write characterize.json and plots here")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_characterize)

    p = sub.add_parser("profile", help="cycle times and task hierarchy of a run made with --profile")
    p.add_argument("run_dir", help="run directory with profile.csv")
    p.add_argument("--no-plots", action="store_true", help="write no histogram")
    p.set_defaults(func=cmd_profile)

    p = sub.add_parser("sweep", help="run a pipeline while dropping records of one stream; where is tracking lost?")
    p.add_argument("config", help="pipeline YAML")
    p.add_argument("--input", "-i", required=True, help="recording with ground truth")
    p.add_argument("--stream", required=True, help="pipeline input stream to decimate (e.g. camera, imu)")
    p.add_argument("--keep", default="1,2,4,8", help="keep every k-th record, comma separated (default 1,2,4,8)")
    p.add_argument("--align", default="se3", choices=["none", "se3", "sim3", "posyaw", "first"],
                   help="alignment for ATE (default se3)")
    p.add_argument("--max-diff", type=float, default=0.01, help="association max time difference, s")
    p.add_argument("--min-coverage", type=float, default=0.9, help="tracking needs this coverage (0-1)")
    p.add_argument("--max-ate", type=float, help="tracking needs ATE RMSE below this, m")
    p.add_argument("--max-lost", type=float, default=0.1, help="tracking allows this fraction of non-ok poses")
    p.add_argument("--output", "-o", required=True, help="directory for sweep.csv, sweep.md and each run")
    add_blas_threads_option(p)
    p.set_defaults(func=cmd_sweep)


def _table(title: str, cols: list[str], rows: list[list[str]]) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(title))
    for i, c in enumerate(cols):
        table.add_column(escape(c), justify="left" if i == 0 else "right")
    for r in rows:
        table.add_row(*(escape(v) for v in r))
    Console(width=140).print(table)


def cmd_eval(args: argparse.Namespace) -> int:
    from fusionkit.eval.evaluate import EvalOptions, evaluate
    from fusionkit.eval.metrics import parse_delta
    from fusionkit.eval.report import eval_rows, write_eval_report
    from fusionkit.eval.sources import drop_placeholders, load_covariance, load_estimate, load_reference

    est, est_name = load_estimate(args.est, args.est_format, args.est_topic, args.times)
    est_dir = Path(args.est) if Path(args.est).is_dir() else None
    dropped = 0
    if est_dir is not None and not args.keep_placeholders:
        est, dropped = drop_placeholders(est, est_dir)
    if args.ref is None:
        if est_dir is None:
            raise InputError(f"{args.est}: a trajectory file needs --ref (a run directory brings its truth.tum)")
        ref_arg = args.est
    else:
        ref_arg = args.ref
    ref, ref_name = load_reference(ref_arg, args.ref_format, args.ref_topic, args.times)
    deltas = tuple(parse_delta(d) for d in (args.rpe or ["1s"]))
    if args.max_diff < 0:
        raise InputError(f"--max-diff: expected a time >= 0 s, got {args.max_diff!r}")
    opts = EvalOptions(align=args.align, align_first_n=args.align_first_n, max_diff_s=args.max_diff,
                       offset_s=args.offset, deltas=deltas, pairs_from=args.pairs_from, all_pairs=args.all_pairs,
                       planar=args.planar, gap_s=args.gap)
    cov = load_covariance(args.cov, est) if args.cov else None
    if cov is None and est_dir is not None and (est_dir / "trajectory_cov.csv").is_file():
        # written by `fusionkit run` beside trajectory.tum, for the poses that carried a covariance
        try:
            cov = load_covariance(est_dir / "trajectory_cov.csv", est)
        except InputError as exc:
            logging.getLogger(__name__).warning("NEES skipped: %s", exc)
    res = evaluate(est, ref, opts, covariance=cov, names={"est": est_name, "ref": ref_name})
    if dropped:
        res.notes.append(f"{dropped} placeholder poses (status initializing or lost) left out; "
                         "--keep-placeholders keeps them")
    out = Path(args.output) if args.output else est_dir
    if out is not None:
        files = write_eval_report(res, out, plots=not args.no_plots)
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
        return 0
    _table(f"fusionkit eval: {Path(est_name).name} vs {Path(ref_name).name}", ["figure", "value"],
           [list(r) for r in eval_rows(res)])
    for n in res.notes:
        print(f"note: {n}")
    if out is not None:
        print(f"report: {files['md']}")
    return 0


def _params(items: list[str] | None) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--param {item!r}: expected KEY=VALUE")
        out[key.strip()] = yaml.safe_load(value) if value.strip() else ""
    return out


def _load_truth_and_imu(arg: str, fmt: str | None, imu_stream: str | None, truth_file: str | None = None,
                        params: dict[str, Any] | None = None) -> tuple[Any, Any, str]:
    from fusionkit.eval.sources import recording_imu, recording_truth
    from fusionkit.io.trajectory import read_trajectory

    if truth_file is not None:
        return read_trajectory(truth_file, fmt), recording_imu(arg, imu_stream, params), f"{arg} + {truth_file}"
    path = Path(arg)
    if path.is_dir() and (path / "truth.tum").is_file():
        return read_trajectory(path / "truth.tum", "tum"), None, str(path / "truth.tum")
    if path.is_file() and (fmt is not None or path.suffix.lower() not in (".bag", ".mcap", ".db3")):
        return read_trajectory(path, fmt), None, str(path)  # a text trajectory file: truth only
    return recording_truth(arg, params), recording_imu(arg, imu_stream, params), arg


def cmd_characterize(args: argparse.Namespace) -> int:
    from fusionkit.eval.characterize import characterization_plots, characterize, saturation_lines
    from fusionkit.io.atomic import atomic_write_text

    truth, imu, name = _load_truth_and_imu(args.recording, args.format, args.imu_stream, args.truth,
                                           _params(args.param))
    for opt in ("cutoff", "static_speed", "static_rate", "min_static"):
        v = getattr(args, opt)
        if not math.isfinite(v) or v < 0:
            raise InputError(f"--{opt.replace('_', '-')}: expected a number >= 0, got {v!r}")
    ch = characterize(truth, imu, cutoff_hz=args.cutoff or None, static_speed_m_s=args.static_speed,
                      static_rate_rad_s=args.static_rate, min_static_s=args.min_static)
    finding = saturation_lines(ch, args.gyro_rating)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        data = ch.as_dict()
        data["source"] = name
        data["saturation_finding"] = finding
        data["plots"] = {k: v.name for k, v in characterization_plots(ch, imu, out).items()}
        atomic_write_text(out / "characterize.json", json.dumps(data, indent=2) + "\n")
    if args.json:
        print(json.dumps({**ch.as_dict(), "saturation_finding": finding}, indent=2))
        return 0
    static = ", ".join(f"{s:.1f}+{d:.1f}" for s, d in ch.static_periods[:8]) or "none"
    rows = [
        ["duration [s]", f"{ch.duration_s:.2f}"],
        ["distance travelled [m]", f"{ch.distance_m:.3f}"],
        ["angular distance [deg]", f"{math.degrees(ch.angular_distance_rad):.1f}"],
        ["max / mean linear speed [m/s]", f"{ch.max_speed_m_s:.3f} / {ch.mean_speed_m_s:.3f}"],
        ["max / mean angular speed [rad/s]", f"{ch.max_rate_rad_s:.3f} / {ch.mean_rate_rad_s:.3f}"],
        ["unfiltered max speed [m/s] / rate [rad/s]", f"{ch.raw_max_speed_m_s:.3f} / {ch.raw_max_rate_rad_s:.3f}"],
        ["static periods (start+length s)", f"{static} (total {ch.static_s:.1f} s)"],
    ]
    _table(f"fusionkit characterize: {name} (low-pass {ch.cutoff_hz} Hz)", ["figure", "value"], rows)
    for line in finding + ch.notes:
        print(line)
    return 0


def cmd_profile(args: argparse.Namespace) -> int:
    from fusionkit.eval.profile import summarize_profile, write_profile_report

    run = Path(args.run_dir)
    csv_path = run / "profile.csv"
    if not csv_path.is_file():
        raise InputError(f"{run}: no profile.csv (run the pipeline with `fusionkit run --profile`)")
    profiles = summarize_profile(csv_path)
    files = write_profile_report(profiles, run, plots=not args.no_plots)
    rows = []
    for p in profiles:
        rows.append([p.node, str(len(p.cycles_s)), f"{p.mean_s * 1e6:.1f}", f"{p.pct(5) * 1e6:.1f}",
                     f"{p.pct(95) * 1e6:.1f}", f"{p.max_hz:.0f}", "100.0"])
        for t in p.tasks:
            rows.append(["  " * (t.depth + 1) + t.path.rpartition("/")[2], str(t.calls), f"{t.mean_s * 1e6:.1f}",
                         f"{t.p5_s * 1e6:.1f}", f"{t.p95_s * 1e6:.1f}", "", f"{t.pct_of_cycle:.1f}"])
    _table(f"fusionkit profile: {run}", ["node / task", "calls", "mean [us]", "p5 [us]", "p95 [us]",
                                         "max freq [Hz]", "% of cycle"], rows)
    print(f"summary: {files['csv']}" + (f", histogram: {files['hist']}" if "hist" in files else ""))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    import csv
    import io

    from fusionkit.eval.evaluate import EvalOptions
    from fusionkit.eval.sweep import lost_at, sweep, sweep_table
    from fusionkit.io.atomic import atomic_write_text

    try:
        keeps = [int(k) for k in args.keep.split(",") if k.strip()]
    except ValueError:
        raise InputError(f"--keep: expected whole numbers separated by commas, got {args.keep!r}") from None
    out = Path(args.output)
    with _thread_limits(args.blas_threads):
        rows = sweep(args.config, args.input, args.stream, keeps, options=EvalOptions(align=args.align,
                     max_diff_s=args.max_diff), output_dir=out, min_coverage=args.min_coverage,
                     max_ate_m=args.max_ate, max_lost=args.max_lost)
    table = sweep_table(rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(table[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(table)
    atomic_write_text(out / "sweep.csv", buf.getvalue())
    lost = lost_at(rows)
    verdict = (f"tracking lost at {lost.rate_hz:.2f} Hz (keep every {lost.keep_every}; median inter-record "
               f"rotation {lost.rot_median_deg:.2f} deg): {lost.reason}" if lost else
               "tracking kept at every rate tried")
    cols = ["keep every", "rate [Hz]", "rot median/max [deg]", "poses", "coverage", "ATE RMSE [m]", "tracking"]
    trows = [[str(r.keep_every), f"{r.rate_hz:.2f}", f"{r.rot_median_deg:.2f} / {r.rot_max_deg:.2f}", str(r.poses),
              f"{r.coverage:.1%}", f"{r.ate_rmse_m:.4g}", "yes" if r.tracking else f"no: {r.reason}"] for r in rows]
    md = [f"# Frame-rate sweep: {args.config} on {args.input}, stream {args.stream}", "",
          "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    md += ["| " + " | ".join(r) + " |" for r in trows]
    md += ["", verdict]
    atomic_write_text(out / "sweep.md", "\n".join(md) + "\n")
    _table(f"fusionkit sweep: stream {args.stream}", cols, trows)
    print(verdict)
    return 0
