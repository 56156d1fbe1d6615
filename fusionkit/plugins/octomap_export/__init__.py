"""The ``octomap_export`` sink: an OctoMap (``.bt``, optionally ``.ot``) and a point cloud of the run's
occupied voxels, built with the real OctoMap library from LIDAR scans and the fused pose."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.plugins.octomap_export.node import OctoMapExport


@hookimpl
def fusionkit_register_sinks() -> list[type]:
    return [OctoMapExport]
