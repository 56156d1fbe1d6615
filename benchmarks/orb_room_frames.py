"""Simulated room walks for the ORB loop-closure figures, rendered once and cached on disk.

Rendering is slow (about 0.3-0.9 s a frame on a loaded machine), so a walk's frames are written to
``CACHE/<scenario>_<pattern>_s<seed>_<seconds>s/`` as one ``.npy`` per frame beside ``meta.npz`` (the
frame times, the exact camera poses ``T_world_cam`` and the camera calibration) and read back on the
next run.  Run it alone to fill the cache::

    .venv/bin/python benchmarks/orb_room_frames.py --pattern square_cw --seconds 40 --cache runs/orb_room
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass
class Walk:
    """Cached frames of one simulated walk."""

    folder: Path
    t_ns: NDArray[np.int64]
    T_world_cam: NDArray[np.float64]  # (N, 4, 4)
    camera: dict[str, Any]  # orb_tracker camera section

    def image(self, i: int) -> NDArray[np.uint8]:
        return np.load(self.folder / f"{i:05d}.npy")

    def __len__(self) -> int:
        return len(self.t_ns)


def walk(pattern: str, seconds: float, cache: str | Path, *, seed: int = 0, scenario: str = "room",
         still_s: float = 3.0, start: int = 0, stop: int | None = None, log: bool = True) -> Walk:
    """The walk's frames ``[start, stop)`` rendered into the cache (those missing only); all metadata."""
    from fusionkit.plugins.orb_tracker.camera import CameraModel
    from fusionkit.sim import simulate

    folder = Path(cache) / f"{scenario}_{pattern}_s{seed}_{seconds:g}s"
    folder.mkdir(parents=True, exist_ok=True)
    rec = simulate(scenario, pattern, seconds=seconds, seed=seed, still_s=still_s, **{"lidar.enabled": False})
    t = np.asarray(rec.camera_t_ns, dtype=np.int64)
    meta = folder / "meta.npz"
    if not meta.exists():
        T = np.stack([rec.T_world_cam(int(x)) for x in t])
        cam = CameraModel.from_calibration(rec.calibration().cameras["cam0"]).config()
        np.savez(meta, t_ns=t, T_world_cam=T, camera=json.dumps(cam))
    m = np.load(meta)
    stop = len(t) if stop is None else min(stop, len(t))
    for i in range(start, stop):
        f = folder / f"{i:05d}.npy"
        if not f.exists():
            tmp = folder / f"{i:05d}.tmp.npy"
            np.save(tmp, rec.image(i))
            tmp.replace(f)
            if log and i % 50 == 0:
                print(f"rendered {folder.name} frame {i}/{stop}", flush=True)
    return Walk(folder, m["t_ns"], m["T_world_cam"], json.loads(str(m["camera"])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pattern", default="square_cw")
    ap.add_argument("--scenario", default="room")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--stop", type=int, default=None)
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "orb_room"))
    a = ap.parse_args()
    w = walk(a.pattern, a.seconds, a.cache, seed=a.seed, scenario=a.scenario, start=a.start, stop=a.stop)
    print(f"{w.folder}: {len(w)} frames")


if __name__ == "__main__":
    main()
