"""What a HUD shows for one pose of the wearer: the HUD model.

Everything stays in the world frame and only the wearer's pose moves.  For each pose
``T_world_display`` (the display's optical frame in the world) one :meth:`HudModel.update`

1. culls the map's voxel blocks, then voxels, against the view frustum and the map range, and picks
   the level of detail by octree depth as a refining traversal would: a node is split while it
   projects larger than ``lod_pixels``, so far regions are drawn with coarser voxels and the drawn
   voxels never overlap;
2. culls the markers (targets, paths, robots; in any frame of the transform tree) the same way,
   with their own, longer range, so far markers are never clipped with the map;
3. fills the marker budget (2000 by default) by priority, then by distance;
4. projects what is kept through the display model, and returns the differences from the previous
   update: added, modified (moved on screen or resized) and removed ids.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fusionkit.core.frames import TransformTree, inv_se3
from fusionkit.errors import GraphError
from fusionkit.hud.camera import DisplayModel
from fusionkit.hud.lod import VoxelPyramid, voxel_id_label
from fusionkit.hud.markers import MARKER_KINDS, Marker

__all__ = ["KIND_VOXEL", "HudDiff", "HudItems", "HudModel", "HudSettings", "HudUpdate"]

log = logging.getLogger(__name__)

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: ``HudItems.kind`` code of a map voxel; markers use 1 + their index in :data:`MARKER_KINDS`.
KIND_VOXEL = 0
_MARKER_BIT = np.int64(1) << np.int64(62)


@dataclass(frozen=True)
class HudSettings:
    """Culling, budget and level-of-detail settings (see the ``hud_overlay`` schema for each)."""

    budget: int = 2000
    map_range_m: float = 200.0
    marker_range_m: float = 1.0e5
    lod_pixels: float = 2.0
    voxel_priority: int = 0
    modify_tolerance_px: float = 0.5


@dataclass(frozen=True)
class HudItems:
    """What is drawn in one update, best first: ids, pixels, range, drawn size, kind, octree depth."""

    ids: I64
    uv_px: F64
    range_m: F64
    size_px: F64
    kind: NDArray[np.int8]
    depth: NDArray[np.int8]

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @staticmethod
    def empty() -> HudItems:
        return HudItems(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                        np.zeros(0, np.int8), np.zeros(0, np.int8))

    def take(self, idx: NDArray[np.intp]) -> HudItems:
        return HudItems(self.ids[idx], self.uv_px[idx], self.range_m[idx], self.size_px[idx], self.kind[idx],
                        self.depth[idx])


@dataclass(frozen=True)
class HudDiff:
    """Ids added, modified and removed since the previous update (each sorted)."""

    added: I64
    modified: I64
    removed: I64


@dataclass(frozen=True)
class HudUpdate:
    t_ns: int
    items: HudItems
    diff: HudDiff
    stats: dict[str, int] = field(default_factory=dict)


@dataclass
class _MarkerTable:
    markers: list[Marker]
    ids: I64
    pos_world: F64  # NaN rows for markers in time-varying frames
    dynamic: list[int]
    priority: F64
    size_m: F64
    kind: NDArray[np.int8]


_EMPTY: tuple[Any, ...] = (np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, np.int8),
                           np.zeros(0, np.int8), np.zeros(0))


def _gather(start: I64, stop: I64) -> NDArray[np.intp]:
    """Concatenated ``arange(start[i], stop[i])`` without a Python loop."""
    lengths = stop - start
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.intp)
    offsets = np.repeat(start - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    return (offsets + np.arange(total)).astype(np.intp)


class HudModel:
    """The HUD's world content (map pyramid and markers) and the per-pose update that shows it.

    :param display: the display or camera model.
    :param pyramid: the map's voxels by octree depth (None: markers only).
    :param tree: the transform tree markers' frames are looked up in.
    :param T_world_map: where the map's frame sits in the world (identity by default).
    """

    def __init__(self, display: DisplayModel, settings: HudSettings | None = None, *,
                 pyramid: VoxelPyramid | None = None, tree: TransformTree | None = None,
                 world_frame: str = "world", T_world_map: F64 | None = None) -> None:
        self.display = display
        self.settings = settings or HudSettings()
        self.pyramid = pyramid
        self.tree = tree if tree is not None else TransformTree()
        self.world_frame = world_frame
        self.T_world_map = np.eye(4) if T_world_map is None else np.asarray(T_world_map, dtype=float)
        self.counters: dict[str, int] = {}
        self._markers = _MarkerTable([], np.zeros(0, np.int64), np.zeros((0, 3)), [], np.zeros(0), np.zeros(0),
                                     np.zeros(0, np.int8))
        self._prev = HudItems.empty()
        self._prev_sorted: I64 = np.zeros(0, np.int64)
        self._prev_order: NDArray[np.intp] = np.zeros(0, np.intp)
        self._refine_m = self._refine_distances()

    # -- content ------------------------------------------------------------------------------
    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _refine_distances(self) -> F64:
        """``E[d]``: a depth-``d`` node nearer than this projects larger than ``lod_pixels`` and is refined."""
        res = self.pyramid.resolution_m if self.pyramid is not None else 1.0
        sizes = res * np.exp2(16.0 - np.arange(17, dtype=np.float64))
        return sizes * self.display.focal_px / self.settings.lod_pixels

    def set_markers(self, markers: Sequence[Marker]) -> None:
        """Replace the marker list.  Markers in a frame the tree does not know are skipped and counted."""
        kept: list[Marker] = []
        pos: list[F64] = []
        dynamic: list[int] = []
        for m in markers:
            p = np.array([*m.position_m, 1.0])
            if m.frame == self.world_frame:
                pos.append(p[:3])
            elif not self.tree.has_frame(m.frame) or not self.tree.has_frame(self.world_frame):
                self._count("markers_unknown_frame")
                log.warning("marker %r: frame %r is not in the transform tree; skipped", m.id, m.frame)
                continue
            else:
                try:
                    pos.append((self.tree.lookup(self.world_frame, m.frame) @ p)[:3])
                except GraphError:  # time-varying (or not yet connected): looked up at every update
                    pos.append(np.full(3, np.nan))
                    dynamic.append(len(kept))
            kept.append(m)
        n = len(kept)
        self._markers = _MarkerTable(
            kept, _MARKER_BIT | np.arange(n, dtype=np.int64), np.asarray(pos, dtype=float).reshape(n, 3), dynamic,
            np.array([m.priority for m in kept], dtype=float), np.array([m.size_m for m in kept], dtype=float),
            np.array([1 + MARKER_KINDS.index(m.kind) for m in kept], dtype=np.int8))

    def label(self, item_id: int) -> str:
        """The display-facing id of an item: a marker's own id, or ``v<depth>:<key>`` for a voxel."""
        if item_id & int(_MARKER_BIT):
            return self._markers.markers[item_id & ((1 << 62) - 1)].id
        return voxel_id_label(item_id)

    def marker(self, item_id: int) -> Marker | None:
        return self._markers.markers[item_id & ((1 << 62) - 1)] if item_id & int(_MARKER_BIT) else None

    # -- one update ---------------------------------------------------------------------------
    def update(self, T_world_display: F64, t_ns: int = 0) -> HudUpdate:
        """Cull, budget, level of detail, projection and differences for one display pose."""
        stats: dict[str, int] = {}
        T_display_world = inv_se3(T_world_display)
        markers = self._marker_items(T_display_world, t_ns, stats)
        need = self.settings.budget - int((markers[6] > self.settings.voxel_priority).sum())
        parts = [self._voxels(T_display_world @ self.T_world_map, stats, need), markers]
        ids = np.concatenate([p[0] for p in parts])
        uv = np.concatenate([p[1] for p in parts])
        rng = np.concatenate([p[2] for p in parts])
        size = np.concatenate([p[3] for p in parts])
        kind = np.concatenate([p[4] for p in parts])
        depth = np.concatenate([p[5] for p in parts])
        prio = np.concatenate([p[6] for p in parts])
        stats["candidates"] = len(ids)
        # budget: priority first, then distance; an O(n) partition, then a sort of what is kept
        score = rng - prio * 1.0e12
        budget = self.settings.budget
        if len(ids) > budget:
            keep = np.argpartition(score, budget - 1)[:budget]
            stats["over_budget"] = int(len(ids) - budget)
        else:
            keep = np.arange(len(ids))
        keep = keep[np.argsort(score[keep], kind="stable")]
        items = HudItems(ids[keep], uv[keep], rng[keep], size[keep], kind[keep], depth[keep])
        stats["drawn"] = len(items)
        diff = self._diff(items)
        return HudUpdate(int(t_ns), items, diff, stats)

    def _voxels(self, T_disp_map: F64, stats: dict[str, int], need: int) -> tuple[Any, ...]:
        """Map voxels in view; only the ``need`` nearest can win the budget, so far blocks are skipped
        once that many nearer voxels are known."""
        R = T_disp_map[:3, :3]
        t = T_disp_map[:3, 3]
        disp = self.display
        lv_of: list[NDArray[np.intp]] = []
        blk_of: list[NDArray[np.intp]] = []
        dmin_of: list[F64] = []
        cnt_of: list[I64] = []
        n_blocks = 0
        if self.pyramid is not None and need > 0:
            E = self._refine_m
            coarsest = len(self.pyramid.levels) - 1
            rng = self.settings.map_range_m
            for li, lv in enumerate(self.pyramid.levels):
                if not len(lv):
                    continue
                d = lv.depth
                bc = lv.block_centers_m @ R.T + t
                br = lv.block_radius_m
                bd = np.sqrt(np.einsum("ij,ij->i", bc, bc))
                ok = bd - br <= rng
                if li != coarsest:  # some voxel's parent may be refined
                    ok &= bd - br - 0.87 * lv.voxel_size_m * 2.0 < E[d - 1]
                ok &= lv.block_has_leaf | (bd + br >= E[d])  # some voxel may stay unrefined
                ok &= disp.spheres_in_frustum(bc, br)
                n_blocks += len(br)
                kept = np.flatnonzero(ok)
                lv_of.append(np.full(len(kept), li, dtype=np.intp))
                blk_of.append(kept)
                dmin_of.append(np.maximum(bd[kept] - br[kept], 0.0))
                cnt_of.append(lv.block_stop[kept] - lv.block_start[kept])
        if not lv_of:
            stats.update(blocks=n_blocks, blocks_kept=0, voxels_tested=0)
            return _EMPTY
        dmin = np.concatenate(dmin_of)
        order = np.argsort(dmin, kind="stable")
        lvi = np.concatenate(lv_of)[order]
        blk = np.concatenate(blk_of)[order]
        dmin = dmin[order]
        cnt = np.concatenate(cnt_of)[order]
        cum = np.cumsum(cnt)
        # nearest blocks first, in growing chunks, until `need` voxels are known; then only the blocks
        # whose nearest point is closer than the need-th voxel so far can still win the budget
        parts: list[tuple[Any, ...]] = []
        n_tested = n_used = 0
        start, target, got = 0, 2 * need, 0
        while start < len(blk):
            stop = min(int(np.searchsorted(cum, (cum[start - 1] if start else 0) + target)) + 1, len(blk))
            sl = np.arange(start, stop)
            if got >= need:
                kth = float(np.partition(np.concatenate([p[2] for p in parts]), need - 1)[need - 1])
                sl = np.arange(start, len(blk))
                sl = sl[dmin[sl] <= kth]
                stop = len(blk)
            if len(sl):
                part = self._block_voxels(lvi[sl], blk[sl], R, t)
                parts.append(part)
                got += len(part[0])
                n_used += len(sl)
                n_tested += int(cnt[sl].sum())
            start = stop
            target *= 2
        stats.update(blocks=n_blocks, blocks_kept=n_used, voxels_tested=n_tested)
        if not parts:
            return _EMPTY
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(7))

    def _block_voxels(self, lvi: NDArray[np.intp], blk: NDArray[np.intp], R: F64, t: F64) -> tuple[Any, ...]:
        """Candidates from the voxels of the given (level, block) pairs."""
        assert self.pyramid is not None
        disp = self.display
        f = disp.focal_px
        out: list[tuple[Any, ...]] = []
        E = self._refine_m
        coarsest = len(self.pyramid.levels) - 1
        near, rng = disp.near_m, self.settings.map_range_m
        for li in np.unique(lvi).tolist():
            lv = self.pyramid.levels[li]
            b = blk[lvi == li]
            idx = _gather(lv.block_start[b], lv.block_stop[b])
            inner = li != coarsest
            if inner and lv.has_coarse:  # a leaf coarser than this cut is drawn at its own level
                idx = idx[lv.own_depth[idx] == lv.depth]
            # cheapest tests first, each on what the previous one kept
            pc = lv.centers_m[idx] @ R.T + t
            front = pc[:, 2] > near
            idx, pc = idx[front], pc[front]
            d = np.sqrt(np.einsum("ij,ij->i", pc, pc))
            # drawn where a refining traversal stops: the parent is refined, the voxel is not (or is a leaf)
            sel = d <= rng
            if not lv.all_leaves:
                sel &= lv.is_leaf[idx] | (d >= E[lv.own_depth[idx]])
            idx, pc, d = idx[sel], pc[sel], d[sel]
            if inner:
                pp = lv.parent_centers_m[idx] @ R.T + t
                sel = np.sqrt(np.einsum("ij,ij->i", pp, pp)) < E[lv.own_depth[idx] - 1]
                idx, pc, d = idx[sel], pc[sel], d[sel]
            size_px = f * lv.sizes_m[idx] / pc[:, 2]
            uv = disp.project(pc)
            vis = disp.in_image(uv, size_px / 2.0)
            idx = idx[vis]
            ids = lv.ids[idx]
            out.append((ids, uv[vis], d[vis], size_px[vis], np.zeros(len(idx), np.int8), lv.own_depth[idx],
                        np.full(len(idx), float(self.settings.voxel_priority))))
        if not out:
            return _EMPTY
        return tuple(np.concatenate([o[i] for o in out]) for i in range(7))

    def _marker_items(self, T_display_world: F64, t_ns: int, stats: dict[str, int]) -> tuple[Any, ...]:
        mt = self._markers
        pos = mt.pos_world
        valid = np.ones(len(pos), dtype=bool)
        if mt.dynamic:
            pos = pos.copy()
            for i in mt.dynamic:
                m = mt.markers[i]
                try:
                    T = self.tree.lookup(self.world_frame, m.frame, t_ns)
                except GraphError:
                    valid[i] = False
                    continue
                pos[i] = T[:3, :3] @ np.asarray(m.position_m) + T[:3, 3]
            missing = int((~valid).sum())
            if missing:
                stats["markers_no_transform"] = missing
                self._count("markers_no_transform", missing)
        pc = pos @ T_display_world[:3, :3].T + T_display_world[:3, 3]
        d = np.linalg.norm(pc, axis=1)
        sel = valid & (pc[:, 2] > self.display.near_m) & (d <= self.settings.marker_range_m)
        idx = np.flatnonzero(sel)
        pc, d = pc[idx], d[idx]
        size_px = self.display.focal_px * mt.size_m[idx] / pc[:, 2]
        uv = self.display.project(pc)
        vis = self.display.in_image(uv, size_px / 2.0)
        idx = idx[vis]
        return (mt.ids[idx], uv[vis], d[vis], size_px[vis], mt.kind[idx], np.full(len(idx), -1, np.int8),
                mt.priority[idx])

    def _diff(self, items: HudItems) -> HudDiff:
        order = np.argsort(items.ids, kind="stable")
        cur = items.ids[order]
        prev = self._prev_sorted
        common, ip, ic = np.intersect1d(prev, cur, assume_unique=True, return_indices=True)
        added = np.setdiff1d(cur, prev, assume_unique=True)
        removed = np.setdiff1d(prev, cur, assume_unique=True)
        a = self._prev_order[ip]
        b = order[ic]
        tol = self.settings.modify_tolerance_px
        moved = (np.abs(self._prev.uv_px[a] - items.uv_px[b]).max(axis=1, initial=0.0) > tol) | (
            np.abs(self._prev.size_px[a] - items.size_px[b]) > tol)
        self._prev, self._prev_sorted, self._prev_order = items, cur, order
        return HudDiff(added, common[moved], removed)

    def reset(self) -> None:
        """Forget the previous update: the next one adds everything it shows."""
        self._prev = HudItems.empty()
        self._prev_sorted = np.zeros(0, np.int64)
        self._prev_order = np.zeros(0, np.intp)
