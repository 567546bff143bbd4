"""One tile's work: its frozen input and :func:`solve_tile` (geometry + MILP), run on a worker.

A tile problem is the global problem restricted to the tile's own target walls:

* **targets**: the walls the tile owns (:mod:`planner.district.tiles`), nothing else;
* **occluders and overlap walls**: every wall and occluder edge within ``max_range_m`` of the
  tile region (a viewer in the region sees nothing farther away), with the exact global
  geometry, so intervals are the ones the global site would give;
* **candidates**: the *global* grid candidates (multiples of ``grid_step_m``) inside the
  region, with their *global* reachability flags (reachable = in the walking component of the
  whole site), so a candidate reachable globally stays reachable in its tile.

:func:`solve_tile` is a pure function of :class:`TileInput`; its result carries the chosen
standpoints, the solver's status/objective/bound, the bound of the plain set cover and the
LP dual of that cover with its touchers' global ids (both feed the global bound, see
:mod:`planner.district.bound`), and the tile's wall accounting in global wall indices.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from planner.coverage.grid import Candidates
from planner.coverage.overlap import dominated_viewers
from planner.coverage.pieces import (
    Coverage,
    build_coverage,
    cover_problem,
    merge_runs,
    subtract_intervals,
)
from planner.coverage.visibility import Visibility, compute_visibility
from planner.district.bound import TileDuals, tile_duals
from planner.district.edges import edge_overlap
from planner.district.tiles import Tile, grow
from planner.network.bounds import presolved_cover_dual
from planner.network.connectivity import target_matrix
from planner.network.problem import CoverProblem
from planner.params import PlanParameters
from planner.site.model import Site
from planner.site.walls import Segments, Walls

#: Share of a tile's time limit given to the plain set cover when connectivity is required.
COVER_TIME_SHARE = 1 / 3
#: Share of a tile's time limit given to the cover LP of the district bound (HiGHS; seconds
#: in practice, see README).
DUAL_TIME_SHARE = 1 / 3

Intervals = tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True, slots=True, eq=False)
class TileInput:
    """Everything a worker needs to plan one tile (picklable, no reference to the whole site).

    Attributes
    ----------
    tile_id : int
    site : Site
        The tile's sub-site: walls (``target`` = owned by this tile) and occluders within
        ``max_range_m`` of the region, buildings clipped likewise; boundary = the region.
    wall_ids : ndarray, shape (site.walls,), int64
        Global index of each sub-site wall.
    cand_xy : ndarray, shape (n, 2)
        Global grid candidates inside the region (site CRS, metres).
    cand_ij : ndarray, shape (n, 2), int64
        Their grid indices (``xy = ij * grid_step_m``).
    cand_reachable : ndarray, shape (n,), bool
        Global reachability of each candidate.
    params : PlanParameters
    time_limit_s : float
        Solver time limit per tile, seconds.
    seed : int
    connectivity_model : str or None
    """

    tile_id: int
    site: Site
    wall_ids: NDArray[np.int64]
    cand_xy: NDArray[np.float64]
    cand_ij: NDArray[np.int64]
    cand_reachable: NDArray[np.bool_]
    params: PlanParameters
    time_limit_s: float = 60.0
    seed: int = 0
    connectivity_model: str | None = None


@dataclass(frozen=True, slots=True, eq=False)
class TileResult:
    """What one tile produced.

    Attributes
    ----------
    tile_id : int
    status : str
        ``optimal`` / ``feasible`` (time limit) / ``infeasible`` (the tile's walls cannot form
        one registrable network; ``chosen_xy`` is then the plain cover, linked at the seams).
    chosen_xy : ndarray, shape (k, 2)
        Standpoints chosen for the tile (site CRS, metres).
    objective : int
        ``k``.
    bound : float
        Solver's lower bound on the tile problem (as solved, with connectivity if asked).
    cover_bound : float
        Lower bound of the plain set cover of the tile's targets (no connectivity), the number
        summed by the global bound.
    seconds : float
        Wall-clock seconds of the whole tile (geometry + MILP).
    n_candidates, n_targets : int
        Grid candidates in the region, target pieces of the tile problem.
    observable, unobservable, unreachable : tuple of (wall, t0, t1) arrays
        The tile's owned target wall parts (global wall index, metres along the wall): scanned
        by some reachable candidate / by no candidate / only by unreachable ones.
    message : str
    worker : str
        ``host:pid`` of the process that ran it.
    peak_rss_mb : float
        Peak resident memory of that worker process while it ran this tile, MiB (Linux: the
        process's ``VmHWM`` reset at the tile's start; elsewhere the process's lifetime peak).
    n_rows : int
        Candidates left in the set cover (reachable, undominated).
    duals : TileDuals or None
        The plain cover's LP dual and its touchers' global ids
        (:func:`planner.district.bound.tile_duals`); ``None`` only in results of older code.
    """

    tile_id: int
    status: str
    chosen_xy: NDArray[np.float64]
    objective: int
    bound: float
    cover_bound: float
    seconds: float
    n_candidates: int
    n_targets: int
    observable: Intervals
    unobservable: Intervals
    unreachable: Intervals
    message: str = ""
    worker: str = ""
    peak_rss_mb: float = 0.0
    n_rows: int = 0
    duals: TileDuals | None = None


def _walls_subset(walls: Walls, idx: NDArray[np.int64], target: NDArray[np.bool_]) -> Walls:
    return Walls(
        walls.start[idx], walls.end[idx], walls.normal[idx], target, walls.height_m[idx],
        walls.ring[idx],
    )  # fmt: skip


def tile_input(
    site: Site,
    candidates: Candidates,
    tile: Tile,
    params: PlanParameters,
    *,
    time_limit_s: float = 60.0,
    seed: int = 0,
    connectivity_model: str | None = None,
) -> TileInput:
    """Cut the tile's sub-problem out of the global site and the global candidate grid."""
    reach = grow(tile.region, params.max_range_m)
    shapely.prepare(reach)
    w_hit = np.flatnonzero(shapely.intersects(reach, site.walls.lines()))
    o_hit = np.flatnonzero(shapely.intersects(reach, site.occluders.lines()))
    owned = np.isin(w_hit, tile.walls)
    walls = _walls_subset(site.walls, w_hit, owned)
    occ = Segments(site.occluders.start[o_hit], site.occluders.end[o_hit])
    b_keep = shapely.intersects(reach, site.buildings)
    o_keep = shapely.intersects(reach, site.obstacles) if len(site.obstacles) else np.zeros(0, bool)
    sub = dataclasses.replace(
        site,
        buildings=site.buildings[b_keep],
        building_heights_m=site.building_heights_m[b_keep],
        obstacles=site.obstacles[o_keep],
        obstacle_heights_m=site.obstacle_heights_m[o_keep],
        restricted=np.zeros(0, dtype=object),
        boundary=tile.region,
        walls=walls,
        occluders=occ,
        blocked_geometry=shapely.clip_by_rect(site.blocked_geometry, *reach.bounds),
        name=f"{site.name}-tile{tile.id}",
    )
    shapely.prepare(tile.region)
    inside = shapely.contains_xy(tile.region, candidates.xy[:, 0], candidates.xy[:, 1])
    return TileInput(
        tile_id=tile.id,
        site=sub,
        wall_ids=w_hit.astype(np.int64),
        cand_xy=candidates.xy[inside],
        cand_ij=candidates.ij[inside],
        cand_reachable=candidates.reachable[inside],
        params=params,
        time_limit_s=float(time_limit_s),
        seed=int(seed),
        connectivity_model=connectivity_model,
    )


def _global(ids: NDArray[np.int64], iv: Intervals) -> Intervals:
    return ids[iv[0]], iv[1], iv[2]


def reset_peak_rss() -> None:
    """Reset this process's peak RSS (Linux ``VmHWM``); a no-op where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def peak_rss_mb() -> float:
    """Peak RSS of this process since the last :func:`reset_peak_rss`, MiB (Linux ``VmHWM``);
    elsewhere the lifetime peak (``ru_maxrss``)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def wall_accounting(
    vis: Visibility, walls: Walls, reachable: NDArray[np.bool_]
) -> tuple[Intervals, Intervals, Intervals]:
    """Target wall parts scanned by a reachable viewer / by no viewer / only by unreachable ones.

    From the exact visibility intervals of every viewer (sub-site wall indices, metres along
    each wall): the same three sets the pieces of :func:`build_coverage` give, without building
    the coverage of every candidate.
    """
    tgt = walls.target[vis.wall]
    reach = tgt & reachable[vis.viewer]
    observable = merge_runs(vis.wall[reach], vis.t0[reach], vis.t1[reach])
    scanned = merge_runs(vis.wall[tgt], vis.t0[tgt], vis.t1[tgt])
    t_idx = np.flatnonzero(walls.target).astype(np.int64)
    whole = (t_idx, np.zeros(len(t_idx)), walls.length[t_idx])
    unobservable = subtract_intervals(whole, scanned)
    unreachable = subtract_intervals(scanned, observable)
    return observable, unobservable, unreachable


def no_overlap_coverage(cov: Coverage) -> Coverage:
    """``cov`` with a visibility of no intervals (same viewers), for a plain-cover problem.

    :func:`cover_problem` builds the pairwise overlap of all kept viewers (every positive
    pair); the plain set cover never reads it (only the connected network,
    ``problem.edges()``, does), so the tile builds its problem from this and, with
    connectivity, sets :func:`planner.district.edges.edge_overlap` (the edges only)
    afterwards. Use only with ``reduce=False`` (dominance reads the visibility too).
    """
    n = cov.visibility.n_viewers
    e_i, e_f = np.zeros(0, np.int64), np.zeros(0)
    empty = Visibility(e_i, e_i, e_f, e_f, np.zeros(n + 1, np.int64))
    return dataclasses.replace(cov, visibility=empty)


Pieces = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True, slots=True, eq=False)
class DualInput:
    """What :func:`planner.district.bound.tile_duals` reads besides the cover (sub-site walls).

    Attributes
    ----------
    pieces : (group, wall, t0, t1)
        Raw pieces of the target pieces on owned walls; ``group`` = column in the targets.
    intervals : (viewer, wall, t0, t1)
        Intervals of every reachable candidate (dominated included) on owned walls; ``viewer``
        indexes the tile's candidates.
    """

    pieces: Pieces
    intervals: Pieces


