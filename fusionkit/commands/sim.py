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
    p.add_argument("--scenario", default="room", help="room (8 x 8 x 3 m mocap room) or trail (forest, GPS)")
    p.add_argument("--pattern", default=None, help="motion pattern: static, linear, rotation, square_cw, "
                   "square_ccw, circle_in, circle_out, erratic, head_turns, jumping, trail "
                   "(default: circle_in in the room, trail outdoors)")
    p.add_argument("--mode", default="walk", help="walk (gait bob, step impacts) or cart (jolts)")
    p.add_argument("--output", "-o", required=True, help="EuRoC folder, .bag file (rosbag1) or bag folder (rosbag2)")
    p.add_argument("--format", "-f", default="euroc", help="euroc, rosbag1 or rosbag2 (default: euroc)")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same recording)")
    p.add_argument("--seconds", type=float, default=30.0, help="length of the recording, s (default 30)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="any simulator setting, e.g. imu.rate_hz=400, camera.model=fisheye, lidar.tilt_deg=10")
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


def cmd_simulate(args: argparse.Namespace) -> int:
    from fusionkit.sim import simulate

    if args.format not in FORMATS:
        raise ConfigError(f"--format: unknown format {args.format!r}; expected one of {', '.join(FORMATS)}")
    if args.seed < 0:
        raise ConfigError(f"--seed: expected a seed >= 0, got {args.seed!r}")
    pattern = args.pattern or ("trail" if args.scenario == "trail" else "circle_in")
    start = time.perf_counter()
    rec = simulate(args.scenario, pattern, args.seconds, args.seed, mode=args.mode,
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
