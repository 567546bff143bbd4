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

import numpy as np
import scipy.sparse as sp
import shapely
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from shapely.geometry import Polygon, box

from planner.coverage.grid import Candidates
from planner.coverage.overlap import dominated_viewers
from planner.coverage.pieces import build_coverage, cover_problem
from planner.coverage.visibility import compute_visibility
from planner.district.edges import edge_overlap
from planner.district.task import no_overlap_coverage
from planner.district.tiles import Tile, grow, tile_origin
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
        Walls within ``max_range_m`` of the window (global target flags), occluders within
        ``2 max_range_m``.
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


@dataclass(frozen=True, slots=True, eq=False)
class WindowResult:
    """Outcome of a window: ``chosen_xy`` replaces the window's standpoints when ``improved``."""

    window_id: int
    status: str
    chosen_xy: NDArray[np.float64]
    current: int
    improved: bool
    seconds: float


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
) -> WindowInput:
    """Cut a window's problem out of the global site, grid and current standpoints.

    ``adjacency`` (with connectivity): the overlap graph of ``xy`` (``overlap >= min_overlap_m``),
    from which the pins' components outside the window are taken.
    """
    r = params.max_range_m
    near, far = grow(window, r), grow(window, 2 * r)
    w_hit = np.flatnonzero(shapely.intersects(near, site.walls.lines()))
    o_hit = np.flatnonzero(shapely.intersects(far, site.occluders.lines()))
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
    sub = dataclasses.replace(
        site,
        walls=walls,
        occluders=occ,
        boundary=window,
        restricted=np.zeros(0, dtype=object),
        name=f"{site.name}-window{window_id}",
    )
    inside = shapely.contains_xy(window, cands.xy[:, 0], cands.xy[:, 1])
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
    if len(problem.targets) == 0:
        # without connectivity the window's standpoints are not needed; with it they may be
        # the links between the pins, so the window is left as it is
        improved = inp.current > 0 and not conn
        return WindowResult(
            inp.window_id, "optimal", empty, inp.current, improved, time.perf_counter() - t0
        )
    if conn:
        problem = link_pins(problem, problem.pinned, inp.pin_component)
    opts = NetworkOptions(connectivity=conn, time_limit_s=inp.time_limit_s)
    net = solve_network(problem, opts)
    if net.status == "infeasible":
        return WindowResult(
            inp.window_id, net.status, empty, inp.current, False, time.perf_counter() - t0
        )
    rows = problem.candidate[net.chosen]
    chosen = inp.cand_xy[grid_rows[rows[rows < k]]]
    improved = len(chosen) < inp.current
    return WindowResult(
        inp.window_id, net.status, chosen, inp.current, improved, time.perf_counter() - t0
    )


def apply(xy: NDArray[np.float64], window: Polygon, res: WindowResult) -> NDArray[np.float64]:
    """Replace the standpoints inside ``window`` by the window's solution (if it improved)."""
    if not res.improved:
        return xy
    in_w = shapely.contains_xy(window, xy[:, 0], xy[:, 1])
    return np.concatenate([xy[~in_w], res.chosen_xy])
