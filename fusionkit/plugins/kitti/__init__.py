"""The ``kitti`` reader: KITTI odometry sequences (image folder, calib.txt, times.txt, poses)."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.kitti.reader import KittiReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [KittiReader]
