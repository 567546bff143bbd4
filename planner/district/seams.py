"""Seam windows: re-optimise the stitched plain cover across tile borders (large-neighbourhood).

Tile plans are optimal for their own walls, but a standpoint in a street on a tile border could
serve both sides, which no single tile sees. A second tiling shifted by half a tile puts every
seam in the middle of a *window* ``W``; each window is re-solved with everything else fixed
(then further rounds: the tiles themselves, and the tilings shifted by half a tile in x or y,
:data:`SHIFTS`):

* free candidates: the global grid candidates inside ``W`` (global reachability);
* fixed (pinned) viewers: the current standpoints outside ``W`` within ``2 max_range_m`` of it;
* targets: every observable target piece of the walls within ``max_range_m`` of ``W``.

The current standpoints in ``W`` together with the pins are feasible, so the optimum never uses
more; it is accepted only when it uses fewer. **Validity**: a standpoint in ``W`` only scans walls
within ``max_range_m`` of ``W`` (all of them targets here), and every standpoint that scans a
point of those walls lies within ``2 max_range_m`` of ``W`` (so it is a pin or in ``W``); hence
replacing the standpoints in ``W`` by the window's solution keeps every observable piece covered.
Windows of the same colour (``(ix mod k, iy mod k)`` with ``(k − 1) s >= 2 max_range_m``) are
that far apart, so they do not interact and run in parallel as Dask tasks.

**With connectivity** (``min_overlap_m > 0``) the window is re-solved as a connected network:

* (C1) every target piece is scanned by a chosen window candidate or a pin (as above);
* (C2) the pins are chosen (fixed);
* (C3) the chosen window candidates and the pins form one connected overlap graph, where
* (C4) two pins of the same component of the *outside* network (the current standpoints not in
  ``W``, with their exact overlap graph) are joined by a virtual edge (:func:`link_pins`):
  they are already linked through the fixed part.

**Validity of (C3)–(C4)**: every component ``C`` of the current network minus the window's
standpoints was linked to them (the network was connected), i.e. some standpoint of ``C``
overlaps a window standpoint, so it lies within ``2 max_range_m`` of ``W``: ``C`` holds a pin.
If the window's solution links all pins (C3 with C4), every component is linked and the whole
network stays connected. Windows of one colour are solved at once, each assuming the others'
current standpoints, so the driver accepts their results one by one, each only if the whole
network (exact overlap graph on the whole site) has no more components than before
(:func:`planner.district.plan.improve_seams`).

**Skipping by bound**: a window is accepted only with fewer standpoints than its current
``c``; a lower bound ``L >= c`` on the window standpoints of every cover with its pins
(:func:`window_bound`: packing, then the cover LP's dual; a connected solution is a cover too)
proves that no solution is accepted, so the solve is skipped (status ``bound``) and the plan
is the one the solve would have left. **Driver cost**: windows are cut through spatial indexes
(:class:`SiteIndex`) and, with connectivity, the overlap graph of the current standpoints is
kept and updated per accepted window (:meth:`Network.replaced`: only pairs with a new
standpoint are computed, on the whole site, as :func:`planner.district.stitch.overlap_graph`
would), so components are counted on the same exact graph as before at the cost of the
window's neighbourhood.

The window's edges are :func:`planner.district.edges.edge_overlap` on the window's walls (all
walls within ``max_range_m`` of ``W``, which hold every wall a window candidate shares with
anyone), so under ``registrability: geometry`` they are the untiled rule's edges for every pair
with a window candidate; pin–pin pairs may see only part of their shared wall there, which can
only drop edges (the terms of (7) grow with the shared pieces), and same-component pins are
linked by (C4) anyway.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry

from planner.coverage.grid import Candidates
from planner.coverage.overlap import dominated_viewers
from planner.coverage.pieces import build_coverage, cover_problem
from planner.coverage.visibility import compute_visibility
from planner.district.bound import integer_bound
from planner.district.edges import edge_overlap
from planner.district.stitch import overlap_graph
from planner.district.task import no_overlap_coverage
from planner.district.tiles import Tile, grow, tile_origin
from planner.network.bounds import cover_lp_dual, packing_bound
from planner.network.connectivity import target_matrix
from planner.network.problem import CoverProblem
from planner.params import PlanParameters
from planner.site.model import Site
from planner.site.walls import Segments, Walls

#: Overlap (metres) given to the virtual edges between pins of one outside component.
LINK_M = 1e6

#: Window tilings, in tiles, one round each: over the corners, the tiles, the x and y seams.
SHIFTS = ((0.5, 0.5), (0.0, 0.0), (0.5, 0.0), (0.0, 0.5))


@dataclass(frozen=True, slots=True, eq=False)
class WindowInput:
    """One seam window's problem (picklable).

    Attributes
    ----------
    window_id : int
    site : Site
        Walls within ``max_range_m`` of the window (global target flags); occluders, buildings
        and obstacles within ``2 max_range_m``, the blocked geometry clipped to that reach's
        bounding box (so a window's input, pickled for Dask, holds what the window needs, not
        the district).
    cand_xy, cand_reachable : ndarray, shapes (n, 2), (n,)
        Global grid candidates inside the window and their global reachability.
    pins_xy : ndarray, shape (p, 2)
        Current standpoints outside the window within ``2 max_range_m`` of it (kept fixed).
    pin_component : ndarray, shape (p,), int64
        With connectivity: the component of each pin in the overlap graph of the current
        standpoints *outside* the window (pins of one component are linked through the fixed
        part of the network); empty without connectivity.
    current : int
        Current standpoints inside the window.
    params : PlanParameters
    time_limit_s : float
    use_bound : bool
        Skip the solve when :func:`window_bound` proves the window cannot gain (the result is
        the same: a window is only ever accepted with fewer standpoints than ``current``).
    """

    window_id: int
    site: Site
    cand_xy: NDArray[np.float64]
    cand_reachable: NDArray[np.bool_]
    pins_xy: NDArray[np.float64]
    current: int
    params: PlanParameters
    time_limit_s: float = 60.0
    pin_component: NDArray[np.int64] = dataclasses.field(
        default_factory=lambda: np.zeros(0, np.int64)
    )
    use_bound: bool = True


@dataclass(frozen=True, slots=True, eq=False)
class WindowResult:
    """Outcome of a window: ``chosen_xy`` replaces the window's standpoints when ``improved``.

    ``status`` is the solver's, or ``"bound"`` when the lower bound (:func:`window_bound`)
    proved before the solve that the window cannot gain (then the solver did not run);
    ``bound``: that lower bound on the window's standpoints (−1 when not computed);
    ``prep_seconds``: visibility, coverage and problem; ``bound_seconds``: the bound (both of
    ``seconds``, the whole task).
    """

    window_id: int
    status: str
    chosen_xy: NDArray[np.float64]
    current: int
    improved: bool
    seconds: float
    bound: int = -1
    prep_seconds: float = 0.0
    bound_seconds: float = 0.0


def windows(
    site: Site,
    params: PlanParameters,
    size_m: float,
    tiles: Sequence[Tile],
    shift: tuple[float, float] = (0.5, 0.5),
) -> list[list[Polygon]]:
    """Windows of the tiling shifted by ``shift`` tiles that meet a seam, grouped by colour.

    Each group's windows are at least ``2 max_range_m`` apart (they run at once).
    """
    x0, y0 = tile_origin(site)
    s = float(size_m)
    _, _, maxx, maxy = site.boundary.bounds
    seams = shapely.union_all([shapely.boundary(t.square) for t in tiles])
    seams = shapely.difference(
        seams, shapely.boundary(shapely.union_all([t.square for t in tiles]))
    )
    if seams.is_empty:
        return []
    k = 1 + math.ceil(2 * params.max_range_m / s)
    groups: dict[tuple[int, int], list[Polygon]] = {}
    nx = math.ceil((maxx - x0) / s) + 1
    ny = math.ceil((maxy - y0) / s) + 1
    for iy in range(ny):
        for ix in range(nx):
            ax, ay = x0 + (ix - shift[0]) * s, y0 + (iy - shift[1]) * s
            w = box(ax, ay, ax + s, ay + s)
            if w.intersects(seams) and w.intersects(site.boundary):
                groups.setdefault((ix % k, iy % k), []).append(w)
    return [groups[c] for c in sorted(groups)]


@dataclass(frozen=True, slots=True, eq=False)
class SiteIndex:
    """Spatial indexes of the global site and grid, built once for all windows.

    Attributes
    ----------
    walls, occluders : shapely.STRtree
        Over ``site.walls.lines()`` and ``site.occluders.lines()`` (tree index = segment index).
    buildings, obstacles : shapely.STRtree
        Over ``site.buildings`` and ``site.obstacles`` (tree index = polygon index).
    order : ndarray, shape (n,), int64
        The grid candidates sorted by x.
    x_sorted : ndarray, shape (n,)
        Their x (site CRS, metres), ascending.
    """

    walls: shapely.STRtree
    occluders: shapely.STRtree
    buildings: shapely.STRtree
    obstacles: shapely.STRtree
    order: NDArray[np.int64]
    x_sorted: NDArray[np.float64]

    @classmethod
    def of(cls, site: Site, cands: Candidates) -> SiteIndex:
        order = np.argsort(cands.xy[:, 0], kind="stable").astype(np.int64)
        return cls(
            shapely.STRtree(site.walls.lines()),
            shapely.STRtree(site.occluders.lines()),
            shapely.STRtree(site.buildings),
            shapely.STRtree(site.obstacles),
            order,
            cands.xy[order, 0],
        )

    def candidates_in(self, cands: Candidates, polygon: Polygon) -> NDArray[np.int64]:
        """Indices (ascending) of the candidates in ``polygon`` (``shapely.contains_xy``)."""
        x0, y0, x1, y1 = polygon.bounds
        a = int(np.searchsorted(self.x_sorted, x0, side="left"))
        b = int(np.searchsorted(self.x_sorted, x1, side="right"))
        idx = self.order[a:b]
        y = cands.xy[idx, 1]
        idx = np.sort(idx[(y >= y0) & (y <= y1)])  # the bounding box, then the exact test
        return idx[shapely.contains_xy(polygon, cands.xy[idx, 0], cands.xy[idx, 1])]


def _hits(
    lines: Segments | NDArray[np.object_], geometry: BaseGeometry, tree: shapely.STRtree | None
) -> NDArray[np.int64]:
    """Indices (ascending) of the segments of ``lines`` (or of an array of geometries) that
    intersect ``geometry``."""
    if tree is None:
        geoms = lines.lines() if isinstance(lines, Segments) else lines
        return np.flatnonzero(shapely.intersects(geometry, geoms)).astype(np.int64)
    return np.sort(tree.query(geometry, predicate="intersects")).astype(np.int64)


def window_input(
    site: Site,
    cands: Candidates,
    window: Polygon,
    xy: NDArray[np.float64],
    params: PlanParameters,
    *,
    window_id: int,
    time_limit_s: float,
    adjacency: sp.csr_matrix | None = None,
    index: SiteIndex | None = None,
) -> WindowInput:
    """Cut a window's problem out of the global site, grid and current standpoints.

    ``adjacency`` (with connectivity): the overlap graph of ``xy`` (``overlap >= min_overlap_m``),
    from which the pins' components outside the window are taken. ``index``: spatial indexes
    (:class:`SiteIndex`), so the cut costs what the window holds, not the district; without it
    every wall, occluder and candidate is tested (same result).
    """
    r = params.max_range_m
    near, far = grow(window, r), grow(window, 2 * r)
    w_hit = _hits(site.walls, near, None if index is None else index.walls)
    o_hit = _hits(site.occluders, far, None if index is None else index.occluders)
    w = site.walls
    walls = Walls(
        w.start[w_hit],
        w.end[w_hit],
        w.normal[w_hit],
        w.target[w_hit],
        w.height_m[w_hit],
        w.ring[w_hit],
    )
    occ = Segments(site.occluders.start[o_hit], site.occluders.end[o_hit])
    # buildings and obstacles (the ground's occluders under registrability 'geometry') within
    # 2 max_range_m: a window viewer's or pin's ground within max_range_m of the window is
    # occluded only there; the rest of the district's would be pickled into every window task
    b_hit = _hits(site.buildings, far, None if index is None else index.buildings)
    ob_hit = _hits(site.obstacles, far, None if index is None else index.obstacles)
    sub = dataclasses.replace(
        site,
        buildings=site.buildings[b_hit],
        building_heights_m=site.building_heights_m[b_hit],
        obstacles=site.obstacles[ob_hit],
        obstacle_heights_m=site.obstacle_heights_m[ob_hit],
        walls=walls,
        occluders=occ,
        boundary=window,
        restricted=np.zeros(0, dtype=object),
        blocked_geometry=shapely.clip_by_rect(site.blocked_geometry, *far.bounds),
        name=f"{site.name}-window{window_id}",
    )
    if index is None:
        inside = np.flatnonzero(shapely.contains_xy(window, cands.xy[:, 0], cands.xy[:, 1]))
    else:
        inside = index.candidates_in(cands, window)
    in_w = shapely.contains_xy(window, xy[:, 0], xy[:, 1])
    in_far = shapely.contains_xy(far, xy[:, 0], xy[:, 1])
    pin = in_far & ~in_w
    comp = np.zeros(0, np.int64)
    if adjacency is not None:
        out = np.flatnonzero(~in_w)
        labels = connected_components(adjacency[out][:, out], directed=False)[1]
        label = np.full(len(xy), -1, np.int64)
        label[out] = labels
        comp = label[pin]
    return WindowInput(
        window_id,
        sub,
        cands.xy[inside],
        cands.reachable[inside],
        xy[pin],
        int(in_w.sum()),
        params,
        float(time_limit_s),
        comp,
    )


@dataclass(frozen=True, slots=True, eq=False)
class Network:
    """The current standpoints and their exact overlap graph on the whole site (connectivity).

    Attributes
    ----------
    xy : ndarray, shape (n, 2)
        Standpoints (site CRS, metres).
    adjacency : scipy.sparse.csr_matrix, shape (n, n)
        :func:`planner.district.stitch.overlap_graph` of ``xy``.
    """

    xy: NDArray[np.float64]
    adjacency: sp.csr_matrix

    @classmethod
    def of(cls, site: Site, params: PlanParameters, xy: NDArray[np.float64]) -> Network:
        return cls(xy, overlap_graph(site, params, xy))

    def n_components(self) -> int:
        """Connected components (:func:`planner.district.stitch.n_components`)."""
        if len(self.xy) <= 1:
            return len(self.xy)
        return int(connected_components(self.adjacency, directed=False)[0])

    def replaced(
        self, site: Site, params: PlanParameters, window: Polygon, chosen_xy: NDArray[np.float64]
    ) -> Network:
        """The network with the standpoints in ``window`` replaced by ``chosen_xy`` (in it).

        Same standpoints in the same order as :func:`apply`, and the same graph as
        :func:`planner.district.stitch.overlap_graph` of them: an edge is a property of its
        pair (:mod:`planner.district.edges`), so the kept pairs keep theirs; a new standpoint
        scans only points within ``max_range_m`` of it, so it can only share wall with kept
        standpoints within ``2 max_range_m`` of the window, and only those pairs are computed.
        """
        xy = self.xy
        in_w = shapely.contains_xy(window, xy[:, 0], xy[:, 1])
        keep = np.flatnonzero(~in_w)
        far = grow(window, 2 * params.max_range_m)
        near = keep[shapely.contains_xy(far, xy[keep, 0], xy[keep, 1])]
        m = len(chosen_xy)
        new_xy = np.concatenate([xy[keep], chosen_xy])
        kept = self.adjacency[keep][:, keep]
        if m == 0:
            return Network(new_xy, kept.tocsr())
        if len(keep) == 0:
            return Network(new_xy, overlap_graph(site, params, new_xy).tocsr())
        local = overlap_graph(site, params, np.concatenate([chosen_xy, xy[near]])).tocsr()
        cross = local[:m, m:].tocoo()  # new x near
        pos = np.searchsorted(keep, near)
        c = sp.csr_matrix(
            (cross.data, (pos[cross.col], cross.row)), shape=(len(keep), m)
        )  # kept x new
        blocks: Any = [[kept, c], [c.T, local[:m, :m]]]
        adj: Any = sp.bmat(blocks, format="csr")
        return Network(new_xy, adj)


def link_pins(
    problem: CoverProblem, pinned: NDArray[np.int64], component: NDArray[np.int64]
) -> CoverProblem:
    """``problem`` with a virtual overlap edge between pins of one outside component (C4)."""
    if len(pinned) < 2:
        return problem
    order = np.argsort(component, kind="stable")
    a, b = pinned[order[:-1]], pinned[order[1:]]
    same = component[order[:-1]] == component[order[1:]]  # a path through each component
    a, b = a[same], b[same]
    n = problem.n_candidates
    big = np.full(len(a), LINK_M)
    virtual = sp.csr_matrix((np.r_[big, big], (np.r_[a, b], np.r_[b, a])), shape=(n, n))
    return dataclasses.replace(problem, overlap_m=(problem.overlap_m + virtual).tocsr())


def window_bound(problem: CoverProblem, current: int, time_limit_s: float = 10.0) -> int:
    """A lower bound on the window standpoints of every cover of ``problem`` with its pins.

    The pieces a pin scans are covered; the rest ``R'`` must be covered by window rows ``V``
    (``A[p, t]``: row ``p`` scans piece ``t``). Two bounds, the second only when the first is
    below ``current`` (what an improvement must beat):

    (B1) a packing: pieces of ``R'`` with pairwise disjoint scanners
         (:func:`planner.network.bounds.packing_bound`) each need their own row;
    (B2) (only when (B1) is exactly ``current − 1``: the LP costs seconds on a large window,
         and it rarely closes more than one) the cover LP ``min Σ x_p`` s.t.
         ``Σ_{p scans t} x_p >= 1`` (t ∈ R'), ``x >= 0``, by
         its dual: for any ``y >= 0`` with ``Σ_{t scanned by p} y_t <= 1`` for every ``p``
         (:func:`planner.network.bounds.cover_lp_dual`: HiGHS's duals, clipped at 0 and divided
         by their largest row sum, so this holds whatever the solver's tolerances), every
         integer cover has
         ``Σ x_p >= Σ_p x_p Σ_t A[p, t] y_t = Σ_t y_t Σ_p A[p, t] x_p >= Σ_t y_t``,
         hence at least ``ceil(Σ y_t − 1e-6)`` rows.

    A connected window's solution is such a cover too, so the bound holds with connectivity.
    """
    cover = target_matrix(problem)
    grid = np.ones(problem.n_candidates, bool)
    grid[problem.pinned] = False
    by_pin = np.asarray(cover[~grid].sum(axis=0)).ravel() > 0
    a = cover[grid][:, ~by_pin].tocsc()
    if a.shape[1] == 0:
        return 0
    best = packing_bound(a, np.zeros(a.shape[0], bool))  # (B1)
    if best >= current or best < current - 1:  # (B2) only to close the last standpoint
        return best
    y = cover_lp_dual(a, time_limit_s=time_limit_s)  # (B2); all zeros if HiGHS gave no dual
    return max(best, integer_bound(float(y.sum())))


def solve_window(inp: WindowInput) -> WindowResult:
    """Fewest standpoints in the window that, with the pins, cover every observable piece."""
    from planner.network.milp import NetworkOptions, solve_network

    t0 = time.perf_counter()
    n = len(inp.cand_xy)
    pins = inp.pins_xy
    viewers = np.concatenate([inp.cand_xy, pins]) if len(pins) else inp.cand_xy
    # memory and time: dominated candidates are dropped before the coverage matrix is built
    # (what cover_problem's reduction would drop: pins count as reachable and stay), and the
    # plain cover gets no overlap graph (see planner.district.task.no_overlap_coverage)
    vis_all = compute_visibility(inp.site, viewers, inp.params)
    allowed = np.concatenate([np.asarray(inp.cand_reachable, bool), np.ones(len(pins), bool)])
    keep = allowed & ~dominated_viewers(vis_all, len(inp.site.walls), allowed=allowed)
    keep[n:] = True
    grid_rows = np.flatnonzero(keep[:n])
    vis = vis_all.subset(np.concatenate([grid_rows, np.arange(n, n + len(pins))]))
    del vis_all
    k = len(grid_rows)
    cands = Candidates(
        inp.cand_xy[grid_rows], np.zeros((k, 2), np.int64), inp.params.grid_step_m,
        np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(k, np.int64), np.ones(k, bool),
        Polygon(),
    )  # fmt: skip
    cov = build_coverage(inp.site, inp.params, cands, extra_xy=pins if len(pins) else None,
                         visibility=vis)  # fmt: skip
    pinned = np.arange(k, k + len(pins), dtype=np.int64)
    conn = inp.params.connectivity
    problem = cover_problem(
        no_overlap_coverage(cov), inp.params, n_walls=len(inp.site.walls), pinned=pinned,
        reduce=False,
    )  # fmt: skip
    del cov
    if conn:  # rows = the kept grid candidates, then the pins: vis's order
        problem = dataclasses.replace(
            problem, overlap_m=edge_overlap(vis, inp.site, problem.xy, inp.params)
        )
    del vis
    empty = np.zeros((0, 2))
    prep = time.perf_counter() - t0

    bound_s = 0.0

    def result(status: str, chosen: NDArray[np.float64], improved: bool, bound: int = -1):
        return WindowResult(inp.window_id, status, chosen, inp.current, improved,
                            time.perf_counter() - t0, bound, prep, bound_s)  # fmt: skip

    if len(problem.targets) == 0:
        # without connectivity the window's standpoints are not needed; with it they may be
        # the links between the pins, so the window is left as it is
        return result("optimal", empty, inp.current > 0 and not conn)
    tb = time.perf_counter()
    bound = (
        window_bound(problem, inp.current, min(2.0, inp.time_limit_s / 4)) if inp.use_bound else -1
    )
    bound_s = time.perf_counter() - tb
    if bound >= inp.current:  # no cover with fewer window standpoints exists
        return result("bound", empty, False, bound)
    if conn:
        problem = link_pins(problem, problem.pinned, inp.pin_component)
    # lns_process off: the windows already run one per CPU (no second process per window)
    opts = NetworkOptions(connectivity=conn, time_limit_s=inp.time_limit_s, lns_process=False)
    net = solve_network(problem, opts)
    if net.status == "infeasible":
        return result(net.status, empty, False, bound)
    rows = problem.candidate[net.chosen]
    chosen = inp.cand_xy[grid_rows[rows[rows < k]]]
    return result(net.status, chosen, len(chosen) < inp.current, bound)


def apply(xy: NDArray[np.float64], window: Polygon, res: WindowResult) -> NDArray[np.float64]:
    """Replace the standpoints inside ``window`` by the window's solution (if it improved)."""
    if not res.improved:
        return xy
    in_w = shapely.contains_xy(window, xy[:, 0], xy[:, 1])
    return np.concatenate([xy[~in_w], res.chosen_xy])
