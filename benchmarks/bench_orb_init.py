"""The monocular initializer's parallax pre-check, on and off, side by side on the same frames.

    .venv/bin/python benchmarks/bench_orb_init.py [--frames 100] [--features 1000] [--no-kitti]

Data: the first ``--frames`` frames of the simulated helmet walk of ``benchmarks/bench_pipeline.py``
(``runs/bench_pipeline/circle_in_20s``, written by ``fusionkit simulate --pattern circle_in --seconds 20``
if absent: 3 s standing still, then walking), and KITTI 06 frames 0-50 (``../shared/data``) if present.

Each is fed to the orb_tracker node twice, inline mapping: with ``reconstruct``'s pre-check as it is
(``precheck_fraction`` 0.2) and with it off (0: every still frame fits, decomposes and triangulates both
models, as before the pre-check).  Printed for each: the frame at which the tracker initialized, the
initializer's calls, how many were refused before matching and how many fitted models, the process
CPU time of the frames up to and including the initialization (ORB extraction included) and of the
whole pass, the initialization's model, point count and parallax, and for KITTI the Sim3-aligned ATE
of the 51 frames.
"""

from __future__ import annotations

import argparse
import functools
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from unittest import mock

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
REC = ROOT / "runs" / "bench_pipeline" / "circle_in_20s"


def sim_frames(n: int) -> tuple[list[Any], dict[str, Any]]:
    from fusionkit.core.types import CameraFrame
    from fusionkit.plugins.euroc.config import EurocConfig
    from fusionkit.plugins.euroc.reader import EurocReader
    from fusionkit.plugins.orb_tracker.camera import CameraModel

    if not (REC / "mav0" / "cam0" / "data.csv").is_file():
        subprocess.run([sys.executable, "-m", "fusionkit.cli", "simulate", "--pattern", "circle_in", "--seconds",
                        "20", "--output", str(REC), "-q"], check=True, cwd=ROOT)
    reader = EurocReader(str(REC), EurocConfig())
    frames = [r for r, _ in zip(reader.iter_stream("cam0"), range(n), strict=False) if isinstance(r, CameraFrame)]
    return frames, CameraModel.from_calibration(reader.calibration().cameras["cam0"]).config()


def run(frames: list[Any], camera: dict[str, Any], features: int, fraction: float | None) -> dict[str, Any]:
    from fusionkit.core.node import NodeContext
    from fusionkit.plugins.orb_tracker import tracking
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.initializer import reconstruct
    from fusionkit.plugins.orb_tracker.node import OrbTracker

    calls: list[tuple[str, Any]] = []

    def counted(*a: Any, **k: Any) -> Any:
        res = (reconstruct if fraction is None else functools.partial(reconstruct, precheck_fraction=fraction))(*a, **k)
        calls.append((res[1], res[0]))
        return res

    out: list[Any] = []
    ctx = NodeContext("orb", lambda port, rec: out.append(rec))
    node = OrbTracker("orb", OrbTrackerConfig.model_validate({"camera": camera, "n_features": features,
                                                              "mapping": "inline"}), ctx)
    cpu_init = 0.0
    c0 = time.process_time()
    with mock.patch.object(tracking, "reconstruct", counted):
        for f in frames:
            t = time.process_time()
            node.process("camera", f)
            if not any(p.status == "ok" for p in out[-1:]) or sum(p.status == "ok" for p in out) == 1:
                cpu_init += time.process_time() - t
    node.close()
    cpu_all = time.process_time() - c0
    states = [p.status for p in out]
    first = states.index("ok") if "ok" in states else None
    fitted = sum(1 for reason, _ in calls if "before" not in reason and not reason.startswith("only"))
    unmatched = sum(1 for reason, _ in calls if "before matching" in reason)
    ok = [r for reason, r in calls if r is not None]
    return {"first": first, "calls": len(calls), "fitted": fitted, "unmatched": unmatched, "cpu_init": cpu_init,
            "cpu_all": cpu_all, "init": ok[0] if ok else None, "poses": out, "counters": dict(ctx.counters)}


def kitti() -> tuple[list[Any], dict[str, Any], dict[int, Any]] | None:
    root = ROOT.parent / "shared" / "data" / "kitti06_mono_51frames"
    if not root.is_dir():
        return None
    from fusionkit.core.types import CameraFrame
    from fusionkit.plugins.kitti.config import KittiConfig
    from fusionkit.plugins.kitti.reader import KittiReader
    from fusionkit.plugins.orb_tracker.camera import CameraModel

    reader = KittiReader(str(root), KittiConfig())
    frames = [r for r in reader.iter_stream("cam0") if isinstance(r, CameraFrame)]
    truth = {p.t_ns: p.p_m for p in reader.iter_stream("truth")}  # type: ignore[attr-defined]
    cam = CameraModel.from_calibration(reader.calibration().cameras["cam0"]).config()
    return frames, cam, truth


def ate(poses: list[Any], truth: dict[int, Any]) -> float:
    from fusionkit.eval.align import umeyama

    ok = [p for p in poses if p.status == "ok" and p.t_ns in truth]
    est = np.array([p.p_m for p in ok])
    ref = np.array([truth[p.t_ns] for p in ok])
    S = umeyama(est, ref, with_scale=True)
    return float(np.sqrt(((S.apply(est) - ref) ** 2).sum(1).mean()))


def show(name: str, r: dict[str, Any], extra: str = "") -> None:
    init = r["init"]
    what = (f"{init.model}, {len(init.points_ref)} points, parallax {init.parallax_deg:.2f} deg" if init is not None
            else "not initialized")
    print(f"{name:34s} init at frame {r['first']}; initializer calls {r['calls']}, not matched {r['unmatched']}, "
          f"fitted models {r['fitted']}; "
          f"CPU to init {r['cpu_init']:.2f} s, whole pass {r['cpu_all']:.2f} s; {what}{extra}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames of the simulated walk (3 s still start)")
    ap.add_argument("--features", type=int, default=1000, help="ORB features per frame (KITTI: 1500)")
    ap.add_argument("--no-kitti", action="store_true", help="the simulated walk only")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    frames, cam = sim_frames(args.frames)
    on, off = run(frames, cam, args.features, None), run(frames, cam, args.features, 0.0)
    show("sim walk, pre-check on", on)
    show("sim walk, pre-check off", off)
    if on["init"] is not None and off["init"] is not None:
        same = np.allclose(on["init"].T_cur_ref, off["init"].T_cur_ref) and on["first"] == off["first"]
        print(f"  same initialization frame and T_cur_ref: {same}; CPU to init on / off "
              f"{on['cpu_init'] / max(off['cpu_init'], 1e-9):.2f}")
    k = None if args.no_kitti else kitti()
    if k is None and not args.no_kitti:
        print("KITTI 06: ../shared/data/kitti06_mono_51frames not found, skipped")
    if k is None:
        return
    kf, kc, truth = k
    kon, koff = run(kf, kc, 1500, None), run(kf, kc, 1500, 0.0)
    show("KITTI 06 0-50, pre-check on", kon, f"; ATE {ate(kon['poses'], truth):.3f} m")
    show("KITTI 06 0-50, pre-check off", koff, f"; ATE {ate(koff['poses'], truth):.3f} m")


if __name__ == "__main__":
    main()
