"""Level of detail by octree depth: the occupied voxels of a map at the finest depth and at coarser
depths, laid out once so that a HUD update only does vectorised culling.

A coarser level ``d`` holds one voxel per depth-``d`` node that has an occupied leaf below it (as
OctoMap's inner nodes take their children's maximum); a leaf already coarser than ``d`` (a pruned
region) stays as it is.  Which level draws a region is decided as in a tree traversal that refines
a node while it projects larger than a threshold: a voxel is drawn when its parent would be refined
and it would not (or it is a leaf), so the drawn voxels never overlap.  Within each level the voxels
are sorted into blocks of ``2**block_shift`` voxels per side (leaves and inner nodes apart), each
with a bounding sphere, so a pose culls whole blocks before single voxels.

A voxel's id packs its depth and its key at that depth, so it is the same from one update to the
next and from one run to the next: ``id = depth << 48 | kx << 32 | ky << 16 | kz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from fusionkit.maps.leaves import KEY_OFFSET, TREE_DEPTH, LeafArrays

__all__ = ["VoxelLevel", "VoxelPyramid", "build_pyramid", "voxel_id_label"]

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]


@dataclass(frozen=True)
class VoxelLevel:
    """The occupied nodes of the tree cut at one depth, block-sorted, with each block's bounding sphere.

    ``ids >> 48`` is each voxel's own depth: ``depth`` itself, or less for a leaf already coarser than
    the cut (a pruned region).  ``is_leaf`` marks voxels that are leaves of the tree (nothing finer
    below them); ``parent_centers_m`` is the centre of each voxel's parent node.
    """

    depth: int
    voxel_size_m: float
    centers_m: F64
    sizes_m: F64
    ids: I64
    is_leaf: NDArray[np.bool_]
    parent_centers_m: F64
    block_centers_m: F64
    block_radius_m: F64
    block_start: I64
    block_stop: I64
    block_has_leaf: NDArray[np.bool_]
    own_depth: NDArray[np.int8] = field(init=False, repr=False)
    has_coarse: bool = field(init=False, repr=False)
    all_leaves: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        own = (self.ids >> 48).astype(np.int8)
        object.__setattr__(self, "own_depth", own)
        object.__setattr__(self, "has_coarse", bool(np.any(own != self.depth)))
        object.__setattr__(self, "all_leaves", bool(self.is_leaf.all()))

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class VoxelPyramid:
    """Levels from the finest depth (index 0) to the coarsest."""

    levels: tuple[VoxelLevel, ...]
    resolution_m: float

    @property
    def num_voxels(self) -> int:
        return sum(len(lv) for lv in self.levels)


def _pack(depth: I64 | int, k: I64) -> I64:
    d = np.asarray(depth, dtype=np.int64)
    return (d << 48) | (k[:, 0] << 32) | (k[:, 1] << 16) | k[:, 2]


def voxel_id_label(vid: int) -> str:
    """A readable form of a voxel id: ``v<depth>:<kx>,<ky>,<kz>``."""
    return f"v{vid >> 48}:{(vid >> 32) & 0xFFFF},{(vid >> 16) & 0xFFFF},{vid & 0xFFFF}"


def _node_centers(keys_d: I64, depth: I64 | int, res: float) -> F64:
    """Centre (metres) of depth-``depth`` nodes given their keys at that depth."""
    shift = TREE_DEPTH - np.asarray(depth, dtype=np.int64)
    lo = (keys_d << shift[..., None] if shift.ndim else keys_d << shift) - KEY_OFFSET
    half = np.exp2(shift.astype(np.float64)) / 2.0
    return (lo + (half[..., None] if shift.ndim else half)) * res


def _unique(a: I64) -> I64:
    """Sorted unique values of a 1-D int64 array (a sort: here much faster than np.unique's hashing)."""
    s = np.sort(a)
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


def _unpack(packed: I64) -> I64:
    return np.stack([(packed >> 32) & 0xFFFF, (packed >> 16) & 0xFFFF, packed & 0xFFFF], axis=1)


def _level(depth: int, keys16: I64, leaf_depth: I64, res: float, block_shift: int) -> VoxelLevel:
    fine = leaf_depth >= depth
    # finer leaves merge into their depth-`depth` ancestor; coarser (pruned) leaves stay themselves
    packed = _unique(_pack(0, keys16[fine] >> (TREE_DEPTH - depth)))
    exact = _unique(_pack(0, keys16[leaf_depth == depth] >> (TREE_DEPTH - depth)))
    k_fine = _unpack(packed)
    coarse_d = leaf_depth[~fine]
    k_coarse = keys16[~fine] >> (TREE_DEPTH - coarse_d)[:, None]
    d_all = np.concatenate([np.full(len(k_fine), depth, dtype=np.int64), coarse_d])
    k_all = np.concatenate([k_fine, k_coarse]).astype(np.int64)
    is_leaf = np.concatenate([np.isin(packed, exact, assume_unique=True), np.ones(len(coarse_d), dtype=bool)])
    ids = _pack(d_all, k_all)
    centers = _node_centers(k_all, d_all, res)
    parents = _node_centers(k_all >> 1, np.maximum(d_all - 1, 0), res)
    sizes = res * np.exp2((TREE_DEPTH - d_all).astype(np.float64))
    # blocks: the depth-(depth - block_shift) ancestor of every voxel's centre
    bshift = TREE_DEPTH - max(depth - block_shift, 1)
    bkey = (np.floor(centers / res).astype(np.int64) + KEY_OFFSET) >> bshift
    # leaves and inner nodes go to separate blocks: only leaves stay drawn however near the viewer is
    bid = _pack(0, bkey) | (is_leaf.astype(np.int64) << 60)
    order = np.argsort(bid, kind="stable")
    ids, centers, sizes, bid = ids[order], centers[order], sizes[order], bid[order]
    is_leaf, parents = is_leaf[order], parents[order]
    start = np.flatnonzero(np.r_[True, bid[1:] != bid[:-1]]) if len(bid) else np.zeros(0, dtype=np.int64)
    stop = np.r_[start[1:], len(bid)].astype(np.int64)
    counts = stop - start
    if len(start):
        bc = np.add.reduceat(centers, start, axis=0) / counts[:, None]
        reach = np.linalg.norm(centers - np.repeat(bc, counts, axis=0), axis=1) + sizes * (np.sqrt(3.0) / 2.0)
        br = np.maximum.reduceat(reach, start)
        has_leaf = np.logical_or.reduceat(is_leaf, start)
    else:
        bc = np.zeros((0, 3))
        br = np.zeros(0)
        has_leaf = np.zeros(0, dtype=bool)
    return VoxelLevel(depth, res * 2.0 ** (TREE_DEPTH - depth), centers, sizes, ids, is_leaf, parents, bc, br,
                      start.astype(np.int64), stop, has_leaf)


def build_pyramid(leaves: LeafArrays, *, num_levels: int = 6, block_shift: int = 4) -> VoxelPyramid:
    """The occupied leaves at the finest depth present and ``num_levels - 1`` coarser depths."""
    occ = leaves.occupied
    res = leaves.resolution_m
    keys16 = leaves.keys()[occ]
    leaf_depth = leaves.depth[occ].astype(np.int64)
    finest = int(leaf_depth.max()) if len(leaf_depth) else TREE_DEPTH
    depths = [d for d in range(finest, finest - num_levels, -1) if d >= 1]
    return VoxelPyramid(tuple(_level(d, keys16, leaf_depth, res, block_shift) for d in depths), res)
