"""``fusionkit inspect PATH``: the streams, counts, rates, spans, gaps and calibration of a recording."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from fusionkit.errors import ConfigError


def register(sub: Any) -> None:
    p = sub.add_parser("inspect", help="list a recording's streams (type, count, rate, span, gaps) and calibration")
    p.add_argument("path", help="a recording: EuRoC folder, ROS 1/2 bag, mcap, KITTI sequence, CSV, CARMEN log")
    p.add_argument("--reader", "-r", default=None, help="reader to use (default: chosen from the input's shape, "
                                                        "or the one in --config)")
    p.add_argument("--config", "-c", default=None, help="take input.reader and input.params from this pipeline")
    p.add_argument("--param", "-p", action="append", default=[], metavar="KEY=VALUE",
                   help="a reader parameter (VALUE is YAML: -p truth_file=gt.csv, -p 'topics={imu: /imu}')")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_inspect)


def _params(args: argparse.Namespace) -> tuple[str, dict[str, Any]]:
    import yaml

    reader, params = "auto", {}
    if args.config:
        from fusionkit.core.config import load_pipeline

        cfg = load_pipeline(args.config)
        reader, params = cfg.input.reader, dict(cfg.input.params)
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param {item!r}: expected KEY=VALUE")
        try:
            params[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ConfigError(f"--param {item!r}: VALUE is not valid YAML") from None
    return args.reader or reader, params


def _fmt_t(t_ns: int | None) -> str:
    return "-" if t_ns is None else f"{t_ns / 1e9:.3f}"


def cmd_inspect(args: argparse.Namespace) -> int:
    from fusionkit.io.inspect import inspect_recording

    reader, params = _params(args)
    info = inspect_recording(args.path, reader, params)
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        print()
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console(width=None if sys.stdout.isatty() else 160)
    span = ""
    if "t0_ns" in info:
        span = f", {_fmt_t(info['t0_ns'])} .. {_fmt_t(info['t1_ns'])} s ({(info['t1_ns'] - info['t0_ns']) / 1e9:.3f} s)"
    console.print(f"{info['source']}: reader {info['reader']}{span}")
    table = Table()
    for col in ("stream", "type", "count", "rate Hz", "start s", "end s", "span s", "largest gap s", "frame",
                "image", "truth"):
        table.add_column(col, justify="right" if col in ("count", "rate Hz", "span s", "largest gap s") else "left")
    for name, s in info["streams"].items():
        table.add_row(
            name, s["type"], str(s["count"]), "-" if s["rate_hz"] is None else f"{s['rate_hz']:.2f}",
            _fmt_t(s["t0_ns"]), _fmt_t(s["t1_ns"]), "-" if s["span_s"] is None else f"{s['span_s']:.3f}",
            "-" if s["max_gap_s"] is None else f"{s['max_gap_s']:.4f}", s["frame_id"] or "-",
            "x".join(map(str, s["image_size"])) if "image_size" in s else "", "truth" if s["truth"] else "")
    console.print(table)
    for stream, counts in info.get("skipped", {}).items():
        console.print(f"skipped in {stream}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for topic, o in info.get("other_topics", {}).items():
        why = " (a type fusionkit does not read)" if topic in info.get("unsupported_topics", {}) else ""
        console.print(f"topic not read as a stream: {topic} {o['type']}, {o['count']} messages{why}")
    cal = info.get("calibration", {})
    for name, c in cal.get("cameras", {}).items():
        console.print(f"camera {name}: {c['model']} {c['resolution'][0]}x{c['resolution'][1]}, "
                      f"fx {c['fx']:g} fy {c['fy']:g} cx {c['cx']:g} cy {c['cy']:g}, distortion {c['distortion']}")
    for name, i in cal.get("imus", {}).items():
        console.print(f"imu {name}: gyro noise {i['gyro_noise_density']:g} rad/s/sqrt(Hz), walk "
                      f"{i['gyro_random_walk']:g}; accel noise {i['accel_noise_density']:g} m/s^2/sqrt(Hz), "
                      f"walk {i['accel_random_walk']:g}")
    for e in info.get("extrinsics", []):
        t = e["translation_m"]
        console.print(f"extrinsic {e['parent']} -> {e['child']}: translation [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m")
    return 0
