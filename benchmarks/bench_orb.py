"""Tracking-thread time per frame of ``orb_tracker`` against bare ORB extraction, on the simulated room.

Data: the simulator's textured room (752 x 480, EuRoC cam0 model with radial-tangential distortion,
20 Hz), a walk of ``--frames`` frames starting 3 s in; frames are rendered once into ``--cache``
(``benchmarks/orb_room_frames.py``; later runs read them back) and held in memory before any timing.

Side by side, in the same run, on the same frames, alternating passes (``--repeats``):

* ``bare ORB``: ``cv2.ORB_create(nfeatures=N).detectAndCompute`` per frame (the baseline);
* ``tracker``: :meth:`Tracker.track` per frame with the local mapping in its own thread
  (``mapping_max_lag_keyframes=1``: tracking never waits for it), ``n_features=N``.

Per-frame figures are medians and 95th percentiles over all frames of all passes, by wall time and by
the calling thread's CPU time (``time.thread_time``: the tracking thread only, not the mapping thread;
on a shared, loaded machine it is what a free core would give).  Ratio = tracker / bare ORB.
The local mapping's time per keyframe and its busy fraction of the 20 Hz input span are printed too,
by its thread's wall time and by its thread's CPU time (busy < 1: it keeps up with the camera).
Peak resident memory of the process is reported (short run; the 10-minute figure is
``benchmarks/bench_orb_memory.py``).

Run: ``.venv/bin/python benchmarks/bench_orb.py [--frames 80] [--repeats 2] [--features 1000]``.
OpenCV is limited to one thread for both.

``--accuracy`` prints instead the accuracy figures of the tests, measured the same way: Sim3-aligned ATE
on KITTI 06 frames 0-50 (``../shared/data/kitti06_mono_51frames``; inline and thread mapping) and on
the simulated room ('circle_in' and 'square_cw', 80 and 120 frames), with the tracking states.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def _pct(v: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(v, q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=80, help="frames per timed pass")
    ap.add_argument("--repeats", type=int, default=2, help="timed passes of each")
    ap.add_argument("--features", type=int, default=1000, help="ORB features per frame (both)")
    ap.add_argument("--pattern", default="circle_in", help="simulator walking pattern")
    ap.add_argument("--accuracy", action="store_true", help="print the accuracy figures instead")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "fusionkit_orb_room"),
                    help="folder for the rendered frames")
    args = ap.parse_args()
    if args.accuracy:
        accuracy(args.cache)
        return

    import cv2

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.tracking import Tracker

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from orb_room_frames import walk

    cv2.setNumThreads(1)
    first = 60
    w = walk(args.pattern, 3.0 + args.frames / 20.0 + 1.0, args.cache, start=first, stop=first + args.frames)
    idx = list(range(first, first + args.frames))
    frames = [w.image(i) for i in idx]
    t_ns = [int(w.t_ns[i]) for i in idx]
    cfg = OrbTrackerConfig.model_validate({"camera": w.camera, "n_features": args.features, "mapping": "thread",
                                           "mapping_max_lag_keyframes": 1})
    cam = CameraModel.from_config(cfg.camera)
    assert cam is not None
    orb = cv2.ORB_create(nfeatures=args.features)

    base_wall: list[float] = []
    base_cpu: list[float] = []
    ours_wall: list[float] = []
    ours_cpu: list[float] = []
    ours_ok_wall: list[float] = []
    ours_ok_cpu: list[float] = []
    mapping: list[tuple[str, float]] = []
    states: list[str] = []
    n_kf = []
    mapping_cpu = 0.0
    for _ in range(args.repeats):
        for f in frames:
            t0, c0 = time.perf_counter(), time.thread_time()
            orb.detectAndCompute(f, None)
            base_wall.append(time.perf_counter() - t0)
            base_cpu.append(time.thread_time() - c0)
        tracker = Tracker(cfg, cam, record=lambda name, start, dur: mapping.append((name, dur)))
        states = []
        for t, f in zip(t_ns, frames, strict=True):
            t0, c0 = time.perf_counter(), time.thread_time()
            state, _ = tracker.track(t, f)
            dw, dc = time.perf_counter() - t0, time.thread_time() - c0
            ours_wall.append(dw)
            ours_cpu.append(dc)
            if state == "ok":
                ours_ok_wall.append(dw)
                ours_ok_cpu.append(dc)
            states.append(state)
        th = tracker.mapper._thread
        if th is not None and th.ident is not None:
            tracker.mapper.wait_idle()
            mapping_cpu += time.clock_gettime(time.pthread_getcpuclockid(th.ident))
        tracker.close()
        n_kf.append(tracker.counters.get("keyframes", 0))
    per_kf: dict[int, float] = {}
    cycles = [d for name, d in mapping if name == "cycle"]  # one per mapped keyframe, all its steps
    busy = sum(cycles) if cycles else sum(d for _, d in mapping)
    n_map = sum(1 for name, _ in mapping if name == "keyframe_insertion")
    span_s = args.repeats * args.frames / 20.0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    del per_kf
    print(f"orb_tracker vs bare ORB, 752x480 room ({args.pattern}), {args.frames} frames x {args.repeats} "
          f"repeats, {args.features} features, OpenCV 1 thread; load average {os.getloadavg()[0]:.1f}")
    print(f"  {'per frame [ms]':28s} {'median':>8s} {'p95':>8s}   {'cpu median':>10s} {'cpu p95':>8s}")

    def row(name: str, w: list[float], c: list[float]) -> None:
        print(f"  {name:28s} {1e3 * statistics.median(w):8.1f} {1e3 * _pct(w, 95):8.1f}   "
              f"{1e3 * statistics.median(c):10.1f} {1e3 * _pct(c, 95):8.1f}")

    row("bare ORB detectAndCompute", base_wall, base_cpu)
    row("tracker, all frames", ours_wall, ours_cpu)
    if ours_ok_wall:
        row("tracker, frames tracked ok", ours_ok_wall, ours_ok_cpu)
    print(f"  ratio tracker / bare ORB, median: {statistics.median(ours_wall) / statistics.median(base_wall):.2f} "
          f"(wall), {statistics.median(ours_cpu) / statistics.median(base_cpu):.2f} (thread cpu)")
    print(f"  ratio tracker / bare ORB, p95:    {_pct(ours_wall, 95) / _pct(base_wall, 95):.2f} (wall), "
          f"{_pct(ours_cpu, 95) / _pct(base_cpu, 95):.2f} (thread cpu)")
    print(f"  last pass: {states.count('ok')} of {len(states)} frames ok, {states.count('lost')} lost; "
          f"keyframes per pass {n_kf}")
    if n_map:
        print(f"  local mapping: {n_map} keyframes mapped, {1e3 * busy / n_map:.0f} ms per keyframe (wall, "
              f"shares the GIL), {1e3 * mapping_cpu / n_map:.0f} ms (its thread's CPU); busy "
              f"{busy / span_s:.2f} (wall) and {mapping_cpu / span_s:.2f} (CPU) of the {span_s:.1f} s the input "
              f"spans at 20 Hz")
    print(f"  peak resident memory of this process: {peak_mb:.0f} MB (short run, renderer included)")


def _track(frames: list, camera: dict, **params: object) -> tuple[list, dict]:  # type: ignore[type-arg]
    from fusionkit.core.node import NodeContext
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.node import OrbTracker

    out: list = []  # type: ignore[type-arg]
    ctx = NodeContext("orb", lambda port, rec: out.append(rec))
    node = OrbTracker("orb", OrbTrackerConfig.model_validate({"camera": camera, **params}), ctx)
    for f in frames:
        node.process("camera", f)
    node.close()
    return out, ctx.counters


def _ate(poses: list, truth: dict) -> str:  # type: ignore[type-arg]
    import numpy as np

    from fusionkit.eval.align import umeyama

    ok = [p for p in poses if p.status == "ok" and p.t_ns in truth]
    est = np.array([p.p_m for p in ok])
    ref = np.array([truth[p.t_ns] for p in ok])
    S = umeyama(est, ref, with_scale=True)
    rmse = float(np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean()))
    states = [p.status for p in poses]
    first = states.index("ok") if "ok" in states else len(states)
    after = states[first:]
    path = float(np.linalg.norm(np.diff(ref, axis=0), axis=1).sum())
    return (f"ATE {rmse:.3f} m over {path:.1f} m; initialized at frame {first}; after it "
            f"{after.count('ok')}/{len(after)} ok")


def accuracy(cache: str) -> None:
    from pathlib import Path

    from fusionkit.plugins.kitti.config import KittiConfig
    from fusionkit.plugins.kitti.reader import KittiReader
    from fusionkit.plugins.orb_tracker.camera import CameraModel

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from orb_room_frames import walk

    root = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti06_mono_51frames"
    if root.is_dir():
        reader = KittiReader(str(root), KittiConfig())
        frames = list(reader.iter_stream("cam0"))
        truth = {p.t_ns: p.p_m for p in reader.iter_stream("truth")}  # type: ignore[attr-defined]
        cam = CameraModel.from_calibration(reader.calibration().cameras["cam0"]).config()
        for mode in ("inline", "thread"):
            for n in (1500, 2000):
                poses, counters = _track(frames, cam, mapping=mode, n_features=n)
                print(f"KITTI 06 0-50, {mode:6s} mapping, {n} features: {_ate(poses, truth)}; "
                      f"keyframes {counters.get('keyframes')}")
    else:
        print(f"KITTI: {root} not found, skipped")
    from fusionkit.core.types import CameraFrame

    for pattern, n in (("circle_in", 80), ("circle_in", 120), ("square_cw", 120)):
        w = walk(pattern, 3.0 + n / 20.0 + 1.0, cache, start=60, stop=60 + n, log=False)
        idx = range(60, 60 + n)
        frames = [CameraFrame(int(w.t_ns[i]), "cam0", w.image(i)) for i in idx]
        truth = {int(w.t_ns[i]): w.T_world_cam[i][:3, 3] for i in idx}
        poses, counters = _track(frames, w.camera, mapping="inline", n_features=1000)
        print(f"sim room {pattern:9s} {n} frames, inline, 1000 features: {_ate(poses, truth)}; "
              f"keyframes {counters.get('keyframes')}")


if __name__ == "__main__":
    main()
