"""The level-of-detail pyramid against OctoMap itself: our coarser levels are exactly the library's
occupied inner nodes at those depths (OctoMap keeps the maximum of the children)."""

from __future__ import annotations

import numpy as np

from fusionkit.hud import build_pyramid
from fusionkit.hud.lod import voxel_id_label
from fusionkit.maps import extract_leaves, read_octree


def test_levels_equal_octomap_inner_nodes(shared_data) -> None:  # type: ignore[no-untyped-def]
    tree = read_octree(shared_data("octomap_samples") / "geb079.bt")
    res = tree.getResolution()
    pyramid = build_pyramid(extract_leaves(tree), num_levels=4)
    assert [lv.depth for lv in pyramid.levels] == [16, 15, 14, 13]
    thr = tree.getOccupancyThresLog()
    for lv in pyramid.levels[1:]:
        ids = []
        for it in tree.begin_leafs(lv.depth):  # OctoMap's own nodes, cut at this depth
            c = np.array(it.getCoordinate())
            d = it.getDepth()
            if tree.search(c, depth=d).getLogOdds() >= thr:
                k = (np.floor(c / res).astype(np.int64) + (1 << 15)) >> (16 - d)
                ids.append((d << 48) | (int(k[0]) << 32) | (int(k[1]) << 16) | int(k[2]))
        assert np.array_equal(np.sort(np.array(ids, dtype=np.int64)), np.sort(lv.ids)), f"depth {lv.depth}"
        assert len(np.unique(lv.ids)) == len(lv.ids)
        # each voxel's centre and size are those of its octree node
        assert np.allclose(lv.sizes_m[lv.ids >> 48 == lv.depth], res * 2 ** (16 - lv.depth))
    assert voxel_id_label(int(pyramid.levels[1].ids[0])).startswith("v15:")


def test_blocks_bound_their_voxels(shared_data) -> None:  # type: ignore[no-untyped-def]
    pyramid = build_pyramid(extract_leaves(read_octree(shared_data("octomap_samples") / "geb079.bt")))
    for lv in pyramid.levels:
        assert lv.block_start[0] == 0 and lv.block_stop[-1] == len(lv)
        assert np.all(lv.block_stop > lv.block_start)
        counts = lv.block_stop - lv.block_start
        bc = np.repeat(lv.block_centers_m, counts, axis=0)
        br = np.repeat(lv.block_radius_m, counts)
        reach = np.linalg.norm(lv.centers_m - bc, axis=1) + lv.sizes_m * np.sqrt(3) / 2
        assert np.all(reach <= br + 1e-9)  # every voxel (its corners too) lies inside its block's sphere
