"""Do two versions of ``orb_tracker`` track the same? Every frame's state and pose, and the final map.

Speed-ups of the tracker must not change its results (the square room walk is chaotic in its fast
corners: a different tie between two equal Hamming distances can move it from 0.02 to 0.23 m).  This
runs :class:`Tracker` with inline mapping (deterministic) over cached frames and saves, per walk, each
frame's state and ``T_c_w``, the counters, every keyframe's pose and every valid map point; ``--compare``
prints, walk by walk, whether the states and counters are equal and the largest pose and point
differences of two such files.

Walks: the simulated room, 'circle_in' 80 frames (``bench_orb.py``'s) and 'square_cw' 90 frames
(``tests/plugins/orb_tracker/test_sim_room.py``'s), both from 3 s in, 1000 features, each with inline and
with 'pipelined' mapping (the mapping thread whose results reach the map at fixed points: deterministic
too); and KITTI 06 frames 0-50 (``../shared/data/kitti06_mono_51frames``, 1500 features, inline) when
present.  (Plain 'thread' mapping is not repeatable run to run, so it is not compared.)

To compare with an older commit, run this script (from this tree) with ``PYTHONPATH`` at an archive of
that commit's ``fusionkit`` folder, then with this tree::

    git archive <commit> fusionkit | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old .venv/bin/python benchmarks/orb_identity.py --save /tmp/old.npz
    PYTHONPATH=$PWD .venv/bin/python benchmarks/orb_identity.py --save /tmp/new.npz
    .venv/bin/python benchmarks/orb_identity.py --compare /tmp/old.npz /tmp/new.npz

``--reference`` runs this tree with its reference paths instead of the fast ones (the k-d tree window
matcher), in the same process, and compares at once.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

#: Counters of how often tracking found the mapping thread behind: they follow the machine's load, not the
#: results, so they are printed but not compared.
TIMING_COUNTERS = frozenset({"waited_for_new_points", "new_points_wait_timeouts", "waited_for_mapping"})


def _walks(cache: str) -> list[tuple[str, list[Any], list[int], dict[str, Any], int]]:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from orb_room_frames import walk

    out = []
    for pattern, n in (("circle_in", 80), ("square_cw", 90)):
        w = walk(pattern, 3.0 + n / 20.0 + 1.0, cache, start=60, stop=60 + n, log=False)
        idx = range(60, 60 + n)
        out.append((f"{pattern}_{n}", [w.image(i) for i in idx], [int(w.t_ns[i]) for i in idx], w.camera, 1000))
    root = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti06_mono_51frames"
    if root.is_dir():
        from fusionkit.core.types import CameraFrame
        from fusionkit.plugins.kitti.config import KittiConfig
        from fusionkit.plugins.kitti.reader import KittiReader
        from fusionkit.plugins.orb_tracker.camera import CameraModel

        reader = KittiReader(str(root), KittiConfig())
        frames = [r for r in reader.iter_stream("cam0") if isinstance(r, CameraFrame)]
        cam = CameraModel.from_calibration(reader.calibration().cameras["cam0"]).config()
        out.append(("kitti06_51", [f.image for f in frames], [f.t_ns for f in frames], cam, 1500))
    else:
        print(f"KITTI: {root} not found, skipped")
    return out


def run(cache: str) -> dict[str, np.ndarray]:
    """Each walk tracked with inline mapping, and the room walks also with 'pipelined' mapping (the
    deterministic mapping thread) where the version has it; arrays named ``<walk>/<what>``."""
    import cv2

    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
    from fusionkit.plugins.orb_tracker.features import to_grey
    from fusionkit.plugins.orb_tracker.tracking import Tracker

    cv2.setNumThreads(1)
    out: dict[str, np.ndarray] = {}
    from pydantic import ValidationError

    runs = []
    for name, images, t_ns, camera, n_features in _walks(cache):
        runs.append((name, images, t_ns, camera, n_features, "inline"))
        if not name.startswith("kitti"):
            runs.append((f"{name}_pipelined", images, t_ns, camera, n_features, "pipelined"))
    for name, images, t_ns, camera, n_features, mode in runs:
        try:
            cfg = OrbTrackerConfig.model_validate({"camera": camera, "n_features": n_features, "mapping": mode})
        except ValidationError:
            print(f"{name}: mapping {mode!r} not in this version, skipped")
            continue
        cam = CameraModel.from_config(cfg.camera)
        assert cam is not None
        tracker = Tracker(cfg, cam)
        states, poses = [], []
        for t, img in zip(t_ns, images, strict=True):
            state, T = tracker.track(t, to_grey(img))
            states.append(state)
            poses.append(np.array(T, dtype=np.float64))
        tracker.close()
        smap = tracker.map
        kfs = sorted(smap.keyframes.values(), key=lambda kf: kf.id)
        valid = np.flatnonzero(smap.valid[: smap.n])
        out[f"{name}/states"] = np.array(states)
        out[f"{name}/T_c_w"] = np.stack(poses)
        out[f"{name}/counters"] = np.array(sorted(f"{k}={v}" for k, v in tracker.counters.items()
                                                  if k not in TIMING_COUNTERS))
        out[f"{name}/timing_counters"] = np.array(sorted(f"{k}={v}" for k, v in tracker.counters.items()
                                                         if k in TIMING_COUNTERS))
        out[f"{name}/kf_ids"] = np.array([kf.id for kf in kfs], dtype=np.int64)
        out[f"{name}/kf_bad"] = np.array([kf.bad for kf in kfs])
        out[f"{name}/kf_T_c_w"] = np.stack([kf.T_c_w for kf in kfs])
        out[f"{name}/point_ids"] = valid.astype(np.int64)
        out[f"{name}/points"] = smap.pos[valid].copy()
        print(f"{name}: {states.count('ok')}/{len(states)} ok, {len(kfs)} keyframes, {len(valid)} points", flush=True)
    return out


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    """Print the differences walk by walk; True when states, counters, keyframes and point ids are equal
    and every pose and point agrees within 1e-9 (metres, map units)."""
    same_all = True
    for name in sorted({k.split("/")[0] for k in a} | {k.split("/")[0] for k in b}):
        if f"{name}/states" not in a or f"{name}/states" not in b:
            print(f"{name}: only in one file")
            same_all = False
            continue

        def get(x: dict[str, np.ndarray], what: str, name: str = name) -> np.ndarray:
            return x[f"{name}/{what}"]

        discrete = {what: np.array_equal(get(a, what), get(b, what))
                    for what in ("states", "counters", "kf_ids", "kf_bad", "point_ids")}
        dT = float(np.max(np.abs(get(a, "T_c_w") - get(b, "T_c_w"))))
        dK = (float(np.max(np.abs(get(a, "kf_T_c_w") - get(b, "kf_T_c_w")))) if discrete["kf_ids"] else np.inf)
        dP = (float(np.max(np.abs(get(a, "points") - get(b, "points")), initial=0.0)) if discrete["point_ids"]
              else np.inf)
        same = all(discrete.values()) and max(dT, dK, dP) <= 1e-9
        same_all &= same
        first = ""
        if not discrete["states"] or dT > 1e-9:
            diff = np.flatnonzero((get(a, "states") != get(b, "states"))
                                  | (np.abs(get(a, "T_c_w") - get(b, "T_c_w")).max(axis=(1, 2)) > 1e-9))
            first = f"; first different frame {int(diff[0]) if len(diff) else '-'}"
        timing = ""
        if f"{name}/timing_counters" in a and f"{name}/timing_counters" in b:
            ta, tb = (" ".join(get(x, "timing_counters").tolist()) or "-" for x in (a, b))
            timing = f"; (timing counters, not compared: {ta} / {tb})"
        print(f"{name}: {'IDENTICAL' if same else 'DIFFERENT'}; equal: "
              + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in discrete.items())
              + f"; max |dT_c_w| {dT:.1e}, keyframes {dK:.1e}, points {dP:.1e}{first}{timing}")
    return same_all


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--save", help="run and save the results to this .npz")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two saved files")
    ap.add_argument("--reference", action="store_true",
                    help="run with the fast paths and with the reference paths, and compare")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "fusionkit_orb_room"),
                    help="folder for the rendered frames")
    args = ap.parse_args()
    if args.compare:
        a, b = (dict(np.load(p)) for p in args.compare)
        sys.exit(0 if compare(a, b) else 1)
    if args.reference:
        import functools

        from fusionkit.plugins.orb_tracker import loop_closing, mapping, matching, tracking

        fast = run(args.cache)
        users = (tracking, mapping, loop_closing)
        for mod in users:
            mod.match_windowed = functools.partial(matching.match_windowed, use_tree=True)  # type: ignore[attr-defined]
        try:
            ref = run(args.cache)
        finally:
            for mod in users:
                mod.match_windowed = matching.match_windowed  # type: ignore[attr-defined]
        sys.exit(0 if compare(ref, fast) else 1)
    res = run(args.cache)
    if args.save:
        np.savez_compressed(args.save, **res)  # type: ignore[arg-type]
        print(f"saved {args.save}")


if __name__ == "__main__":
    main()
