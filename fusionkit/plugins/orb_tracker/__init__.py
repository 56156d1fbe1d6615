"""The ``orb_tracker`` source: monocular ORB visual SLAM (tracking, local mapping, relocalization)."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.orb_tracker.node import OrbTracker


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [OrbTracker]
