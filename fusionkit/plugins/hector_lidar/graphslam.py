"""Graph SLAM for sparse scans: scan-to-local-submap matching, loop closures, a robust pose graph.

Each scan (or, with a motion filter, each scan that moved far enough) becomes a node.  The front end
matches it against a *local submap* (the end points of the last few nodes at their current graph
poses, as a likelihood field ``exp(-d^2 / 2 sigma^2)``): an exhaustive correlative search (Olson, 2009)
around a prediction on a coarse field, the best distinct poses searched again on a fine field, then
Gauss-Newton on the bilinear fine field; the best match, less a motion penalty, ties the node to the
one before.  Distinct poses that score nearly as well (an aliased corridor step) are kept as
alternative measurements of that edge; at the end each is tried in place of the chosen one and kept
where the re-optimised graph's robust cost drops.

With ``odo_information="hessian"`` a step's translation information follows its match's ``J^T J``:
``odo_sigma_m`` along the best-constrained direction, up to ``1 / sqrt(odo_min_conditioning)`` times
more along a weak one (a corridor), so that a slip along a corridor costs the graph little to undo when
a loop disagrees with it.

Every ``loop_every`` nodes, older nodes near the estimate (the radius grows with the distance driven
since the last closure) are grouped into runs of consecutive nodes; the scan is matched against a
submap around the nearest node of each run, with a wide window (the submap stops at an aliased step,
so it is not built across a step that may be wrong).  A match can become a loop edge if it scores
high, constrains both directions (the translation Hessian is not degenerate) and has no distinct
alternative nearly as good.  A loop that moves the scan by more than a gate is held back until a loop
from another nearby scan implies the same correction (pairwise consistency).  After each new loop
the graph is optimised (Gauss-Newton with a Cauchy weight per edge,
:mod:`fusionkit.plugins.hector_lidar.posegraph`), and loop edges the optimised graph disagrees with
are removed.  At the end, every ``loop_every``-th node is also matched against *later* visits.

The ideas (submaps, a wide correlative loop search, verification, robust back ends, max-mixtures)
follow Cartographer (Hess et al., 2016), Karto and Olson & Agarwal (2012); the code is ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fusionkit.plugins.hector_lidar.matcher import transform_points
from fusionkit.plugins.hector_lidar.posegraph import (
    edge_residuals,
    graph_cost,
    optimize_pose_graph,
    sqrt_information,
)
from fusionkit.plugins.hector_lidar.slam import compose, relative
from fusionkit.plugins.hector_lidar.submap import (
    LikelihoodField,
    correlative_match,
    refine_with_hessian,
    translation_conditioning,
)

__all__ = ["GraphSlam", "GraphSlamConfig", "free_space_violations", "range_change"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GraphSlamConfig:
    # front end
    submap_scans: int = 10
    window_m: float = 1.2
    window_rad: float = 1.4
    motion_penalty: float = 0.1
    motion_window: int = 20
    candidates: int = 6
    coarse_res_m: float = 0.1
    coarse_sigma_m: float = 0.2
    coarse_step_rad: float = 0.03
    fine_res_m: float = 0.05
    fine_sigma_m: float = 0.1
    max_points: int = 400
    node_distance_m: float = 0.0
    node_angle_rad: float = 0.2
    node_max_change: float = 0.1  # ... and only while at most this fraction of its bearings changed range
    node_change_m: float = 0.15  # a bearing's range changed: by more than this (or 2 %), metres
    odo_sigma_m: float = 0.05
    odo_sigma_rad: float = 0.02
    odo_robust_c: float = 3.0
    odo_information: str = "isotropic"  # "hessian": the match's J^T J shapes the translation information
    odo_min_conditioning: float = 0.01  # "hessian": weakest direction's sigma at most odo_sigma_m / sqrt(this)
    free_space_weight: float = 0.0
    free_space_margin_m: float = 0.3
    ambiguous_margin: float = 0.06
    ambiguous_alternatives: int = 2
    ambiguous_mode: str = "mixture"  # "mixture": rivals as alternative measurements; "inflate": wide sigma
    ambiguous_sigma_m: float = 0.5
    ambiguous_sigma_rad: float = 0.2
    # loops
    loop_closure: bool = True
    loop_every: int = 2
    loop_min_separation: int = 30
    loop_radius_m: float = 4.0
    loop_radius_growth: float = 0.05
    loop_window_m: float = 2.0
    loop_window_rad: float = 0.5
    loop_submap_half: int = 5
    loop_max_candidates: int = 3
    loop_min_score: float = 0.55
    loop_min_margin: float = 0.05
    loop_min_conditioning: float = 0.1
    loop_sigma_m: float = 0.05
    loop_sigma_rad: float = 0.02
    loop_robust_c: float = 3.0
    loop_reject_sigma: float = 4.0
    loop_gate_m: float = 0.5
    loop_gate_rad: float = 0.1
    loop_confirm_scans: int = 20
    loop_confirm_m: float = 0.3
    loop_confirm_rad: float = 0.05
    optimize_iterations: int = 15
    final_pass: bool = True


def _mean_step(steps: list[FloatArray]) -> FloatArray:
    if not steps:
        return np.zeros(3)
    s = np.mean(steps, axis=0)
    return np.array([s[0], s[1], 0.0])


def free_space_violations(world: FloatArray, pts: FloatArray, xi: FloatArray, margin: float) -> float:
    """Fraction of the world points (N, 2) that the scan ``pts`` (body frame) at pose ``xi`` sees through.

    A world point lies in a beam's free space when its bearing is within 1.5 deg of a beam and it is
    more than ``margin`` closer than that beam's end point: the scan says there is nothing there.
    """
    if len(world) == 0 or len(pts) < 2:
        return 0.0
    ang = np.arctan2(pts[:, 1], pts[:, 0])
    order = np.argsort(ang)
    ang, rng = ang[order], np.hypot(pts[order, 0], pts[order, 1])
    loc = transform_points(relative(xi, np.zeros(3)), world)
    a = np.arctan2(loc[:, 1], loc[:, 0])
    r = np.hypot(loc[:, 0], loc[:, 1])
    j = np.clip(np.searchsorted(ang, a), 1, len(ang) - 1)
    gap = np.minimum(np.abs(ang[j] - a), np.abs(ang[j - 1] - a))
    seen = gap < np.radians(1.5)
    through = seen & (r < np.minimum(rng[j], rng[j - 1]) - margin) & (r > 0.2)
    return float(through.sum()) / max(int(seen.sum()), 1)


def _ranges_by_bearing(pts: FloatArray, bins: int = 360) -> FloatArray:
    """The nearest return per 1-degree bearing bin (inf where none), metres."""
    a = np.arctan2(pts[:, 1], pts[:, 0])
    k = ((a + np.pi) / (2.0 * np.pi) * bins).astype(np.intp) % bins
    out = np.full(bins, np.inf)
    np.minimum.at(out, k, np.hypot(pts[:, 0], pts[:, 1]))
    return out


def range_change(node_pts: FloatArray, pts: FloatArray, rel: FloatArray, tol_m: float) -> float:
    """Fraction of bearings (seen by both) where scan ``pts``, moved by ``rel`` into the frame of the scan
    ``node_pts``, sees a range different from it by more than ``tol_m`` (or 2 %).

    Small when the scanner truly stayed put (or ``rel`` is right); large when it moved and ``rel`` says
    it did not, as after a scan matcher slipped along a corridor: the side walls look the same, doors
    and the corridor's end do not.
    """
    a = _ranges_by_bearing(node_pts)
    b = _ranges_by_bearing(transform_points(rel, pts))
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return 1.0
    return float(np.mean(np.abs(a[ok] - b[ok]) > np.maximum(tol_m, 0.02 * a[ok])))


def _pose_matrix(xi: FloatArray) -> FloatArray:
    c, s = np.cos(xi[2]), np.sin(xi[2])
    return np.array([[c, -s, xi[0]], [s, c, xi[1]], [0.0, 0.0, 1.0]])


def _rivals(found: list[tuple[float, float, FloatArray, FloatArray]], margin: float, keep: int) -> list[FloatArray]:
    """Poses distinct from the best match (and from each other) whose value is within ``margin`` of it."""
    out: list[FloatArray] = []
    taken = [found[0][2]]
    for value, _, xi, _ in found[1:]:
        if value < found[0][0] - margin or len(out) >= keep:
            break
        if all(np.hypot(*(xi[:2] - t[:2])) > 0.3 or abs(float(relative(xi, t)[2])) > 0.07 for t in taken):
            out.append(xi)
            taken.append(xi)
    return out


def _has_rival(found: list[tuple[float, float, FloatArray, FloatArray]], best: int, margin: float) -> bool:
    """Whether a pose distinct from ``found[best]`` (> 0.3 m or 4 deg away) scores within ``margin`` of it."""
    ref = found[best]
    for k, alt in enumerate(found):
        if k == best:
            continue
        far = np.hypot(*(alt[2][:2] - ref[2][:2])) > 0.3 or abs(float(relative(alt[2], ref[2])[2])) > 0.07
        if far and alt[1] > ref[1] - margin:
            return True
    return False


class GraphSlam:
    """Sparse-scan graph SLAM; :meth:`add` one scan's body-frame points (N, 2), get its pose estimate."""

    def __init__(self, config: GraphSlamConfig | None = None, initial_pose: FloatArray | None = None) -> None:
        self.c = config or GraphSlamConfig()
        self.poses: list[FloatArray] = []
        self.pts: list[FloatArray] = []
        # i, j, z, sigma, is_loop, alternative z (K, 3) of an aliased scan-to-scan match
        self.edges: list[tuple[int, int, FloatArray, FloatArray, bool, FloatArray]] = []
        self._initial = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        self._since_loop = 0.0
        self.loops = 0
        self.loop_tries = 0
        self.rejected_aliased = 0
        self.rejected_inconsistent = 0
        self.ambiguous_steps: list[int] = []
        self.swapped_steps = 0
        self._scans: list[tuple[int, FloatArray]] = []  # per scan: its node and the pose in the node's frame
        self.node_scans: list[int] = []  # per node: the index of its scan among all scans added
        self._front_at_node: FloatArray | None = None
        self._pending: list[tuple[int, int, FloatArray, FloatArray]] = []  # k, i, z, pose of i the loop implies
        self.pending_loops = 0
        self._aliased: set[int] = set()  # nodes i whose step from i - 1 was aliased
        self.confirmed_loops = 0
        self.loop_log: list[tuple[int, int, float, float, float]] = []  # k, i, score, jump m, jump rad

    def set_initial(self, pose: FloatArray) -> None:
        """The pose of the first scan (before any :meth:`add`)."""
        self._initial = np.asarray(pose, dtype=np.float64).copy()

    # -- matching ---------------------------------------------------------------------------------------

    def _submap_points(self, keys: list[int], center: FloatArray, reach: float) -> FloatArray:
        world = np.vstack([transform_points(self.poses[k], self.pts[k]) for k in keys])
        near = np.hypot(world[:, 0] - center[0], world[:, 1] - center[1]) <= reach
        return np.asarray(world[near])

    def _match(self, world: FloatArray, pts: FloatArray, center: FloatArray, window_m: float,
               window_rad: float, pred: FloatArray | None,
               penalty: float) -> list[tuple[float, float, FloatArray, FloatArray]]:
        """``[(value, score, xi, H)]`` best value first; value = score - penalty * distance from pred."""
        c = self.c
        coarse = LikelihoodField(world, c.coarse_res_m, c.coarse_sigma_m, window_m + 1.0)
        fine = LikelihoodField(world, c.fine_res_m, c.fine_sigma_m, window_m + 1.0)
        sub = pts[:: max(1, len(pts) // 90)]
        out = []
        for _, seed in correlative_match(coarse, sub, center, window_m, window_rad, c.coarse_res_m,
                                         c.coarse_step_rad, pred, penalty, keep=c.candidates):
            best = correlative_match(fine, pts, seed, c.coarse_res_m, c.coarse_step_rad, c.fine_res_m,
                                     c.coarse_step_rad / 6)[0][1]
            xi, score, H = refine_with_hessian(fine, pts, best)
            value = score - c.free_space_weight * free_space_violations(world, pts, xi, c.free_space_margin_m)
            if pred is not None and penalty > 0:
                d = relative(pred, xi)
                value -= penalty * (float(np.hypot(d[0], d[1])) + abs(float(d[2])))
            out.append((value, score, xi, H))
        out.sort(key=lambda t: -t[0])
        return out

    # -- the graph --------------------------------------------------------------------------------------

    def add(self, pts: FloatArray, front_pose: FloatArray | None = None) -> FloatArray:
        """Add a scan; returns its current estimate.

        :param front_pose: the pose another front end (Hector) gave the scan.  With ``node_distance_m``
            > 0, a scan that moved less than that (and turned less than ``node_angle_rad``) from the last
            graph node by this front end's motion, and whose ranges agree with the node's scan bearing
            by bearing (:func:`range_change` at most ``node_max_change``: the front end's "I did not
            move" is not trusted alone, it is what a corridor slip looks like), is not a node: it
            follows the node by that motion (a motion filter, for dense logs).
        """
        c = self.c
        pts = np.asarray(pts, dtype=np.float64)
        if len(pts) > c.max_points:
            pts = pts[:: int(np.ceil(len(pts) / c.max_points))]
        i = len(self.poses)
        if front_pose is not None and i > 0 and self._front_at_node is not None and c.node_distance_m > 0:
            rel = relative(self._front_at_node, np.asarray(front_pose, dtype=np.float64))
            if (np.hypot(rel[0], rel[1]) < c.node_distance_m and abs(rel[2]) < c.node_angle_rad
                    and range_change(self.pts[-1], pts, rel, c.node_change_m) <= c.node_max_change):
                self._scans.append((i - 1, rel))
                return compose(self.poses[-1], rel)
        self._front_at_node = None if front_pose is None else np.asarray(front_pose, dtype=np.float64).copy()
        self.node_scans.append(len(self._scans))
        self._scans.append((i, np.zeros(3)))
        if i == 0:
            self.poses.append(self._initial.copy())
            self.pts.append(pts)
            return self._initial.copy()
        steps = [relative(self.poses[k - 1], self.poses[k]) for k in range(max(1, i - c.motion_window), i)]
        pred = compose(self.poses[-1], _mean_step(steps))
        keys = list(range(max(0, i - c.submap_scans), i))
        reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1]))) + c.window_m + 1.0
        world = self._submap_points(keys, pred, reach)
        xi = pred
        alts: list[FloatArray] = []
        H_match: FloatArray | None = None
        if len(world) >= 10:
            found = self._match(world, pts, pred, c.window_m, c.window_rad, pred, c.motion_penalty)
            if found:
                xi = found[0][2]
                H_match = found[0][3]
                alts = _rivals(found, c.ambiguous_margin, c.ambiguous_alternatives)
                if alts:
                    self.ambiguous_steps.append(i)
                    self._aliased.add(i)
        z = relative(self.poses[-1], xi)
        sigma = np.array([c.odo_sigma_m, c.odo_sigma_m, c.odo_sigma_rad])
        if alts and c.ambiguous_mode == "inflate":
            sigma = np.array([c.ambiguous_sigma_m, c.ambiguous_sigma_m, c.ambiguous_sigma_rad])
            alts = []
        elif c.odo_information == "hessian" and H_match is not None:
            sigma = self._shaped_information(H_match, self.poses[-1][2])
        alt_z = np.array([relative(self.poses[-1], a) for a in alts]).reshape(-1, 3)
        self.edges.append((i - 1, i, z, sigma, False, alt_z))
        self.poses.append(np.asarray(xi, dtype=np.float64).copy())
        self.pts.append(pts)
        self._since_loop += float(np.hypot(z[0], z[1]))
        if c.loop_closure and i % c.loop_every == 0 and i > c.loop_min_separation and self._try_loops(i):
            self.optimize()
        return self.poses[-1].copy()

    def _shaped_information(self, H: FloatArray, theta_i: float) -> FloatArray:
        """Square-root information (3, 3) of a step: ``odo_sigma_m`` along the match's best-constrained
        direction, more along a weaker one by ``1 / sqrt(conditioning)`` (a corridor: weak along it)."""
        c = self.c
        ct, st = np.cos(theta_i), np.sin(theta_i)
        R = np.array([[ct, -st], [st, ct]])
        Ht = R.T @ (0.5 * (H[:2, :2] + H[:2, :2].T)) @ R  # in the frame of pose i, as the residual is
        lam, V = np.linalg.eigh(Ht)
        kappa = np.clip(lam / max(float(lam[-1]), 1e-12), c.odo_min_conditioning, 1.0)
        W = np.zeros((3, 3))
        W[:2, :2] = np.diag(np.sqrt(kappa) / c.odo_sigma_m) @ V.T
        W[2, 2] = 1.0 / c.odo_sigma_rad
        return W

    def _try_loops(self, i: int) -> bool:
        c = self.c
        n_old = i - c.loop_min_separation
        radius = c.loop_radius_m + c.loop_radius_growth * self._since_loop
        window = c.loop_window_m + c.loop_radius_growth * self._since_loop
        added = False
        for k in self._loop_heads(i, np.arange(n_old), radius):
            added |= self._close(i, k, self._segment(k, max(0, k - c.loop_submap_half),
                                                     min(n_old, k + c.loop_submap_half + 1)), window)
        if added:
            self._since_loop = 0.0
        return added

    def _loop_heads(self, i: int, pool: NDArray[np.intp], radius: float) -> list[int]:
        """The nearest scan of each run of consecutive ``pool`` scans within ``radius`` of scan ``i``."""
        if len(pool) == 0:
            return []
        old = np.array(self.poses)[pool]
        d = np.hypot(old[:, 0] - self.poses[i][0], old[:, 1] - self.poses[i][1])
        near = np.flatnonzero(d <= radius)
        if len(near) == 0:
            return []
        runs = np.split(near, np.flatnonzero(np.diff(pool[near]) > 1) + 1)
        heads = sorted((int(r[np.argmin(d[r])]) for r in runs), key=lambda h: d[h])
        return [int(pool[h]) for h in heads[: self.c.loop_max_candidates]]

    def _segment(self, k: int, lo: int, hi: int) -> list[int]:
        """Scans ``lo <= q < hi`` around ``k`` not separated from it by an aliased step (a loop's submap
        must not straddle a scan-to-scan match that may be wrong)."""
        amb = self._aliased
        a = k
        while a - 1 >= lo and a not in amb:
            a -= 1
        b = k
        while b + 1 < hi and b + 1 not in amb:
            b += 1
        return list(range(a, b + 1))

    def _close(self, i: int, k: int, keys: list[int], window: float) -> bool:
        """Match scan ``i`` against the submap ``keys`` around scan ``k``; add a verified loop edge."""
        c = self.c
        pts = self.pts[i]
        reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1]))) + 1.0
        world = self._submap_points(keys, self.poses[i], reach + window)
        if len(world) < 10:
            return False
        self.loop_tries += 1
        found = self._match(world, pts, self.poses[i], window, c.loop_window_rad, None, 0.0)
        if not found or found[0][1] < c.loop_min_score:
            return False
        best = found[0]
        if translation_conditioning(best[3]) < c.loop_min_conditioning or _has_rival(found, 0, c.loop_min_margin):
            self.rejected_aliased += 1
            return False
        z = relative(self.poses[k], best[2])
        jump = relative(self.poses[i], best[2])
        self.loop_log.append((k, i, best[1], float(np.hypot(jump[0], jump[1])), abs(float(jump[2]))))
        if np.hypot(jump[0], jump[1]) <= c.loop_gate_m and abs(jump[2]) <= c.loop_gate_rad:
            self._add_loop(k, i, z)
            return True
        # a large correction: only together with another loop (from another scan) implying the same one
        T_fix = _pose_matrix(best[2]) @ np.linalg.inv(_pose_matrix(self.poses[i]))
        self._pending = [p for p in self._pending if abs(p[1] - i) <= c.loop_confirm_scans]
        for q, (kq, iq, zq, implied_q) in enumerate(self._pending):
            if iq == i:
                continue
            moved = T_fix @ _pose_matrix(self.poses[iq])
            d = relative(implied_q, np.array([moved[0, 2], moved[1, 2], np.arctan2(moved[1, 0], moved[0, 0])]))
            if np.hypot(d[0], d[1]) <= c.loop_confirm_m and abs(d[2]) <= c.loop_confirm_rad:
                del self._pending[q]
                self._add_loop(kq, iq, zq)
                self._add_loop(k, i, z)
                self.confirmed_loops += 2
                return True
        self._pending.append((k, i, z, best[2].copy()))
        self.pending_loops += 1
        return False

    def _add_loop(self, k: int, i: int, z: FloatArray) -> None:
        c = self.c
        self.edges.append((k, i, z, np.array([c.loop_sigma_m, c.loop_sigma_m, c.loop_sigma_rad]), True,
                           np.zeros((0, 3))))
        self.loops += 1

    def finish(self) -> FloatArray:
        """End of the run: optimise, try every scan against the other visits of its place, optimise again.

        Online, a scan is only matched against *older* scans; here every ``loop_every``-th scan is also
        matched against later visits (so a wrong step early in the run, before any loop could see it,
        is corrected by the places it was seen from later).
        """
        c = self.c
        if not c.loop_closure or len(self.poses) < 2:
            return self.trajectory()
        self.optimize()
        if c.final_pass:
            n = len(self.poses)
            linked = {(min(e[0], e[1]), max(e[0], e[1])) for e in self.edges if e[4]}
            for i in range(0, n, c.loop_every):
                # later visits only: older ones were tried online
                pool = np.arange(i + c.loop_min_separation, n, dtype=np.intp)
                for k in self._loop_heads(i, pool, c.loop_radius_m):
                    if any((min(i, q), max(i, q)) in linked
                           for q in range(k - c.loop_submap_half, k + c.loop_submap_half + 1)):
                        continue
                    keys = self._segment(k, max(i + c.loop_min_separation, k - c.loop_submap_half),
                                         min(n, k + c.loop_submap_half + 1))
                    if self._close(i, k, keys, c.loop_window_m):
                        linked.add((min(i, k), max(i, k)))
        self.optimize(2 * c.optimize_iterations)
        if self.resolve_aliased_steps():
            self.optimize(2 * c.optimize_iterations)
        return self.trajectory()

    def _arrays(self) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
        c = self.c
        I = np.array([e[0] for e in self.edges], dtype=np.intp)
        J = np.array([e[1] for e in self.edges], dtype=np.intp)
        Z = np.array([e[2] for e in self.edges])
        if all(np.shape(e[3]) == (3,) for e in self.edges):  # stds only
            S = np.array([e[3] for e in self.edges])
        else:
            S = np.array([sqrt_information(np.asarray(e[3])[None])[0] for e in self.edges])
        C = np.where(np.array([e[4] for e in self.edges]), c.loop_robust_c, c.odo_robust_c)
        return I, J, Z, S, C

    def resolve_aliased_steps(self) -> int:
        """Swap an aliased step's measurement for its rival where that lowers the whole graph's robust cost.

        A wrong step is spread over the loop around it by least squares, so its rival never fits better
        locally; comparing the re-optimised cost of each choice decides between them (greedy, one
        step at a time).  Returns how many steps were swapped.
        """
        swapped = 0
        for k in [k for k, e in enumerate(self.edges) if len(e[5])]:
            I, J, Z, S, C = self._arrays()
            P = np.array(self.poses)
            best_cost = graph_cost(P, I, J, Z, S, C)
            best: tuple[int, FloatArray] | None = None
            for a, z_alt in enumerate(self.edges[k][5]):
                Z2 = Z.copy()
                Z2[k] = z_alt
                P2, _, _ = optimize_pose_graph(P, I, J, Z2, S, C, 8)
                cost = graph_cost(P2, I, J, Z2, S, C)
                if cost < best_cost:
                    best_cost, best = cost, (a, P2)
            if best is not None:
                a, P2 = best
                i, j, z, sig, lp, alts = self.edges[k]
                new_alts = alts.copy()
                new_alts[a] = z
                self.edges[k] = (i, j, alts[a].copy(), sig, lp, new_alts)
                self.poses = [p for p in P2]
                swapped += 1
        self.swapped_steps = swapped
        return swapped

    def optimize(self, iterations: int | None = None) -> None:
        """Optimise the graph; drop loop edges the result disagrees with, and optimise again."""
        c = self.c
        it = c.optimize_iterations if iterations is None else iterations
        for _ in range(3):
            I, J, Z, S, C = self._arrays()
            loop = np.array([e[4] for e in self.edges])
            alt_edge = np.array([k for k, e in enumerate(self.edges) for _ in range(len(e[5]))], dtype=np.intp)
            alt_Z = np.array([z for e in self.edges for z in e[5]]).reshape(-1, 3)
            P, _, Zu = optimize_pose_graph(np.array(self.poses), I, J, Z, S, C, it, alt_edge=alt_edge, alt_Z=alt_Z)
            self.poses = [p for p in P]
            r = np.linalg.norm(edge_residuals(P, I, J, Zu, S), axis=1)
            bad = loop & (r > c.loop_reject_sigma)
            if not bad.any():
                return
            self.rejected_inconsistent += int(bad.sum())
            self.loops -= int(bad.sum())
            self.edges = [e for e, b in zip(self.edges, bad, strict=True) if not b]

    def trajectory(self) -> FloatArray:
        """The current pose of every scan added (N, 3): nodes and the scans that follow them."""
        return np.array([compose(self.poses[k], rel) for k, rel in self._scans]).reshape(-1, 3)
