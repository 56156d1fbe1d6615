"""The ``octomap_export`` sink: an OctoMap (``.bt``, optionally ``.ot``) and a point cloud of the run's
occupied voxels, built with the real OctoMap library from LIDAR scans (placed by the fused pose) and 3D point clouds
(depth rays, map points: the ``points`` stream type this plugin registers)."""

from __future__ import annotations

from fusionkit.hookspecs import hookimpl
from fusionkit.maps.records import PointCloud
from fusionkit.plugins.octomap_export.node import OctoMapExport


@hookimpl
def fusionkit_register_record_types() -> dict[str, type]:
    return {PointCloud.type_name: PointCloud}


@hookimpl
def fusionkit_register_sinks() -> list[type]:
    return [OctoMapExport]
