"""Stitch tile plans into one district plan: union, seam repair, prune, independent re-check.

* **Union**: the tile plans' standpoints (grid candidates, so the same position chosen by two
  tiles is one standpoint).
* **Accounting**: each target wall is owned by exactly one tile, so the district's observable /
  unobservable / unreachable wall is the disjoint union of the tiles' (every wall counted once).
* **Seam repair** (with connectivity): the union of connected tile networks need not be
  connected across tile borders. Candidates from the seam band (within ``max_range_m / 2`` of a
  tile border, thinned to at most :data:`MAX_SEAM_POOL`) join the standpoints in a small overlap
  graph, and :func:`planner.network.greedy.repair_connectivity` links the components by
  fewest-hop paths. If the band cannot link them, a thinned pool over the whole site is tried.
* **Prune**: standpoints whose removal keeps every scanned target piece scanned (and the network
  connected) are dropped (:func:`planner.network.greedy.prune`), smallest scanned length first.
* **Re-check**: :func:`evaluate_district` recomputes coverage and the overlap graph of the final
  standpoints from their exact intervals on the *whole* site, as
  :func:`planner.plan.evaluate.evaluate_standpoints` does for an untiled plan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Polygon

from planner.coverage.grid import Candidates
from planner.coverage.overlap import pairwise_overlap
from planner.coverage.pieces import build_coverage, merge_runs, subtract_intervals
from planner.coverage.visibility import compute_visibility
from planner.district.edges import edge_overlap
from planner.district.task import Intervals, TileResult
from planner.district.tiles import Tile
from planner.errors import InfeasibleError
from planner.network.greedy import prune, repair_connectivity
from planner.params import PlanParameters
from planner.plan.evaluate import (
    Evaluation,
    clearance_violations,
    overlap_components,
    sliver_stretches,
)
from planner.plan.links import link_geometry
from planner.site.model import Site

#: Largest number of extra candidates offered to the seam repair.
MAX_SEAM_POOL = 3_000


@dataclass(frozen=True, slots=True, eq=False)
class Accounting:
    """The district's target wall, as the disjoint union of the tiles' (global wall indices).

    Attributes
    ----------
    observable, unobservable, unreachable : tuple of (wall, t0, t1) arrays
        Merged intervals, metres along each wall.
    """

    observable: Intervals
    unobservable: Intervals
    unreachable: Intervals

    @classmethod
    def of(cls, results: Sequence[TileResult]) -> Accounting:
        def cat(name: str) -> Intervals:
            parts = [getattr(r, name) for r in results]
            if not parts:
                return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
            return merge_runs(*(np.concatenate([p[k] for p in parts]) for k in range(3)))

        return cls(cat("observable"), cat("unobservable"), cat("unreachable"))


def _length(iv: Intervals) -> float:
    return float((iv[2] - iv[1]).sum())


def _segments(site: Site, iv: Intervals) -> NDArray[np.float64]:
    w, a, b = iv
    if len(w) == 0:
        return np.zeros((0, 4))
    d = site.walls.direction[w]
    p0 = site.walls.start[w] + d * a[:, None]
    return np.concatenate([p0, site.walls.start[w] + d * b[:, None]], axis=1)


def union_standpoints(results: Sequence[TileResult], grid_step_m: float) -> NDArray[np.float64]:
    """The tile plans' standpoints, each grid position once, sorted by (x, y)."""
    xy = [r.chosen_xy for r in results if len(r.chosen_xy)]
    if not xy:
        return np.zeros((0, 2))
    ij = np.unique(np.round(np.concatenate(xy) / grid_step_m).astype(np.int64), axis=0)
    return ij.astype(float) * grid_step_m


def _adjacency(overlap: sp.csr_matrix, min_overlap_m: float) -> sp.csr_matrix:
    m = overlap.tocoo()
    keep = (m.row != m.col) & (m.data >= min_overlap_m - 1e-9)
    n = overlap.shape[0]
    return sp.csr_matrix((np.ones(int(keep.sum())), (m.row[keep], m.col[keep])), shape=(n, n))


def overlap_graph(site: Site, params: PlanParameters, xy: NDArray[np.float64]) -> sp.csr_matrix:
    """Adjacency of ``xy``: its overlap edges (:mod:`planner.district.edges`: ``overlap >=
    min_overlap_m``, and under ``geometry`` pose and ground), exact intervals on the whole site."""
    if len(xy) == 0:
        return sp.csr_matrix((0, 0))
    ov = edge_overlap(compute_visibility(site, xy, params), site, xy, params)
    return _adjacency(ov, params.min_overlap_m)


def n_components(site: Site, params: PlanParameters, xy: NDArray[np.float64]) -> int:
    """Connected components of the overlap graph of ``xy`` (exact intervals)."""
    if len(xy) <= 1:
        return len(xy)
    return int(connected_components(overlap_graph(site, params, xy), directed=False)[0])


