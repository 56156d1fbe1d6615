"""The ``hector_lidar`` source: Hector-style 2D LIDAR SLAM with attitude compensation.

Model code: :mod:`.grid` (multi-resolution log-odds map, bilinear lookup), :mod:`.matcher`
(Gauss-Newton and correlative search), :mod:`.attitude` (levelling with the IMU), :mod:`.slam`
(the loop), :mod:`.mapio` (map_server PGM + YAML and PNG export).
"""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.hector_lidar.node import HectorLidar


@hookimpl
def fusionkit_register_sources() -> list[type]:
    return [HectorLidar]
