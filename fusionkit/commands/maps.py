"""``fusionkit hud`` (the HUD model over a trajectory) and ``fusionkit map`` (inspect and convert maps)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from fusionkit.errors import InputError


def register(sub: Any) -> None:
    p = sub.add_parser("hud", help="run the HUD model over a trajectory: per-update differences, overlay stats")
    p.add_argument("trajectory", help="poses of the head in the world (TUM, KITTI, EuRoC csv or a bag)")
    p.add_argument("--config", "-c", help="YAML with the hud_overlay parameters (display, budget, map, markers)")
    p.add_argument("--map", help="OctoMap .bt/.ot to show (overrides the config's map)")
    p.add_argument("--markers", help="YAML/JSON marker list (overrides the config's markers_file)")
    p.add_argument("--frames", help="YAML list of static frames (parent, child, translation_m, quat_xyzw), as in a "
                                    "pipeline's frames: section; e.g. the display's pose on the head")
    p.add_argument("--output", "-o", required=True, help="folder for hud_diffs.jsonl and hud_summary.json")
    p.set_defaults(func=cmd_hud)

    p = sub.add_parser("map", help="inspect or convert map files (.bt, .ot, .ply, .pcd)")
    msub = p.add_subparsers(dest="map_command", metavar="ACTION")
    msub.required = True
    q = msub.add_parser("info", help="nodes, leaves, occupied / free leaves, bounds of an OctoMap")
    q.add_argument("map", help=".bt or .ot file")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q.set_defaults(func=cmd_map_info)
    q = msub.add_parser("convert", help="write an OctoMap as .bt, .ot, or its occupied voxel centres as .ply/.pcd")
    q.add_argument("map", help=".bt or .ot file")
    q.add_argument("out", help="output file: .bt, .ot, .ply or .pcd")
    q.set_defaults(func=cmd_map_convert)


def _load_config(path: str | None, overrides: dict[str, Any]) -> Any:
    import yaml

    from fusionkit.core.config import validate_params
    from fusionkit.plugins.hud_overlay.config import HudOverlayConfig

    params: dict[str, Any] = {}
    if path is not None:
        try:
            data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
        except OSError as exc:
            raise InputError(f"{path}: cannot read HUD config ({exc.strerror})") from None
        except yaml.YAMLError as exc:
            raise InputError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping of hud_overlay parameters")
        params.update(data)
    params.update({k: v for k, v in overrides.items() if v is not None})
    return validate_params(HudOverlayConfig, params, source=path or "<command line>", prefix=[])


def _load_frames(path: str | None) -> Any:
    import yaml
    from pydantic import TypeAdapter, ValidationError

    from fusionkit.core.config import FrameDecl
    from fusionkit.core.frames import TransformTree, se3_from_pq

    tree = TransformTree()
    if path is None:
        return tree
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or []
    except OSError as exc:
        raise InputError(f"{path}: cannot read frames ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not YAML ({str(exc).splitlines()[0]})") from None
    if isinstance(data, dict) and "frames" in data:
        data = data["frames"]
    try:
        frames = TypeAdapter(list[FrameDecl]).validate_python(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise InputError(f"{path}: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}") from None
    for f in frames:
        tree.set_static(f.parent, f.child, se3_from_pq(f.translation_m, f.quat_xyzw))
    return tree


def cmd_hud(args: argparse.Namespace) -> int:
    import numpy as np

    from fusionkit.io.atomic import atomic_write_text
    from fusionkit.io.trajectory import read_trajectory
    from fusionkit.plugins.hud_overlay.session import HudSession

    cfg = _load_config(args.config, {"map": args.map, "markers_file": args.markers})
    tree = _load_frames(args.frames)
    traj = read_trajectory(args.trajectory)
    if not len(traj):
        raise InputError(f"{args.trajectory}: the trajectory has no poses")
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    session = HudSession(cfg, tree, out)
    t_load = time.perf_counter() - t0
    times: list[float] = []
    drawn: list[int] = []
    for pose in traj.poses(cfg.world_frame, "base_link"):
        t = time.perf_counter()
        up = session.on_pose(pose)
        if up is not None:
            times.append(time.perf_counter() - t)
            drawn.append(len(up.items))
    session.close()
    summary = {
        "trajectory": str(args.trajectory),
        "map": cfg.map,
        "poses": len(traj),
        "updates": len(times),
        "load_s": t_load,
        "update_ms_median": float(np.median(times) * 1e3) if times else None,
        "update_ms_max": float(np.max(times) * 1e3) if times else None,
        "drawn_mean": float(np.mean(drawn)) if drawn else 0.0,
        "counters": session.counters,
    }
    atomic_write_text(out / "hud_summary.json", json.dumps(summary, indent=2) + "\n")
    print(f"{len(times)} HUD updates from {len(traj)} poses; map loaded in {t_load:.2f} s; "
          f"update median {summary['update_ms_median'] or 0:.2f} ms; {summary['drawn_mean']:.0f} items drawn on "
          f"average; differences in {out / cfg.diffs_file if cfg.diffs_file else 'nowhere'}")
    return 0


def cmd_map_info(args: argparse.Namespace) -> int:
    from fusionkit.maps import map_stats, read_datum, read_octree

    st = map_stats(read_octree(args.map))
    info = st.as_dict()
    datum = read_datum(args.map)
    info["datum"] = None if datum is None else datum.__dict__
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        for k, v in info.items():
            print(f"{k:16s} {v}")
    return 0


def cmd_map_convert(args: argparse.Namespace) -> int:
    from fusionkit.maps import occupied_centers, read_octree, write_octree, write_point_cloud

    tree = read_octree(args.map)
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix in (".bt", ".ot"):
        write_octree(tree, out)
    elif suffix in (".ply", ".pcd"):
        write_point_cloud(out, occupied_centers(tree))
    else:
        raise InputError(f"{out}: unknown output suffix {out.suffix!r}; expected .bt, .ot, .ply or .pcd")
    print(f"wrote {out}")
    return 0
