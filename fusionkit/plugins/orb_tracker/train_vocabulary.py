"""Train the ORB vocabulary shipped as ``data/orb_vocabulary.npz``.

Training frames (none of them KITTI, none from the walks the tests and benchmarks evaluate on):

* the simulator's room with texture seed 11 (the tests use seed 0): 'erratic' and 'head_turns' walks,
  every 4th frame;
* the simulator's trail (seed 3), every 4th frame of its first 30 s;
* the 20 EuRoC V1_01 frames of ``../shared/data/euroc_v101_micro`` when that folder is present.

ORB features are those the tracker extracts (same extractor settings, 1000 per frame).  Run from the
repository root::

    .venv/bin/python -m fusionkit.plugins.orb_tracker.train_vocabulary [--out PATH] [--k 10] [--depth 4]
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.orb_tracker.features import OrbExtractor
from fusionkit.plugins.orb_tracker.vocabulary import train_vocabulary

log = logging.getLogger(__name__)

DEFAULT_OUT = Path(__file__).parent / "data" / "orb_vocabulary.npz"


def _sim_frames(scenario: str, pattern: str, seed: int, seconds: float, stride: int) -> list[NDArray[np.uint8]]:
    from fusionkit.sim import simulate

    settings: dict[str, Any] = {"lidar.enabled": False}
    rec = simulate(scenario, pattern, seconds=seconds, seed=seed, still_s=1.0, **settings)
    return [rec.image(i) for i in range(10, len(rec.camera_t_ns), stride)]


def _euroc_frames(root: Path) -> list[NDArray[np.uint8]]:
    import cv2

    folder = root / "mav0" / "cam0" / "data"
    if not folder.is_dir():
        log.warning("%s not found: training without the EuRoC frames", folder)
        return []
    out: list[NDArray[np.uint8]] = []
    for f in sorted(folder.glob("*.png")):
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is not None:
            out.append(np.asarray(img, dtype=np.uint8))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .npz")
    ap.add_argument("--k", type=int, default=10, help="branching factor")
    ap.add_argument("--depth", type=int, default=4, help="tree depth (levels)")
    ap.add_argument("--euroc", type=Path, default=Path("../shared/data/euroc_v101_micro"))
    ap.add_argument("--stride", type=int, default=4, help="use every n-th simulated frame")
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.perf_counter()
    sources = {
        "sim room seed 11 erratic 20 s": _sim_frames("room", "erratic", 11, 20.0, a.stride),
        "sim room seed 11 head_turns 20 s": _sim_frames("room", "head_turns", 11, 20.0, a.stride),
        "sim trail seed 3 trail 30 s": _sim_frames("trail", "trail", 3, 30.0, a.stride),
        "EuRoC V1_01 first 20 cam0 frames": _euroc_frames(a.euroc),
    }
    ext = OrbExtractor(1000)
    descs = []
    for name, frames in sources.items():
        for img in frames:
            descs.append(ext.extract(img).desc)
        log.info("%s: %d frames", name, len(frames))
    n_desc = sum(len(d) for d in descs)
    log.info("%d images, %d descriptors (%.0f s)", len(descs), n_desc, time.perf_counter() - t0)
    info = {"trained_on": {k: len(v) for k, v in sources.items()}, "n_images": len(descs),
            "n_descriptors": n_desc, "trainer": "fusionkit.plugins.orb_tracker.train_vocabulary"}
    voc = train_vocabulary(descs, a.k, a.depth, info=info, progress=log.info)
    voc.save(a.out)
    log.info("%d words -> %s (%.0f kB, %.0f s)", voc.n_words, a.out, a.out.stat().st_size / 1e3,
             time.perf_counter() - t0)


if __name__ == "__main__":
    main()