def _pool(
    candidates: Candidates, area: Polygon | None, exclude: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Reachable candidates inside ``area`` (all if None), thinned to <= MAX_SEAM_POOL."""
    ok = candidates.reachable.copy()
    if area is not None:
        shapely.prepare(area)
        ok &= shapely.contains_xy(area, candidates.xy[:, 0], candidates.xy[:, 1])
    ij = candidates.ij[ok]
    stride = max(1, math.ceil(math.sqrt(len(ij) / MAX_SEAM_POOL)))
    ij = ij[(ij[:, 0] % stride == 0) & (ij[:, 1] % stride == 0)]
    xy = ij.astype(float) * candidates.grid_step_m
    if len(exclude):
        taken = {tuple(v) for v in np.round(exclude / candidates.grid_step_m).astype(np.int64)}
        xy = xy[[tuple(v) not in taken for v in ij]] if len(xy) else xy
    return xy


def seam_band(tiles: Sequence[Tile], width_m: float) -> Polygon:
    """Points within ``width_m`` of a border between two tiles (site CRS)."""
    squares = [t.square for t in tiles]
    edges = shapely.union_all([shapely.boundary(s) for s in squares])
    outer = shapely.boundary(shapely.union_all(squares))
    inner = shapely.difference(edges, outer)
    return shapely.buffer(inner, width_m) if not inner.is_empty else Polygon()


def seam_repair(
    site: Site,
    params: PlanParameters,
    candidates: Candidates,
    tiles: Sequence[Tile],
    xy: NDArray[np.float64],
) -> tuple[NDArray[np.float64], int, str]:
    """Link the components of ``xy`` across tile borders; returns (xy, added, message)."""
    if len(xy) <= 1 or n_components(site, params, xy) == 1:
        return xy, 0, ""
    message = ""
    for area in (seam_band(tiles, params.max_range_m / 2), None):
        pool = np.concatenate([xy, _pool(candidates, area, xy)])
        vis = compute_visibility(site, pool, params)
        adj = _adjacency(edge_overlap(vis, site, pool, params), params.min_overlap_m)
        try:
            chosen = repair_connectivity(adj, np.arange(len(xy)), np.zeros(len(pool), bool))
        except InfeasibleError as exc:
            message = f"seam repair could not link every tile network: {exc}"
            if params.registrability != "length":
                message += f" (edges under registrability '{params.registrability}')"
            continue
        return pool[np.sort(chosen)], len(chosen) - len(xy), ""
    return xy, 0, message


def prune_plan(site: Site, params: PlanParameters, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Drop standpoints whose removal keeps every scanned target piece scanned (and links)."""
    k = len(xy)
    if k <= 1:
        return xy
    cands = Candidates(
        xy, np.zeros((k, 2), np.int64), params.grid_step_m, np.zeros((0, 2), np.int64),
        np.zeros(0), np.zeros(k, np.int64), np.ones(k, bool), Polygon(),
    )  # fmt: skip
    cov = build_coverage(site, params, cands)
    tg = np.flatnonzero(cov.group_target_length_m > 0)
    cover = cov.scan[:, tg].tocsr()
    adj = None
    if params.connectivity:
        # a disconnected plan stays as it is (prune never accepts a disconnected rest)
        adj = _adjacency(edge_overlap(cov.visibility, site, xy, params), params.min_overlap_m)
    keep = prune(cover, cov.group_target_length_m[tg], adj, np.arange(k), np.zeros(k, bool))
    return xy[np.sort(keep)]


def evaluate_district(
    site: Site, params: PlanParameters, xy: NDArray[np.float64], acc: Accounting
) -> Evaluation:
    """Coverage and overlap graph of ``xy`` on the whole site, from exact intervals.

    Same fields as :func:`planner.plan.evaluate.evaluate_standpoints`; the observable wall is
    the tiles' accounting ``acc`` (the union of what the reachable candidates of each owning
    tile scan, which is what the global grid's reachable candidates scan).
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    walls = site.walls
    vis = compute_visibility(site, xy, params)
    tgt = walls.target[vis.wall]
    scanned = merge_runs(vis.wall[tgt], vis.t0[tgt], vis.t1[tgt])
    unc = subtract_intervals(acc.observable, scanned)
    k = len(xy)
    overlap = pairwise_overlap(vis).toarray() if k else np.zeros((0, 0))
    allowed = None
    if k and params.registrability != "length":  # (E2)-(E3) of planner.district.edges
        allowed = edge_overlap(vis, site, xy, params).toarray()
    edges, comps = overlap_components(overlap, params.min_overlap_m, allowed)
    observable = _length(acc.observable)
    segs = _segments(site, unc)
    seg_len = np.hypot(*(segs[:, 2:] - segs[:, :2]).T) if len(segs) else np.zeros(0)
    # stretches shorter than min_gap_m are listed as slivers (planner.plan.evaluate's rule)
    sliver, n_slivers = sliver_stretches(segs[:, :2], segs[:, 2:], seg_len, params.min_gap_m)
    return Evaluation(
        xy=xy,
        wall_length_m=float(walls.length[walls.target].sum()),
        unobservable_length_m=_length(acc.unobservable),
        unreachable_length_m=_length(acc.unreachable),
        observable_length_m=observable,
        covered_length_m=observable - _length(unc),
        uncovered=segs[~sliver],
        uncovered_wall=unc[0][~sliver],
        slivers=segs[sliver],
        sliver_count=n_slivers,
        overlap_m=overlap,
        edges=edges,
        components=comps,
        clearance_violations=clearance_violations(site, xy, params),
        unobservable=_segments(site, acc.unobservable),
        unreachable=_segments(site, acc.unreachable),
        links=link_geometry(site, params, vis, xy, edges) if len(edges) else None,
    )