def tile_problem(inp: TileInput) -> tuple[CoverProblem, tuple[Intervals, Intervals, Intervals]]:
    """The tile's network problem and its wall accounting (sub-site wall indices).

    Rows: the reachable, undominated candidates. With connectivity the overlap matrix holds
    only the overlap edges under the plan's registrability rule
    (:func:`planner.district.edges.edge_overlap`); without it, none (the plain cover reads no
    overlap).
    """
    problem, accounting, _ = _tile_problem(inp)
    return problem, accounting


def _tile_problem(
    inp: TileInput,
) -> tuple[CoverProblem, tuple[Intervals, Intervals, Intervals], DualInput]:
    """:func:`tile_problem` and the touch data of the district LP bound."""
    p = inp.params
    site = inp.site
    # memory: exact intervals of every candidate (compact), the accounting from them, then the
    # coverage matrix of the reachable undominated candidates only (the rows the set cover keeps,
    # see cover_problem): the dominated ones never enter a sparse matrix
    vis_all = compute_visibility(site, inp.cand_xy, p)
    accounting = wall_accounting(vis_all, site.walls, inp.cand_reachable)
    allowed = np.asarray(inp.cand_reachable, bool)
    rows = np.flatnonzero(allowed & ~dominated_viewers(vis_all, len(site.walls), allowed=allowed))
    # every reachable candidate's intervals on owned walls (the bound's touchers, dominated
    # candidates included: planner.district.bound, step 1)
    own = allowed[vis_all.viewer] & site.walls.target[vis_all.wall]
    intervals = (vis_all.viewer[own], vis_all.wall[own], vis_all.t0[own], vis_all.t1[own])
    vis = vis_all.subset(rows)
    del vis_all
    k = len(rows)
    cands = Candidates(
        inp.cand_xy[rows], inp.cand_ij[rows], p.grid_step_m, np.zeros((0, 2), np.int64),
        np.zeros(0), np.zeros(k, np.int64), np.ones(k, bool), Polygon(),
    )  # fmt: skip
    cov = build_coverage(site, p, cands, visibility=vis, seed=inp.seed)
    problem = cover_problem(no_overlap_coverage(cov), p, n_walls=len(site.walls), reduce=False)
    col = np.full(len(cov.group_length_m), -1, np.int64)
    col[problem.targets] = np.arange(len(problem.targets))
    g = np.where(cov.piece_group >= 0, col[cov.piece_group], -1)
    sel = cov.piece_target & (g >= 0)
    pieces = (g[sel], cov.piece_wall[sel], cov.piece_t0[sel], cov.piece_t1[sel])
    del cov
    if p.connectivity:  # only the overlap edges, under the plan's registrability rule
        problem = dataclasses.replace(problem, overlap_m=edge_overlap(vis, site, problem.xy, p))
    return problem, accounting, DualInput(pieces, intervals)


