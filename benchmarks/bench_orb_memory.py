"""Peak resident memory of ``orb_tracker`` over a long simulated walk, against a baseline process.

Data: the simulator's textured room (752 x 480, EuRoC cam0 model), pattern ``circle_in`` by default
(laps of the 4.2 m circle, about 13 s a lap, so 10 minutes are about 45 laps), at ``--rate-hz``
frames per second (default **10 Hz**).  Every frame of the whole ``--minutes`` (default 10) of
walking is rendered **on the fly** by this (parent) process, one at a time, and written into the
standard input of two measured child processes at once; nothing is cached on disk and no frame is
played twice.

Side by side, in the same run, each in its own fresh process on the same frames:

* ``baseline``: imports the same modules, reads every frame from its pipe and keeps the last one
  (what the pipeline holds without a map);
* ``tracker``: :class:`Tracker` over every frame, local mapping (with loop closing) in its own
  thread and a global BA, when ``--param loop_global_ba_iterations=10`` enables it, in another;
  ``--features`` ORB features (default 1000).

For each: peak RSS (``VmHWM`` in ``/proc/self/status``) and, for the tracker, RSS
(``/proc/self/statm``), keyframes, map points and tracking states sampled every simulated minute,
so growth is visible.  The renderer's own memory is in neither child.  The local mapping's busy
fraction (its thread's CPU time over the span the input covers) is printed too.

Run: ``.venv/bin/python benchmarks/bench_orb_memory.py [--minutes 10] [--rate-hz 10] [--param KEY=JSON]``.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from typing import IO

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

STILL_S = 3.0
HEADER = struct.Struct("<q")  # a frame on the pipe: t_ns, then height * width bytes of grey image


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


def _read_exact(fh: IO[bytes], n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = fh.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _frames(shape: tuple[int, int]):  # type: ignore[no-untyped-def]
    """(t_ns, image) from standard input until it closes."""
    import numpy as np

    size = shape[0] * shape[1]
    stdin = sys.stdin.buffer
    while True:
        head = _read_exact(stdin, HEADER.size)
        if head is None:
            return
        data = _read_exact(stdin, size)
        if data is None:
            return
        yield HEADER.unpack(head)[0], np.frombuffer(data, np.uint8).reshape(shape)


def child(mode: str, camera: dict[str, object], shape: tuple[int, int], features: int, rate_hz: float,
          params: dict[str, object]) -> None:
    """One measured process: ``baseline`` or ``tracker``; prints one JSON line."""
    import cv2

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.tracking import Tracker

    cv2.setNumThreads(1)
    out: dict[str, object] = {"mode": mode}
    if mode == "baseline":
        last = None
        n = 0
        for _, img in _frames(shape):
            last = img.copy()
            n += 1
        out.update({"frames": n, "peak_rss_mb": _peak_mb(), "last_shape": None if last is None else list(last.shape)})
        print(json.dumps(out))
        return
    cfg = OrbTrackerConfig.model_validate({"camera": camera, "n_features": features, "mapping": "thread",
                                           "mapping_max_lag_keyframes": 1, **params})
    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    tracker = Tracker(cfg, cam)
    states: dict[str, int] = {}
    samples = []
    every = round(60 * rate_hz)
    t0 = time.perf_counter()
    c0 = time.process_time()
    n = 0
    for t_ns, img in _frames(shape):
        state, _ = tracker.track(t_ns, img)
        states[state] = states.get(state, 0) + 1
        n += 1
        if n % every == 0:
            smap = tracker.map
            with smap.lock:
                n_kf = sum(1 for kf in smap.keyframes.values() if not kf.bad)
                n_pts = int(smap.valid[: smap.n].sum())
                kf_dict = len(smap.keyframes)
            samples.append({"minute": round(n / rate_hz / 60.0, 2), "rss_mb": round(_statm_mb(), 1),
                            "keyframes": n_kf, "keyframes_held": kf_dict, "points": n_pts, "points_ever": smap.n,
                            "capacity": len(smap.pos), "wall_s": round(time.perf_counter() - t0, 1),
                            "cpu_s": round(time.process_time() - c0, 1), "states": dict(states)})
            print(json.dumps({"progress": samples[-1]}), file=sys.stderr, flush=True)
    th = tracker.mapper._thread
    mapper_cpu = (time.clock_gettime(time.pthread_getcpuclockid(th.ident))
                  if th is not None and th.ident is not None else 0.0)
    tracker.close()
    out.update({"frames": n, "peak_rss_mb": _peak_mb(), "samples": samples, "states": states,
                "counters": {**tracker.counters, **tracker.mapper.stats}, "mapper_cpu_s": mapper_cpu,
                "span_s": n / rate_hz, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0})
    print(json.dumps(out))


def _spawn(mode: str, args: argparse.Namespace, camera: dict[str, object], shape: tuple[int, int]
           ) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, __file__, "--child", mode, "--camera-json", json.dumps(camera), "--shape",
           f"{shape[0]}x{shape[1]}", "--rate-hz", str(args.rate_hz), "--features", str(args.features),
           *(f"--param={p}" for p in args.param)]
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="walking rendered and tracked, minutes")
    ap.add_argument("--rate-hz", type=float, default=10.0, help="camera frame rate, Hz")
    ap.add_argument("--pattern", default="circle_in", help="simulator walking pattern")
    ap.add_argument("--features", type=int, default=1000, help="ORB features per frame")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=JSON",
                    help="an orb_tracker setting, e.g. keyframe_culling=true (repeatable)")
    ap.add_argument("--child", choices=("baseline", "tracker"), help=argparse.SUPPRESS)
    ap.add_argument("--camera-json", help=argparse.SUPPRESS)
    ap.add_argument("--shape", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        params = {k: json.loads(v) for k, v in (p.split("=", 1) for p in args.param)}
        h, w = (int(x) for x in args.shape.split("x"))
        child(args.child, json.loads(args.camera_json), (h, w), args.features, args.rate_hz, params)
        return

    import numpy as np

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.sim import simulate

    rec = simulate("room", args.pattern, seconds=STILL_S + 60.0 * args.minutes + 1.0, seed=0, still_s=STILL_S,
                   **{"lidar.enabled": False, "camera.rate_hz": args.rate_hz})
    camera = CameraModel.from_calibration(rec.calibration().cameras["cam0"]).config()
    first = round(STILL_S * args.rate_hz)  # from the end of the standing start
    idx = range(first, min(first + round(60.0 * args.minutes * args.rate_hz), len(rec.camera_t_ns)))
    img0 = np.ascontiguousarray(rec.image(idx[0]), dtype=np.uint8)
    shape = (int(img0.shape[0]), int(img0.shape[1]))
    kids = {mode: _spawn(mode, args, camera, shape) for mode in ("baseline", "tracker")}
    t0 = time.perf_counter()
    render_s = 0.0
    for n, i in enumerate(idx):
        t1 = time.perf_counter()
        img = img0 if n == 0 else np.ascontiguousarray(rec.image(i), dtype=np.uint8)
        render_s += time.perf_counter() - t1
        msg = HEADER.pack(int(rec.camera_t_ns[i])) + img.tobytes()
        for p in kids.values():
            assert p.stdin is not None
            p.stdin.write(msg)
        if (n + 1) % 600 == 0:
            print(f"frame {n + 1}/{len(idx)}: {time.perf_counter() - t0:.0f} s, rendering {render_s:.0f} s",
                  file=sys.stderr, flush=True)
    res = {}
    for mode, p in kids.items():
        assert p.stdin is not None and p.stdout is not None
        p.stdin.close()
        out = p.stdout.read().decode()
        if p.wait() != 0:
            raise SystemExit(f"{mode} process failed (exit {p.returncode})")
        res[mode] = json.loads(out.strip().splitlines()[-1])
    b, t = res["baseline"], res["tracker"]
    print(f"orb_tracker memory over {args.minutes:g} minutes of a simulated room walk ({args.pattern}, "
          f"{shape[1]}x{shape[0]}), {t['frames']} frames at {args.rate_hz:g} Hz, every frame rendered on the fly "
          f"(rendering {render_s:.0f} s); {args.features} features, thread mapping, settings "
          f"{args.param or 'default'}; load average {os.getloadavg()[0]:.1f}")
    print(f"  peak RSS: baseline (modules + frame reading) {b['peak_rss_mb']:.0f} MB, "
          f"tracker {t['peak_rss_mb']:.0f} MB, difference {t['peak_rss_mb'] - b['peak_rss_mb']:.0f} MB")
    print(f"  {'minute':>6s} {'RSS MB':>7s} {'keyframes':>9s} {'(held)':>7s} {'points':>7s} {'(ever)':>7s} "
          f"{'cpu s':>7s}")
    for s in t["samples"]:
        print(f"  {s['minute']:6.1f} {s['rss_mb']:7.0f} {s['keyframes']:9d} {s['keyframes_held']:7d} "
              f"{s['points']:7d} {s['points_ever']:7d} {s['cpu_s']:7.0f}")
    print(f"  states {t['states']}; counters {t['counters']}")
    print(f"  local mapping thread CPU {t['mapper_cpu_s']:.0f} s = {t['mapper_cpu_s'] / t['span_s']:.2f} of the "
          f"{t['span_s']:.0f} s input span; tracker process CPU {t['cpu_s']:.0f} s, wall {t['wall_s']:.0f} s "
          f"(frames fed as fast as they are rendered and tracked)")


if __name__ == "__main__":
    main()
