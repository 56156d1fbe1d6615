"""Global bundle adjustment: every keyframe and every map point, after a loop closure.

ORB-SLAM runs one after each loop correction.  The Sim3 pose graph moves keyframes as rigid bodies
with a scale each and carries each point with its reference keyframe; it spreads a correction evenly
along the graph, while a monocular map's scale usually breaks at a few places (fast turns).  A full
bundle adjustment on the fused map then puts every segment back at the scale its points and the
loop's shared points ask for.  The first keyframe is held (6 DoF); the scale is left to the data.

The heavy lifting is :func:`fusionkit.plugins.orb_tracker.mapping.bundle_adjust` (the local BA's
Schur-complement Levenberg-Marquardt) over all keyframes; as there, observations whose chi-square
exceeds 5.991 after the last iteration are removed (``remove_outliers``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.mapping import bundle_adjust
from fusionkit.plugins.orb_tracker.slam_map import SlamMap

__all__ = ["global_bundle_adjust"]

log = logging.getLogger(__name__)


def global_bundle_adjust(smap: SlamMap, camera: CameraModel, level_sigma2: NDArray[np.float64], *,
                         iterations: int = 10, remove_outliers: bool = True,
                         should_stop: Callable[[], bool] | None = None) -> int:
    """Bundle-adjust the whole map in place (first keyframe held).  Returns observations removed."""
    with smap.lock:
        kfs = sorted(smap.good_keyframes(), key=lambda k: k.id)
    if len(kfs) < 3:
        return 0
    removed = bundle_adjust(smap, camera, level_sigma2, kfs, fix_first=True, max_nfev=iterations,
                            should_stop=should_stop, remove_outliers=remove_outliers)
    log.info("global BA: %d keyframes, %d observations removed", len(kfs), removed)
    return removed