def solve_tile(inp: TileInput) -> TileResult:
    """Plan one tile: exact coverage of its candidates, then the network MILP.

    With connectivity the tile's connected network is solved; if the tile's walls cannot be
    linked on their own, the plain cover is returned (status ``infeasible``) and the stitch
    links it. The plain set-cover bound is always computed (it is what the global bound sums).
    """
    from planner.network.milp import NetworkOptions, solve_network

    t0 = time.perf_counter()
    p = inp.params
    n = len(inp.cand_xy)
    reset_peak_rss()
    problem, accounting, dual_in = _tile_problem(inp)
    observable, unobservable, unreachable = (_global(inp.wall_ids, iv) for iv in accounting)
    common = {"observable": observable, "unobservable": unobservable, "unreachable": unreachable}
    worker = f"{socket.gethostname()}:{os.getpid()}"
    if len(problem.targets) == 0:
        return TileResult(
            inp.tile_id, "optimal", np.zeros((0, 2)), 0, 0.0, 0.0, time.perf_counter() - t0,
            n, 0, **common, message="no observable wall", worker=worker,
            peak_rss_mb=peak_rss_mb(), n_rows=len(problem.xy), duals=TileDuals.empty(),
        )  # fmt: skip
    opts: dict[str, Any] = {"time_limit_s": inp.time_limit_s, "seed": inp.seed}
    if inp.connectivity_model is not None:
        opts["connectivity_model"] = inp.connectivity_model
    # plain cover first (its bound is what the global bound sums); a third of the time with
    # connectivity, where the connected network gets the rest
    share = COVER_TIME_SHARE if p.connectivity else 1.0
    cover_opts = {**opts, "time_limit_s": share * inp.time_limit_s}
    cover = solve_network(
        problem, NetworkOptions(connectivity=False, keep_presolved=True, **cover_opts)
    )
    t_dual = time.perf_counter()
    target_cover = target_matrix(problem)
    dual_limit = max(1.0, DUAL_TIME_SHARE * inp.time_limit_s)
    y: Any = target_cover  # no presolved problem (time out): the full cover's LP
    if cover.presolved is not None:
        y = presolved_cover_dual(target_cover, problem.targets, cover.presolved,
                                 time_limit_s=dual_limit)  # fmt: skip
    cover = dataclasses.replace(cover, presolved=None)
    duals = tile_duals(y, dual_in.pieces, dual_in.intervals, inp.cand_ij,
                       time_limit_s=dual_limit)  # fmt: skip
    duals = dataclasses.replace(duals, seconds=time.perf_counter() - t_dual)
    del target_cover, y
    del dual_in
    net, message = cover, ""
    if p.connectivity:
        left = max(1.0, inp.time_limit_s - (time.perf_counter() - t0))
        # lns_process off: the tiles already run one per CPU (no second process per tile)
        net = solve_network(
            problem,
            NetworkOptions(connectivity=True, lns_process=False, **{**opts, "time_limit_s": left}),
        )
        if net.status == "infeasible":
            # net.message's advice (the largest linking min_overlap_m) needs the overlaps below
            # the threshold, which edge_overlap does not keep: only its first sentence is quoted
            head = net.message.split(". ")[0]
            message = f"tile walls cannot be linked on their own ({head}); plain cover used"
    use = cover if net.status == "infeasible" else net
    return TileResult(
        tile_id=inp.tile_id,
        status=net.status,
        chosen_xy=problem.xy[use.chosen],
        objective=len(use.chosen),
        bound=float(use.bound),
        cover_bound=float(cover.bound),
        seconds=time.perf_counter() - t0,
        n_candidates=n,
        n_targets=len(problem.targets),
        **common,
        message=message,
        worker=worker,
        peak_rss_mb=peak_rss_mb(),
        n_rows=len(problem.xy),
        duals=duals,
    )
