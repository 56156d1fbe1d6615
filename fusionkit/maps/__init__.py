"""Maps out: OctoMap trees (``.bt`` / ``.ot``) through the real OctoMap library, point clouds
(``.ply`` / ``.pcd``) through open3d, and the ENU datum written beside a map."""

from fusionkit.maps.builder import OctoMapBuilder, scan_points
from fusionkit.maps.datum import EnuDatum, datum_path, read_datum, write_datum
from fusionkit.maps.leaves import LeafArrays, extract_leaves
from fusionkit.maps.octomap_io import (
    MapStats,
    OccupancyParams,
    map_stats,
    new_octree,
    occupied_centers,
    read_octree,
    write_octree,
)
from fusionkit.maps.pointcloud import read_point_cloud, write_point_cloud
from fusionkit.maps.records import PointCloud

__all__ = [
    "EnuDatum",
    "LeafArrays",
    "MapStats",
    "OccupancyParams",
    "OctoMapBuilder",
    "PointCloud",
    "datum_path",
    "extract_leaves",
    "map_stats",
    "new_octree",
    "occupied_centers",
    "read_datum",
    "read_octree",
    "read_point_cloud",
    "scan_points",
    "write_datum",
    "write_octree",
    "write_point_cloud",
]
