"""The ``rosbag`` reader: ROS 1 ``.bag`` and ROS 2 bags (sqlite3 folders, ``.mcap``) through rosbags."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.rosbag.reader import RosbagReader


@hookimpl
def fusionkit_register_readers() -> list[type]:
    return [RosbagReader]
