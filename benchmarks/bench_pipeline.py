"""The whole helmet pipeline against real time, side by side with bare ORB extraction on the same frames.

    .venv/bin/python benchmarks/bench_pipeline.py [--seconds 20] [--pattern circle_in]
        [--blas-threads 1] [--mapping config|inline|thread|pipelined] [--mapping-lag K] [--opencv-threads N]
        [--no-profile] [--per-thread] [--set NODE.PARAM=VALUE ...] [--prefetch N]

Data: a simulated helmet walk (``fusionkit simulate --pattern P --seconds S``: a EuRoC folder, 20 Hz
752 x 480 grey frames, 200 Hz IMU), written once under ``runs/bench_pipeline/`` and read back by later
runs.  The pipeline is ``configs/helmet_vio.yaml`` with its input section replaced by the EuRoC folder's
streams (``reader: euroc``, ``imu0``, ``cam0``), written beside the recording.

In one run, on the same frames:

* ``bare ORB`` (the baseline): every frame's PNG read once, then ``cv2.ORB_create(nfeatures=N)
  .detectAndCompute`` on each (N = the config's ``n_features``), timed in wall and process CPU time;
  one pass before and one after the pipeline, the better of the two is the baseline;
* ``pipeline``: ``fusionkit run COPY --input REC --output runs/bench_pipeline/run_P_S -q
  --blas-threads B [--profile]`` in a child process: wall time, and the child's CPU time (user + sys
  over all its threads, from ``getrusage``).

Figures: the real-time factor (recording span / wall time), CPU seconds per recording second (the
figure that reads on a loaded machine: 2 cores give 2 CPU s per second), and pipeline CPU / bare ORB
CPU.  With ``--profile`` (the default) the run's ``profile.csv`` is summarised per node and thread
(``fusionkit profile`` does the same in full): total wall time of each node's cycles and of its
largest tasks, per recording second, and the tracker's keyframe and mapping counters from run.json.
Task times are wall time: on a loaded machine they say where the time goes (shares), not how long.

``--per-thread`` runs the pipeline in this process instead (``runner.run_pipeline``, the engine of
``fusionkit run``, with the same BLAS cap) and samples every thread's scheduler statistics from /proc
(``schedstat``): time on a CPU, time waiting for a CPU (the machine's load) and the rest, blocked (the
GIL, I/O, waiting for the other thread); for the tracking (main) thread, the local mapping thread and
the native pools (OpenCV, BLAS).  It also prints a
free-core bound, recording span / CPU of the busiest thread: the real-time factor two idle cores could
give at best, with no GIL waits.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "runs" / "bench_pipeline"
FUSIONKIT = [sys.executable, "-m", "fusionkit.cli"]


def recording(pattern: str, seconds: float) -> Path:
    """The simulated walk, written once (``fusionkit simulate``) and reused."""
    rec = OUT / f"{pattern}_{seconds:g}s"
    if not (rec / "mav0" / "cam0" / "data.csv").is_file():
        if rec.exists():
            shutil.rmtree(rec)
        OUT.mkdir(parents=True, exist_ok=True)
        print(f"writing {rec.relative_to(ROOT)} (once) ...", flush=True)
        subprocess.run([*FUSIONKIT, "simulate", "--pattern", pattern, "--seconds", f"{seconds:g}",
                        "--output", str(rec), "-q"], check=True, cwd=ROOT)
    return rec


def pipeline_config(mapping: str, lag: int | None, sets: Sequence[str] = (),
                    prefetch: int | None = None) -> tuple[Path, int]:
    """``configs/helmet_vio.yaml`` reading a EuRoC folder (and the tracker's ``n_features``); ``sets``
    are ``node.param=value`` overrides (value in YAML: ``tracker.ba_window=6``)."""
    cfg = yaml.safe_load((ROOT / "configs" / "helmet_vio.yaml").read_text(encoding="utf-8"))
    cfg["input"] = {"reader": "euroc",
                    "streams": {"imu": {"type": "imu", "source": "imu0"},
                                "cam0": {"type": "camera", "source": "cam0"}},
                    "frames": ["imu0", "cam0"]}
    if prefetch is not None:
        cfg["input"]["params"] = {"prefetch_frames": prefetch}
    params = cfg["nodes"]["tracker"]["params"]
    if mapping != "config":
        params["mapping"] = mapping
    tag = params.get("mapping", "thread")
    if lag is not None:
        params["mapping_max_lag_keyframes"] = lag
        tag += f"lag{lag}"
    if prefetch is not None:
        tag += f"-prefetch{prefetch}"
    for item in sets:
        key, sep, value = item.partition("=")
        node, _, param = key.partition(".")
        if not sep or not param or node not in cfg["nodes"]:
            raise SystemExit(f"--set {item!r}: expected NODE.PARAM=VALUE with NODE one of {sorted(cfg['nodes'])}")
        target = cfg["nodes"][node].setdefault("params", {})
        *parents, leaf = param.split(".")
        for k in parents:
            target = target.setdefault(k, {})
        target[leaf] = yaml.safe_load(value)
        tag += "-" + "".join(c if c.isalnum() else "_" for c in f"{param}{value}")
    path = OUT / f"helmet_vio_euroc_{tag}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    return path, int(params.get("n_features", 1000))


def bare_orb(images: Sequence[Any], n_features: int) -> tuple[float, float]:
    """Wall and process CPU seconds of ORB detection and description on every frame."""
    import cv2

    orb = cv2.ORB_create(nfeatures=n_features)  # type: ignore[attr-defined]
    w0, c0 = time.perf_counter(), time.process_time()
    for img in images:
        orb.detectAndCompute(img, None)
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the simulated walk, s")
    ap.add_argument("--pattern", default="circle_in", help="simulator walking pattern")
    ap.add_argument("--blas-threads", type=int, default=1, help="fusionkit run --blas-threads (0: library default)")
    ap.add_argument("--mapping", default="config", choices=["config", "inline", "thread", "pipelined"],
                    help="the tracker's local mapping: as configured, in the tracking thread, its own thread, or "
                         "its own thread with results at fixed points (pipelined: repeatable)")
    ap.add_argument("--mapping-lag", type=int, default=None,
                    help="the tracker's mapping_max_lag_keyframes (thread mode: 0 = a new keyframe waits for the "
                         "back end; default: as configured)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="override a node parameter of the copy (repeatable), e.g. tracker.keyframe_min_frames=4")
    ap.add_argument("--prefetch", type=int, default=None, metavar="N",
                    help="the euroc reader's prefetch_frames: N frames decoded ahead in a background thread")
    ap.add_argument("--opencv-threads", type=int, default=None,
                    help="OPENCV_FOR_THREADS_NUM for the pipeline and cv2.setNumThreads for the baseline "
                         "(default: OpenCV's own)")
    ap.add_argument("--no-profile", action="store_true", help="run without --profile (no breakdown)")
    ap.add_argument("--per-thread", action="store_true",
                    help="run the pipeline in this process (runner.run_pipeline, as fusionkit run does) and "
                         "report the CPU time of each thread (tracking, local mapping, native pools)")
    args = ap.parse_args()

    import cv2

    if args.opencv_threads is not None:
        cv2.setNumThreads(args.opencv_threads)
    rec = recording(args.pattern, args.seconds)
    cfg_path, n_features = pipeline_config(args.mapping, args.mapping_lag, args.set, args.prefetch)
    pngs = sorted((rec / "mav0" / "cam0" / "data").glob("*.png"))
    w0, c0 = time.perf_counter(), time.process_time()
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in pngs]
    if not images or any(im is None for im in images):
        raise SystemExit(f"{rec}: cannot read its cam0 frames")
    read_wall, read_cpu = time.perf_counter() - w0, time.process_time() - c0
    h, w = images[0].shape[:2]  # type: ignore[union-attr]

    base = [bare_orb(images, n_features)]
    run_dir = OUT / f"run_{args.pattern}_{args.seconds:g}s_{cfg_path.stem.removeprefix('helmet_vio_euroc_')}"
    cmd = [*FUSIONKIT, "run", str(cfg_path), "--input", str(rec), "--output", str(run_dir), "-q",
           "--blas-threads", str(args.blas_threads)]
    if not args.no_profile:
        cmd.append("--profile")
    env = dict(os.environ)
    if args.opencv_threads is not None:
        env["OPENCV_FOR_THREADS_NUM"] = str(args.opencv_threads)
    threads: dict[str, ThreadTimes] = {}
    if args.per_thread:
        pipe_wall, pipe_cpu, threads = in_process(cfg_path, rec, run_dir, args.blas_threads, not args.no_profile)
    else:
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, env=env)
        pipe_wall = time.perf_counter() - w0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        pipe_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    base.append(bare_orb(images, n_features))
    orb_wall, orb_cpu = min(b[0] for b in base), min(b[1] for b in base)

    summary = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    span = float(summary["recording_span_s"])
    rel = os.path.relpath
    print(f"recording: {rel(rec, ROOT)} ({span:.1f} s, {len(images)} frames {w}x{h}); "
          f"config: {rel(cfg_path, ROOT)} (mapping: {args.mapping}, blas threads {args.blas_threads}, "
          f"opencv threads {args.opencv_threads if args.opencv_threads is not None else 'default'}, "
          f"profile {'off' if args.no_profile else 'on'}); run: {rel(run_dir, ROOT)}")
    print(f"{'':44s} {'wall s':>8s} {'CPU s':>8s} {'CPU s/rec s':>12s} {'x real time':>12s}")
    rows = [("PNG reading (cv2.imread, once)", read_wall, read_cpu),
            (f"bare ORB, {n_features} features (baseline, best of 2)", orb_wall, orb_cpu),
            ("helmet pipeline (fusionkit run)", pipe_wall, pipe_cpu)]
    for name, wall, cpu in rows:
        print(f"{name:44s} {wall:8.2f} {cpu:8.2f} {cpu / span:12.3f} {span / wall:12.2f}")
    for name, tt in sorted(threads.items(), key=lambda kv: -kv[1].cpu_s):
        print(f"  thread {name:36s} {'':8s} {tt.cpu_s:8.2f} {tt.cpu_s / span:12.3f}   waiting for a CPU "
              f"{tt.runqueue_s:6.2f} s, blocked {tt.blocked_s:6.2f} s (GIL, I/O, other threads)")
    if threads:
        busiest = max(tt.cpu_s for tt in threads.values())
        print(f"free-core bound (recording span / CPU of the busiest thread; no GIL waits, no other load): "
              f"{span / busiest:.2f}x real time")
    print(f"pipeline / bare ORB: CPU {pipe_cpu / orb_cpu:.2f}x, wall {pipe_wall / orb_wall:.2f}x; "
          f"run.json wall {summary['wall_time_s']:.2f} s, real-time factor {summary['realtime_factor']:.3f}")
    nodes = summary.get("nodes", {})
    for name, nd in nodes.items():
        c = nd.get("counters", {})
        keys = [k for k in ("frames", "keyframes", "keyframes_culled", "loop_candidates", "loops_closed",
                            "state_lost", "initializations") if k in c]
        extra = ", ".join(f"{k} {c[k]}" for k in keys)
        print(f"node {name}: {nd['time_s']:.2f} s in {nd['calls']} calls ({nd['time_s'] / span:.3f} s per rec s)"
              + (f"; {extra}" if extra else ""))
    if not args.no_profile:
        breakdown(run_dir / "profile.csv", span)


@dataclass
class ThreadTimes:
    """One thread's (or one group's) seconds while the pipeline ran: on a CPU, waiting for one (the
    machine's load), and neither (blocked: the GIL, I/O, waiting for another thread)."""

    cpu_s: float = 0.0
    runqueue_s: float = 0.0
    blocked_s: float = 0.0


def in_process(cfg_path: Path, rec: Path, run_dir: Path, blas_threads: int,
               profile: bool) -> tuple[float, float, dict[str, ThreadTimes]]:
    """``run_pipeline`` here (the engine of ``fusionkit run``), sampling every 0.2 s each thread's
    ``/proc/self/task/TID/schedstat``: time on a CPU, time runnable but waiting for a CPU; the rest of
    its life it was blocked.  Python threads by name, the others (OpenCV's and BLAS's pools) as
    ``native``."""
    import threading

    from threadpoolctl import threadpool_limits

    from fusionkit.runner import run_pipeline

    # tid -> name, (run ns, wait ns) when first and last seen, wall when first and last seen
    seen: dict[int, list[Any]] = {}
    done = threading.Event()

    def sample() -> None:
        while True:
            now = time.perf_counter()
            names = {t.native_id: t.name for t in threading.enumerate()}
            for task in Path("/proc/self/task").iterdir():
                tid = int(task.name)
                try:
                    run_ns, wait_ns = (int(v) for v in (task / "schedstat").read_text().split()[:2])
                except (OSError, ValueError):
                    continue
                entry = seen.get(tid)
                if entry is not None and entry[0].startswith("native") and tid in names:
                    entry[0] = names[tid]  # a Python thread first seen before it was registered
                if entry is None:
                    name = names.get(tid) or "native (OpenCV / BLAS pools)"
                    # threads already running count from now, threads born during the run from zero
                    base = (run_ns, wait_ns) if name in ("MainThread", "cpu_sampler") else (0, 0)
                    seen[tid] = entry = [name, base, (run_ns, wait_ns), now, now]
                entry[2], entry[4] = (run_ns, wait_ns), now
            if done.wait(0.2):
                return

    sampler = threading.Thread(target=sample, name="cpu_sampler", daemon=True)
    c0, w0 = time.process_time(), time.perf_counter()
    sampler.start()
    with threadpool_limits(limits=blas_threads) if blas_threads > 0 else contextlib.nullcontext():
        run_pipeline(cfg_path, str(rec), run_dir, profile=profile)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    done.set()
    sampler.join()
    out: dict[str, ThreadTimes] = {}
    for name, (r0, q0), (r1, q1), t_first, t_last in seen.values():
        t = out.setdefault(name, ThreadTimes())
        run, queued = (r1 - r0) / 1e9, (q1 - q0) / 1e9
        t.cpu_s += run
        t.runqueue_s += queued
        t.blocked_s += max(0.0, (t_last - t_first) - run - queued)
    return wall, cpu, out


def breakdown(csv_path: Path, span: float, top: int = 12) -> None:
    """Per node (and thread) cycle totals and the largest tasks, per recording second (wall time)."""
    from fusionkit.eval.profile import summarize_profile

    print(f"breakdown ({os.path.relpath(csv_path, ROOT)}, wall time of each node's own cycles and tasks):")
    print(f"  {'node / task':52s} {'calls':>7s} {'total s':>8s} {'s/rec s':>8s} {'mean ms':>8s} {'% cycle':>8s}")
    for p in summarize_profile(csv_path):
        tot = float(p.cycles_s.sum())
        print(f"  {p.node:52s} {len(p.cycles_s):7d} {tot:8.2f} {tot / span:8.3f} {p.mean_s * 1e3:8.2f} {100.0:8.1f}")
        for t in [t for t in p.tasks if t.depth <= 1 and t.total_s >= 0.01 * tot][:top]:
            name = "  " * (t.depth + 1) + t.path
            print(f"  {name:52s} {t.calls:7d} {t.total_s:8.2f} {t.total_s / span:8.3f} {t.mean_s * 1e3:8.2f} "
                  f"{t.pct_of_cycle:8.1f}")


if __name__ == "__main__":
    main()
