"""Loop closure, relocalization and localization-only figures of ``orb_tracker`` on two-lap room walks.

Data: the simulator's textured room (seed 0; 752 x 480, EuRoC-like radtan camera, 20 Hz), walks
'square_cw' (40 s) and 'circle_in' (34 s): 3 s standing, then two laps (the second lap ends at about
36.6 s and 30.4 s).  Frames are rendered once into ``--cache`` (``benchmarks/orb_room_frames.py``).
Tracking starts at frame ``--start`` (60: 3 s in, walking).

For each walk, side by side on the same frames (inline mapping: deterministic):

* ``no loop closing`` (``loop_closing: false``, the baseline) and ``loop closing`` (the default);
* ``loop closing + black frames``: ``--black`` frames (default 20, 1 s) early in the second lap are
  replaced by black images: tracking is lost and must come back by relocalization on the same map.

Printed per run: frames tracked 'ok', loops closed (time and lap of the keyframe that closed it),
relocalizations, Sim3-aligned ATE of the per-frame poses as they were emitted (online) and of the
final keyframe poses (after loop closure, as ORB-SLAM's KeyFrameTrajectory), keyframes kept / culled.

Then the map of the loop-closing run is saved (``map_save``), loaded again in ``mode: localization``
and the first lap is tracked against it: frames 'ok', keyframes (unchanged), ATE under the SLAM run's
alignment.

``--set KEY=VALUE ...`` passes orb_tracker settings to every run, e.g. the global BA after each loop
(``loop_global_ba_iterations=10``), pose-graph edges weighted by shared points
(``loop_covisibility_weights=true``) and widest-baseline-first triangulation
(``triangulation_widest_first=true``).

Run: ``.venv/bin/python benchmarks/bench_orb_loop.py [--patterns square_cw circle_in] [--cache DIR] [--set ...]``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, str(Path(__file__).parent))

SECONDS = {"square_cw": 40.0, "circle_in": 34.0}


def _lap_ends(P: Any) -> list[int]:
    """Frame indices where the walk completes each lap around the room's centre."""
    import numpy as np

    ang = np.unwrap(np.arctan2(P[:, 1], P[:, 0]))
    a = np.abs(ang - ang[0])
    return [int(np.argmax(a >= 2 * np.pi * k)) for k in (1, 2) if (a >= 2 * np.pi * k).any()]


def run(w: Any, idx: list[int], black: set[int], **params: Any) -> tuple[list[Any], Any, float]:
    import numpy as np

    from fusionkit.core.node import NodeContext
    from fusionkit.core.profiling import Profiler
    from fusionkit.core.types import CameraFrame
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.node import OrbTracker

    out: list[Any] = []
    ctx = NodeContext("orb", lambda port, rec: out.append(rec), profiler=Profiler(enabled=False))  # type: ignore[arg-type]
    cfg = OrbTrackerConfig.model_validate({"camera": w.camera, "mapping": "inline", "n_features": 1000, **params})
    node = OrbTracker("orb", cfg, ctx)
    t0 = time.perf_counter()
    for i in idx:
        img = np.zeros((480, 752), np.uint8) if i in black else w.image(i)
        node.process("camera", CameraFrame(int(w.t_ns[i]), "cam0", img))
    node.close()
    return out, node, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patterns", nargs="+", default=["square_cw", "circle_in"])
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "orb_room"))
    ap.add_argument("--start", type=int, default=60)
    ap.add_argument("--stop", type=int, default=None, help="last frame + 1 (default: the whole walk), e.g. 400: "
                                                           "lap 1 only, for quick runs")
    ap.add_argument("--black", type=int, default=20, help="black frames in the second lap")
    ap.add_argument("--runs", nargs="+", default=["baseline", "loop", "black", "localization"])
    ap.add_argument("--culling", action="store_true", help="keyframe_culling: true in every run")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="orb_tracker settings for every run (YAML values), e.g. loop_global_ba_iterations=10")
    a = ap.parse_args()
    import yaml

    a.overrides = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in a.set)}
    if a.overrides:
        print(f"settings for every run: {a.overrides}")
    for pattern in a.patterns:
        bench_pattern(pattern, a)


