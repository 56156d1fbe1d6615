"""``fusionkit simulate``: a synthetic helmet-rig recording with exact truth, as EuRoC or a ROS bag."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from fusionkit.errors import ConfigError

FORMATS = ("euroc", "rosbag1", "rosbag2")


def register(sub: Any) -> None:
    p = sub.add_parser("simulate", help="write a simulated helmet recording (EuRoC folder or ROS bag) with exact truth",
                       description="Simulate the helmet rig (camera, IMU, INS, mocap, 2D LIDAR, GPS) in a "
                                   "ray-cast room or forest trail; every setting of fusionkit.sim.SimConfig "
                                   "can be given with --set section.key=value.")
    p.add_argument("--scenario", default=None, help="room (8 x 8 x 3 m mocap room, the default) or trail "
                   "(forest, GPS)")
    p.add_argument("--pattern", default=None, help="motion pattern: static, linear, rotation, square_cw, "
                   "square_ccw, circle_in, circle_out, erratic, head_turns, jumping, trail "
                   "(default: circle_in in the room, trail outdoors)")
    p.add_argument("--mode", default=None, help="walk (gait bob, step impacts; the default) or cart (jolts)")
    p.add_argument("--output", "-o", required=True, help="EuRoC folder, .bag file (rosbag1) or bag folder (rosbag2)")
    p.add_argument("--format", "-f", default="euroc", help="euroc, rosbag1 or rosbag2 (default: euroc)")
    p.add_argument("--seed", type=int, default=None, help="random seed (same seed, same recording; default 0)")
    p.add_argument("--seconds", type=float, default=None, help="length of the recording, s (default 30)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="any simulator setting, e.g. imu.rate_hz=400, camera.model=fisheye, lidar.tilt_deg=10")
    p.add_argument("--config", default=None, help="settings file: a YAML mapping of SimConfig keys, or the "
                   "simulation.yaml a previous run wrote (its 'config' section); options given here override it")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary")
    p.set_defaults(func=cmd_simulate)


def parse_settings(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings into settings; values are read as YAML (numbers, null, lists, words)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE (e.g. imu.rate_hz=400)")
        try:
            out[key.strip()] = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError:
            raise ConfigError(f"--set {item!r}: cannot read the value {raw!r}") from None
    return out


def load_settings_file(path: str) -> dict[str, Any]:
    """SimConfig settings from a YAML file (a plain mapping, or a simulation.yaml with ``config``)."""
    from fusionkit.io.calibration import load_yaml_file

    d = load_yaml_file(path)
    if isinstance(d, dict) and isinstance(d.get("config"), dict):
        d = d["config"]
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: expected a mapping of simulator settings")
    return d


def cmd_simulate(args: argparse.Namespace) -> int:
    from fusionkit.sim import SimConfig, sim_config, simulate

    if args.format not in FORMATS:
        raise ConfigError(f"--format: unknown format {args.format!r}; expected one of {', '.join(FORMATS)}")
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed: expected a seed >= 0, got {args.seed!r}")
    base = load_settings_file(args.config) if args.config else {}
    try:
        config = sim_config(**base)
    except ConfigError as exc:
        raise ConfigError(f"{args.config}: {exc}") from None
    scenario = args.scenario or (config.scenario if args.config else "room")
    pattern = args.pattern or (config.pattern if args.config else ("trail" if scenario == "trail" else "circle_in"))
    config = config if args.config else SimConfig()
    start = time.perf_counter()
    rec = simulate(scenario, pattern, args.seconds, args.seed, mode=args.mode, config=config,
                   **parse_settings(args.settings))
    out = Path(args.output)
    if args.format == "euroc":
        from fusionkit.sim.euroc import write_euroc

        write_euroc(rec, out, overwrite=args.overwrite)
        truth = out / "truth.tum"
    else:
        from fusionkit.sim.euroc import write_truth_tum
        from fusionkit.sim.rosbag import write_rosbag

        if args.format == "rosbag1" and out.suffix != ".bag":
            out = out.with_name(out.name + ".bag")
        write_rosbag(rec, out, 1 if args.format == "rosbag1" else 2, overwrite=args.overwrite)
        truth = out.with_name(out.stem + ".truth.tum")
        write_truth_tum(rec, truth)
    if not args.quiet:
        counts = {"cam0": len(rec.camera_t_ns), "imu": len(rec.imu.t_ns), "truth": len(rec.truth_t_ns),
                  "ins": len(rec.ins.t_ns) if rec.ins else 0, "mocap": len(rec.mocap.t_ns) if rec.mocap else 0,
                  "scan": len(rec.laser.t_ns) if rec.laser else 0, "gps": len(rec.gps.t_ns) if rec.gps else 0}
        parts = ", ".join(f"{k} {v}" for k, v in counts.items() if k in rec.streams())
        print(f"{out}: {rec.config.scenario}/{rec.config.pattern}/{rec.config.mode} {rec.config.seconds:g} s "
              f"(seed {rec.config.seed}): {parts}; truth {truth}; {time.perf_counter() - start:.1f} s")
    return 0
