"""The ORB tracker in thread mode with an artificially slow back end, on KITTI 06 frames 0-50.

Each keyframe's local mapping starts only after ``--delay`` seconds (a starved mapping thread, as on a
loaded machine).  Tracking must not depend on it: the same frames tracked and about the same Sim3 ATE
for every delay.  Prints, per delay, the tracking state of every frame (i = initializing, o = ok,
l = lost), the ATE and the keyframe count.

Run: ``.venv/bin/python benchmarks/orb_slow_mapper.py [--frames 31] [--delays 0 0.3 1.0]``
(needs ``../shared/data/kitti06_mono_51frames``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=31, help="KITTI frames from the first (at most 51)")
    ap.add_argument("--delays", type=float, nargs="+", default=[0.0, 0.3, 1.0],
                    help="seconds each keyframe waits before it is mapped")
    ap.add_argument("--features", type=int, default=1500, help="ORB features per frame")
    args = ap.parse_args()

    root = Path(__file__).resolve().parents[1]
    data = root.parent / "shared" / "data" / "kitti06_mono_51frames"
    if not data.is_dir():
        sys.exit(f"{data}: not found")
    sys.path.insert(0, str(root / "tests" / "plugins" / "orb_tracker"))
    from conftest import Kitti, run_node, sim3_ate  # the tests' KITTI loader and ATE

    from fusionkit.plugins.orb_tracker import mapping

    steps = mapping.LocalMapper._process_steps
    delay = {"s": 0.0}

    def slow(self: mapping.LocalMapper, kf: object) -> None:
        time.sleep(delay["s"])
        steps(self, kf)  # type: ignore[arg-type]

    mapping.LocalMapper._process_steps = slow  # type: ignore[method-assign]
    kitti = Kitti(data)
    for d in args.delays:
        delay["s"] = d
        poses, ctx = run_node(kitti.frames[: args.frames], camera=kitti.camera, mapping="thread",
                              n_features=args.features)
        states = "".join(p.status[0] for p in poses)
        rmse, n = sim3_ate(poses, kitti.truth)
        print(f"delay {d:.2f} s: {states}  Sim3 ATE {rmse:.3f} m over {n} poses, keyframes "
              f"{ctx.counters.get('keyframes')}, waits for new points {ctx.counters.get('waited_for_new_points', 0)}")


if __name__ == "__main__":
    main()
