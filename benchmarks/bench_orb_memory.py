"""Peak resident memory of ``orb_tracker`` over a long simulated walk, against a baseline process.

Data: the simulator's textured room (752 x 480, EuRoC cam0 model), pattern ``circle_in`` (laps of
the 4.2 m circle, about 13 s a lap), at ``--rate-hz`` frames per second (default **10 Hz**).
Rendering 12 000 frames is far too slow on this shared machine (0.3-1.5 s a frame), so only the
first ``--render-minutes`` (default 1 minute, 600 frames, about 4.5 laps) of the walk are rendered,
once, into ``--cache`` (one ``.npy`` per frame; ``--render-only`` fills the cache and stops), and
they are played **forwards, then backwards, then forwards again ...** (a continuous motion, no jump)
with steadily increasing timestamps until ``--minutes`` (default 10) of input have been tracked.
The map therefore sees the same room again and again, as a wearer walking laps would; it is not
10 minutes of new ground.  The frame rate and the playback are printed with every figure.

Side by side, in the same run, each in its own fresh process on the same frames:

* ``baseline``: imports the same modules, reads every frame from the cache and keeps the last one
  (what the pipeline holds without a map);
* ``tracker``: :class:`Tracker` over every frame, local mapping in its own thread, ``--features``
  ORB features (default 1000).

For each: peak RSS (``VmHWM`` in ``/proc/self/status``) and, for the tracker, RSS
(``/proc/self/statm``), keyframes, map points and tracking states sampled every simulated minute,
so growth is visible.  The local mapping's busy fraction (its thread's CPU time and its wall time
over the span the input covers) is printed too.

Run: ``.venv/bin/python benchmarks/bench_orb_memory.py [--minutes 10] [--rate-hz 10]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

STILL_S = 3.0


def _folder(args: argparse.Namespace) -> Path:
    return Path(args.cache) / f"room_{args.pattern}_s0_{args.minutes:g}min_{args.rate_hz:g}hz"


def _recording(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from fusionkit.sim import simulate

    # the whole walk is simulated (motion and truth), only its first minutes are rendered
    return simulate("room", args.pattern, seconds=STILL_S + 60.0 * args.minutes + 1.0, seed=0, still_s=STILL_S,
                    **{"lidar.enabled": False, "camera.rate_hz": args.rate_hz})


def _frame_range(rec, args: argparse.Namespace) -> range:  # type: ignore[no-untyped-def]
    """Frames rendered: from the end of the standing start, ``--render-minutes`` of walking."""
    first = round(STILL_S * args.rate_hz)
    return range(first, min(first + round(60.0 * args.render_minutes * args.rate_hz), len(rec.camera_t_ns)))


def _playback(n_rendered: int, n_frames: int) -> list[int]:
    """Rendered frame indices forwards, backwards, forwards ... (``n_frames`` of them)."""
    period = list(range(n_rendered)) + list(range(n_rendered - 2, 0, -1))
    return [period[k % len(period)] for k in range(n_frames)]


def render(args: argparse.Namespace) -> Path:
    import numpy as np

    from fusionkit.plugins.orb_tracker.camera import CameraModel

    folder = _folder(args)
    folder.mkdir(parents=True, exist_ok=True)
    rec = _recording(args)
    idx = _frame_range(rec, args)
    meta = folder / "meta.json"
    if not meta.exists():
        cam = CameraModel.from_calibration(rec.calibration().cameras["cam0"]).config()
        tmp = folder / "meta.tmp.json"
        tmp.write_text(json.dumps({"camera": cam, "t_ns": [int(rec.camera_t_ns[i]) for i in idx]}))
        tmp.replace(meta)
    t0 = time.perf_counter()
    for n, i in enumerate(idx):
        f = folder / f"{n:05d}.npy"
        if not f.exists():
            tmp = folder / f"{n:05d}.tmp.npy"
            np.save(tmp, rec.image(i))
            tmp.replace(f)
            if n % 500 == 0:
                print(f"rendered frame {n}/{len(idx)} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return folder


def _statm_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mb() -> float:
    """Peak RSS of this process: ``VmHWM`` of ``/proc/self/status`` (``ru_maxrss`` would carry the
    parent's peak over ``exec``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmHWM in /proc/self/status")


def child(mode: str, folder: Path, features: int, rate_hz: float, minutes: float, render_minutes: float,
          params: dict[str, object]) -> None:
    """One measured process: ``baseline`` or ``tracker``; prints one JSON line."""
    import cv2
    import numpy as np

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.tracking import Tracker

    cv2.setNumThreads(1)
    meta = json.loads((folder / "meta.json").read_text())
    n_rendered = min(round(60.0 * render_minutes * rate_hz), len(meta["t_ns"]))
    n = round(60.0 * minutes * rate_hz)
    order = _playback(n_rendered, n)
    t_ns = [int(meta["t_ns"][0] + round(k * 1e9 / rate_hz)) for k in range(n)]
    samples = []
    out: dict[str, object] = {"mode": mode, "frames": n}
    if mode == "baseline":
        last = None
        for k in range(n):
            last = np.load(folder / f"{order[k]:05d}.npy")
        out["peak_rss_mb"] = _peak_mb()
        out["last_shape"] = list(last.shape) if last is not None else None
        print(json.dumps(out))
        return
    cfg = OrbTrackerConfig.model_validate({"camera": meta["camera"], "n_features": features, "mapping": "thread",
                                           "mapping_max_lag_keyframes": 1, **params})
    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    busy_wall = [0.0]

    def record(name: str, start: float, dur: float) -> None:
        if name == "cycle":
            busy_wall[0] += dur

    tracker = Tracker(cfg, cam, record=record)
    states: dict[str, int] = {}
    every = round(60 * rate_hz)
    t0 = time.perf_counter()
    mapper_cpu = 0.0
    for k in range(n):
        state, _ = tracker.track(t_ns[k], np.load(folder / f"{order[k]:05d}.npy"))
        states[state] = states.get(state, 0) + 1
        if (k + 1) % every == 0 or k == n - 1:
            smap = tracker.map
            with smap.lock:
                n_kf = sum(1 for kf in smap.keyframes.values() if not kf.bad)
                n_pts = int(smap.valid[: smap.n].sum())
                cap = len(smap.pos)
            samples.append({"minute": round((k + 1) / rate_hz / 60.0, 2), "rss_mb": round(_statm_mb(), 1),
                            "keyframes": n_kf, "keyframes_ever": len(smap.keyframes), "points": n_pts,
                            "points_ever": smap.n, "capacity": cap, "wall_s": round(time.perf_counter() - t0, 1),
                            "states": dict(states)})
            print(json.dumps({"progress": samples[-1]}), file=sys.stderr, flush=True)
    th = tracker.mapper._thread
    if th is not None and th.ident is not None:
        mapper_cpu = time.clock_gettime(time.pthread_getcpuclockid(th.ident))
    tracker.close()
    out.update({"peak_rss_mb": _peak_mb(), "samples": samples, "states": states,
                "counters": tracker.counters, "mapper_cpu_s": mapper_cpu, "mapper_wall_s": busy_wall[0],
                "span_s": n / rate_hz, "wall_s": time.perf_counter() - t0})
    print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="input tracked, minutes (played back)")
    ap.add_argument("--render-minutes", type=float, default=1.0, help="walk rendered, minutes")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="camera frame rate, Hz")
    ap.add_argument("--pattern", default="circle_in", help="simulator walking pattern")
    ap.add_argument("--features", type=int, default=1000, help="ORB features per frame")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "fusionkit_orb_memory"),
                    help="folder for the rendered frames")
    ap.add_argument("--render-only", action="store_true", help="fill the cache and stop")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=JSON",
                    help="an orb_tracker setting, e.g. keyframe_culling=false (repeatable)")
    ap.add_argument("--child", choices=("baseline", "tracker"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    folder = _folder(args)
    if args.child:
        params = {k: json.loads(v) for k, v in (p.split("=", 1) for p in args.param)}
        child(args.child, folder, args.features, args.rate_hz, args.minutes, args.render_minutes, params)
        return
    render(args)
    if args.render_only:
        return
    res = {}
    for mode in ("baseline", "tracker"):
        cmd = [sys.executable, __file__, "--child", mode, "--minutes", str(args.minutes), "--render-minutes",
               str(args.render_minutes), *(f"--param={p}" for p in args.param), "--rate-hz",
               str(args.rate_hz), "--pattern", args.pattern, "--features", str(args.features), "--cache", args.cache]
        p = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=True)
        res[mode] = json.loads(p.stdout.strip().splitlines()[-1])
    b, t = res["baseline"], res["tracker"]
    print(f"orb_tracker memory over {args.minutes:g} minutes of a simulated room walk ({args.pattern}, 752x480), "
          f"{t['frames']} frames at {args.rate_hz:g} Hz: the first {args.render_minutes:g} min rendered, played "
          f"forwards and backwards; {args.features} features, thread mapping, settings {args.param or 'default'}; "
          f"load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"  peak RSS: baseline (modules + frame reading) {b['peak_rss_mb']:.0f} MB, "
          f"tracker {t['peak_rss_mb']:.0f} MB, difference {t['peak_rss_mb'] - b['peak_rss_mb']:.0f} MB")
    print(f"  {'minute':>6s} {'RSS MB':>7s} {'keyframes':>9s} {'(ever)':>7s} {'points':>7s} {'(ever)':>7s} "
          f"{'wall s':>7s}")
    for s in t["samples"]:
        print(f"  {s['minute']:6.1f} {s['rss_mb']:7.0f} {s['keyframes']:9d} {s['keyframes_ever']:7d} "
              f"{s['points']:7d} {s['points_ever']:7d} {s['wall_s']:7.0f}")
    print(f"  states {t['states']}; counters {t['counters']}")
    print(f"  local mapping busy: {t['mapper_cpu_s'] / t['span_s']:.2f} of the input span by its thread's CPU time, "
          f"{t['mapper_wall_s'] / t['span_s']:.2f} by wall time ({t['span_s']:.0f} s span; the run took "
          f"{t['wall_s']:.0f} s, frames fed as fast as tracking allows)")


if __name__ == "__main__":
    main()
