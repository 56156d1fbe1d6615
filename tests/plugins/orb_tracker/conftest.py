"""Shared helpers: the KITTI 06 subset through the kitti reader, Sim3-aligned ATE through fusionkit.eval."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from fusionkit.core.node import NodeContext
from fusionkit.core.profiling import Profiler
from fusionkit.core.types import CameraFrame, PoseEstimate, Record
from fusionkit.eval.align import umeyama
from fusionkit.plugins.kitti.config import KittiConfig
from fusionkit.plugins.kitti.reader import KittiReader
from fusionkit.plugins.orb_tracker.camera import CameraModel
from fusionkit.plugins.orb_tracker.config import OrbTrackerConfig
from fusionkit.plugins.orb_tracker.node import OrbTracker

KITTI = "kitti06_mono_51frames"


class Kitti:
    """Frames, truth and the orb_tracker camera section of one KITTI sequence folder."""

    def __init__(self, root: Path) -> None:
        self.reader = KittiReader(str(root), KittiConfig())
        self.frames: list[CameraFrame] = [r for r in self.reader.iter_stream("cam0") if isinstance(r, CameraFrame)]
        self.truth: list[PoseEstimate] = [r for r in self.reader.iter_stream("truth")
                                          if isinstance(r, PoseEstimate)]
        cam = self.reader.calibration().cameras["cam0"]
        self.camera = CameraModel.from_calibration(cam).config()


@pytest.fixture(scope="session")
def kitti(shared_data: Callable[[str], Path]) -> Kitti:
    return Kitti(shared_data(KITTI))


def run_node(records: Iterator[Record] | list[Record], profile: bool = False,
             **params: object) -> tuple[list[PoseEstimate], NodeContext]:
    """Feed records on port ``camera`` (or ``prior`` for poses given as ('prior', rec)) and collect poses."""
    out: list[PoseEstimate] = []
    ctx = NodeContext("orb", lambda port, rec: out.append(rec), profiler=Profiler(enabled=profile))  # type: ignore[arg-type]
    node = OrbTracker("orb", OrbTrackerConfig.model_validate(params), ctx)
    for rec in records:
        if isinstance(rec, tuple):
            node.process(rec[0], rec[1])
        else:
            node.process("camera", rec)
    node.close()
    return out, ctx


def sim3_ate(poses: list[PoseEstimate], truth: list[PoseEstimate]) -> tuple[float, int]:
    """RMSE (m) of the Sim3-aligned positions of the 'ok' poses against truth at the same times."""
    by_t = {p.t_ns: p for p in truth}
    ok = [p for p in poses if p.status == "ok" and p.t_ns in by_t]
    est = np.array([p.p_m for p in ok])
    ref = np.array([by_t[p.t_ns].p_m for p in ok])
    S = umeyama(est, ref, with_scale=True)
    err = S.apply(est) - ref
    return float(np.sqrt((err**2).sum(1).mean())), len(ok)


@pytest.fixture(scope="session")
def run_orb() -> Callable[..., tuple[list[PoseEstimate], NodeContext]]:
    return run_node


@pytest.fixture(scope="session")
def ate() -> Callable[[list[PoseEstimate], list[PoseEstimate]], tuple[float, int]]:
    return sim3_ate
