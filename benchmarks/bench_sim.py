"""Render speed of the simulator's room camera at 752 x 480 on one core, side by side with baselines.

Ours (frames per second, 752 x 480, the EuRoC cam0 model, a walking circle in the textured room):

* ``render (blur+noise)``: :meth:`Recording.image` as recordings use it (ray cast every pixel,
  mip-mapped texture, motion blur along the exact image motion, pixel noise);
* ``render (sharp)``: the same without motion blur (``camera.blur_samples=1``).

Baselines on the same frames, in the same run:

* ``warp one plane``: ``cv2.warpPerspective`` of the same texture atlas through one homography (the
  least a renderer of one textured wall can do; no distortion, no depth, no second surface);
* ``ORB extract``: ``cv2.ORB_create(nfeatures=2000).detectAndCompute`` on the rendered frames (what the
  tracker spends on each frame).

Run: ``.venv/bin/python benchmarks/bench_sim.py [--frames 40] [--repeats 3]``.  One thread (OpenCV,
BLAS) pinned to one core; each figure is the median over the repeats, ours and the baselines
alternating so machine load hits all alike.  Frames per second are given by wall time and by the
process's CPU time (on a shared, loaded machine the second is what one free core would give).
Ratio = ours / baseline frames per second.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames per timed pass")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes of each")
    args = ap.parse_args()

    import cv2
    import numpy as np

    from fusionkit.sim import simulate

    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    blur = simulate("room", "circle_in", seconds=3.0 + args.frames / 20.0 + 1.0, seed=0, still_s=3.0,
                    **{"lidar.enabled": False})
    sharp = simulate("room", "circle_in", seconds=3.0 + args.frames / 20.0 + 1.0, seed=0, still_s=3.0,
                     **{"lidar.enabled": False, "camera.blur_samples": 1})
    first = 60  # 3 s in: walking at full speed
    idx = list(range(first, first + args.frames))
    blur.image(idx[0])
    sharp.image(idx[0])  # build renderers and textures outside the timing
    frames = [blur.image(i) for i in idx]
    atlas = blur.scene.atlas.flat[: blur.scene.atlas.size ** 2].reshape(blur.scene.atlas.size, -1)
    H = np.array([[0.9, 0.05, 100.0], [-0.03, 0.95, 80.0], [1e-5, 2e-5, 1.0]])
    orb = cv2.ORB_create(nfeatures=2000)

    def run_blur() -> None:
        for i in idx:
            blur.image(i)

    def run_sharp() -> None:
        for i in idx:
            sharp.image(i)

    def run_warp() -> None:
        for k in range(len(idx)):
            Hk = H.copy()
            Hk[0, 2] += k
            cv2.warpPerspective(atlas, Hk, (752, 480), flags=cv2.INTER_LINEAR)

    def run_orb() -> None:
        for f in frames:
            orb.detectAndCompute(f, None)

    cases = {"render (blur+noise)": run_blur, "render (sharp)": run_sharp, "warp one plane": run_warp,
             "ORB extract": run_orb}
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
    fps = {k: len(idx) / statistics.median(v) for k, v in wall.items()}
    fps_cpu = {k: len(idx) / statistics.median(v) for k, v in cpu.items()}
    n_orb = [len(orb.detect(f, None)) for f in frames]
    print(f"752x480, {len(idx)} frames x {args.repeats} repeats, one thread on one core (median); "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"  {'':22s} {'wall':>12s} {'cpu time':>14s}")
    for name in cases:
        print(f"  {name:22s} {fps[name]:7.1f} fps  {fps_cpu[name]:7.1f} fps")
    for ours in ("render (blur+noise)", "render (sharp)"):
        for base in ("warp one plane", "ORB extract"):
            print(f"  ratio {ours} / {base}: {fps[ours] / fps[base]:.3f} (wall), "
                  f"{fps_cpu[ours] / fps_cpu[base]:.3f} (cpu)")
    print(f"  ORB keypoints per rendered frame (nfeatures=2000): min {min(n_orb)}, median {int(np.median(n_orb))}")


if __name__ == "__main__":
    main()