def bench_pattern(pattern: str, a: argparse.Namespace) -> None:
    import numpy as np
    from orb_room_frames import walk

    from fusionkit.eval.align import umeyama

    w = walk(pattern, SECONDS[pattern], a.cache)
    P = w.T_world_cam[:, :3, 3]
    ends = _lap_ends(P[a.start:])
    ends = [e + a.start for e in ends]
    idx = list(range(a.start, len(w) if a.stop is None else min(a.stop, len(w))))
    path = float(np.linalg.norm(np.diff(P[idx], axis=0), axis=1).sum())
    print(f"\n== {pattern}: frames {idx[0]}-{idx[-1]} ({len(idx)}), path {path:.1f} m, "
          f"laps end at frames {ends} (t={[round((w.t_ns[e] - w.t_ns[0]) / 1e9, 1) for e in ends]} s)")
    t_to_i = {int(t): i for i, t in enumerate(w.t_ns)}

    def lap_of(t_ns: int) -> int:
        i = t_to_i.get(int(t_ns), 0)
        return 1 + sum(1 for e in ends if i > e)

    def ate(poses: list[Any]) -> tuple[float, int, Any]:
        ok = [p for p in poses if p.status == "ok"]
        est = np.array([p.p_m for p in ok])
        ref = np.array([P[t_to_i[p.t_ns]] for p in ok])
        S = umeyama(est, ref, with_scale=True)
        return float(np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean())), len(ok), S

    def kf_ate(node: Any) -> tuple[float, int]:
        kfs = [k for k in node.tracker.map.good_keyframes()]
        est = np.array([np.linalg.inv(k.T_c_w)[:3, 3] for k in kfs])
        ref = np.array([P[t_to_i[k.t_ns]] for k in kfs])
        S = umeyama(est, ref, with_scale=True)
        return float(np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean())), len(kfs)

    black_start = ends[0] + 60 if ends else len(idx) // 2
    black = set(range(black_start, black_start + a.black))
    mapfile = Path(a.cache) / f"{pattern}_map.npz"
    slam_S = None
    for name in a.runs:
        if name == "localization":
            if not mapfile.exists():
                print("localization: no saved map (run 'loop' first)")
                continue
            lap1 = idx[: (ends[0] - a.start) if ends else len(idx) // 2]
            poses, node, wall = run(w, lap1, set(), **{**a.overrides, "mode": "localization",
                                                       "map_load": str(mapfile), "keyframe_culling": a.culling})
            ok = [p for p in poses if p.status == "ok"]
            est = np.array([p.p_m for p in ok])
            ref = np.array([P[t_to_i[p.t_ns]] for p in ok])
            e_own, _, _ = ate(poses) if len(ok) > 3 else (float("nan"), 0, None)
            e_map = (float(np.sqrt(((slam_S.apply(est) - ref) ** 2).sum(1).mean()))
                     if slam_S is not None and len(ok) else float("nan"))
            print(f"{'localization on saved map':34s} ok {len(ok)}/{len(lap1)}  "
                  f"relocalizations {node.tracker.counters.get('relocalizations', 0)}  "
                  f"keyframes {len(node.tracker.map.good_keyframes())} (map unchanged)  "
                  f"ATE {e_own:.3f} m (own Sim3), {e_map:.3f} m (SLAM run's alignment)  wall {wall:.0f} s")
            continue
        params: dict[str, Any] = {**a.overrides, "keyframe_culling": a.culling}
        bl: set[int] = set()
        if name == "baseline":
            params["loop_closing"] = False
        if name == "loop":
            params["map_save"] = str(mapfile)
        if name == "black":
            bl = black
        poses, node, wall = run(w, idx, bl, **params)
        tr = node.tracker
        e, n_ok, S = ate(poses)
        if name == "loop":
            slam_S = S
        ek, n_kf = kf_ate(node)
        loops = tr.loop_closer.loops if tr.loop_closer is not None else []
        loop_txt = ", ".join(f"t={(t - w.t_ns[0]) / 1e9:.1f}s lap {lap_of(t)}" for _, _, t in loops) or "none"
        label = {"baseline": "no loop closing", "loop": "loop closing",
                 "black": f"loop closing + {a.black} black frames"}[name]
        extra = ""
        if name == "black":
            st = [p.status for p in poses]
            first_lost = next((k for k, p in enumerate(poses) if p.t_ns >= w.t_ns[black_start]), 0)
            back = next((k for k in range(first_lost + a.black, len(st)) if st[k] == "ok"), None)
            extra = (f"  black frames {black_start}-{black_start + a.black - 1}; ok again "
                     f"{'never' if back is None else f'{back - first_lost - a.black} frames after them'}; "
                     f"relocalizations {tr.counters.get('relocalizations', 0)}, "
                     f"map resets {tr.counters.get('map_resets', 0)}")
        if tr.mapper.stats.get("global_ba"):
            loop_txt += f" (global BA {tr.mapper.stats['global_ba']}x)"
        print(f"{label:34s} ok {n_ok}/{len(idx)}  loops: {loop_txt}  online ATE {e:.3f} m  "
              f"keyframe ATE {ek:.3f} m ({n_kf} keyframes, {tr.mapper.stats.get('keyframes_culled', 0)} "
              f"culled)  wall {wall:.0f} s{extra}")


if __name__ == "__main__":
    main()
