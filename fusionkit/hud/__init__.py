"""The HUD model: what a heads-up display shows for each pose of the wearer (culling, marker budget,
level of detail by octree depth, stable ids with add / modify / delete differences, projection)."""

from fusionkit.hud.camera import DisplayModel
from fusionkit.hud.lod import VoxelLevel, VoxelPyramid, build_pyramid, voxel_id_label
from fusionkit.hud.markers import Marker, load_markers
from fusionkit.hud.model import HudDiff, HudItems, HudModel, HudSettings, HudUpdate

__all__ = [
    "DisplayModel",
    "HudDiff",
    "HudItems",
    "HudModel",
    "HudSettings",
    "HudUpdate",
    "Marker",
    "VoxelLevel",
    "VoxelPyramid",
    "build_pyramid",
    "load_markers",
    "voxel_id_label",
]
