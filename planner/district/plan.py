"""District planning: tiles on Dask, stitched into one plan in the public format.

:func:`plan_district` builds the global candidate grid (its walking graph defines
reachability for every tile), splits the site into tiles (:mod:`planner.district.tiles`),
solves the tiles on Dask (:mod:`planner.district.dask_run`, cached), stitches them
(:mod:`planner.district.stitch`), re-checks the result on the whole site and reports the
valid global bound (:mod:`planner.district.bound`). The plan's ``solver.tiles`` lists every
tile (id, outline in WGS84, status, objective, bound, seconds).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.coverage.grid import build_candidates
from planner.district.bound import district_bound
from planner.district.cache import TileCache, default_cache_dir
from planner.district.dask_run import LazyClient, ProgressFn, _quiet, map_tasks, run_tiles
from planner.district.memory import PhaseMemory
from planner.district.seams import (
    SHIFTS,
    Network,
    SiteIndex,
    apply,
    solve_window,
    window_input,
    windows,
)
from planner.district.stitch import (
    Accounting,
    evaluate_district,
    n_components,
    overlap_graph,
    prune_plan,
    seam_repair,
    union_standpoints,
)
from planner.district.task import TileResult, tile_input
from planner.district.tiles import Tile, auto_tile_size, make_tiles
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.plan.planfile import plan_dict
from planner.site.model import Site


@dataclass(frozen=True, slots=True, kw_only=True)
class DistrictOptions:
    """Options of :func:`plan_district` (keyword-only).

    Attributes
    ----------
    tiles : "auto" or float
        Tile side in metres, or ``"auto"`` (:func:`planner.district.tiles.auto_tile_size`).
    scheduler : str, optional
        Address of an existing Dask scheduler; default: a LocalCluster here.
    n_workers : int
        Workers of the LocalCluster (one thread each).
    cache_dir : path or None
        Tile cache directory; default ``~/.cache/scanplan/tiles`` (``$SCANPLAN_CACHE``).
    use_cache : bool
        Read and write the tile cache.
    time_limit_s : float
        Solver time limit per tile, seconds.
    seed : int
    connectivity_model : str, optional
    route : bool
        Plan the walking route through the stitched standpoints.
    route_time_limit_s : float
    start_xy : ndarray, shape (2,), optional
        Where the robot is unloaded (picks the walkable component).
    seam_windows : bool
        Re-optimise windows over the seams (:mod:`planner.district.seams`; with connectivity
        after the seam repair, as connected networks anchored on the fixed standpoints).
    """

    tiles: str | float = "auto"
    scheduler: str | None = None
    n_workers: int = 2
    cache_dir: str | Path | None = None
    use_cache: bool = True
    time_limit_s: float = 60.0
    seed: int = 0
    connectivity_model: str | None = None
    route: bool = True
    route_time_limit_s: float = 30.0
    seam_windows: bool = True
    start_xy: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        t = self.tiles
        if isinstance(t, str) and t != "auto":
            try:
                t = float(t)
            except ValueError:
                raise ParameterError(
                    f"--tiles must be 'auto' or a size in metres, got {t!r}."
                ) from None
            object.__setattr__(self, "tiles", t)
        if not isinstance(self.tiles, str) and not (math.isfinite(self.tiles) and self.tiles > 0):
            raise ParameterError(f"--tiles must be a positive size in metres, got {self.tiles!r}.")
        if not self.time_limit_s > 0:
            raise ParameterError(f"time_limit_s must be > 0 s, got {self.time_limit_s}.")


def _tile_json(site: Site, tile: Tile, res: TileResult, in_bound: bool) -> dict[str, Any]:
    outline = site.to_lonlat(np.asarray(tile.square.exterior.coords))
    return {
        "id": tile.id,
        "outline": [[round(float(lon), 8), round(float(lat), 8)] for lon, lat in outline],
        "status": res.status,
        "objective": res.objective,
        "bound": round(res.bound, 4) if math.isfinite(res.bound) else None,
        "cover_bound": round(res.cover_bound, 4) if math.isfinite(res.cover_bound) else None,
        "in_global_bound": in_bound,
        "lp_value": round(res.duals.lp_value, 4) if res.duals is not None else None,
        "lp_seconds": round(res.duals.seconds, 3) if res.duals is not None else None,
        "dual_bytes": res.duals.nbytes if res.duals is not None else None,
        "seconds": round(res.seconds, 3),
        "candidates": res.n_candidates,
        "walls": len(tile.walls),
        "worker": res.worker,
        "peak_rss_mb": round(res.peak_rss_mb, 1),
        **({"message": res.message} if res.message else {}),
    }


def check_district_parameters(params: PlanParameters) -> None:
    """Refuse what tiled planning cannot do faithfully.

    The survey-time objective (:mod:`planner.network.survey_time`, eq. (0)) charges one
    walking tour through *every* standpoint of the plan: that term does not split into tiles
    (the sum of per-tile tours is not the district's tour, and the seam repair and windows
    optimise the count), so a tiled plan would optimise a different objective than asked.

    Raises
    ------
    ParameterError
        ``params.objective`` is not ``count``.
    """
    if params.objective != "count":
        raise ParameterError(
            f"--objective {params.objective} is not supported with --tiles: its route term (one "
            "walking tour through every standpoint of the district) does not split into "
            "tiles, so tiles would optimise a different objective. Plan with --objective "
            "count (the route through the stitched standpoints is still planned), or without "
            "--tiles."
        )


def plan_district(
    site: Site,
    params: PlanParameters,
    options: DistrictOptions,
    *,
    progress: ProgressFn = _quiet,
    client=None,
) -> dict[str, Any]:
    """Plan a district tile by tile; returns the plan dict (public format + ``solver.tiles``).

    Parameters
    ----------
    site, params
    options : DistrictOptions
    client : distributed.Client, optional
        Run on this client instead of starting one (tests, notebooks).
    """
    check_district_parameters(params)
    timings: dict[str, float] = {}
    mem = PhaseMemory.start()
    t = time.perf_counter()
    progress("global candidate grid and walking graph", None)
    cands = build_candidates(site, params, start_xy=options.start_xy, force=True)
    timings["candidates"] = time.perf_counter() - t
    mem.mark("candidates")
    size = options.tiles
    if size == "auto":
        size = auto_tile_size(site, params, int(cands.reachable.sum()))
    t = time.perf_counter()
    tiles = make_tiles(site, params, float(size))
    inputs = [
        tile_input(site, cands, tile, params, time_limit_s=options.time_limit_s,
                   seed=options.seed, connectivity_model=options.connectivity_model)
        for tile in tiles
    ]  # fmt: skip
    timings["tiling"] = time.perf_counter() - t
    mem.mark("tiling")
    progress(f"{len(tiles)} tiles of {size:g} m, {len(cands):,} candidates", None)
    cache = TileCache(
        (options.cache_dir or default_cache_dir()) if options.use_cache else None
    )  # fmt: skip
    lazy = LazyClient(options.scheduler, options.n_workers, client)
    try:
        t = time.perf_counter()
        results, stats = run_tiles(inputs, cache=cache, progress=progress, client_factory=lazy.get)
        del inputs  # every tile's sub-site and candidates: linear in the district
        timings["tiles"] = time.perf_counter() - t
        mem.mark("tiles")
        t = time.perf_counter()
        xy = union_standpoints(results, params.grid_step_m)
        n_union = len(xy)
        message = ""
        added = 0
        seam_log: list[dict[str, Any]] = []
        if params.connectivity:
            xy, added, message = seam_repair(site, params, cands, tiles, xy)
            timings["seam_repair"] = time.perf_counter() - t
            mem.mark("seam_repair")
        if options.seam_windows:
            xy, seam_log = improve_seams(site, params, cands, tiles, float(size), xy, lazy.get,
                                         options.time_limit_s, progress, timings,
                                         memory=mem)  # fmt: skip
        timings["seams"] = time.perf_counter() - t
    finally:
        lazy.close()
    mem.mark("dask_close")
    t = time.perf_counter()
    xy = prune_plan(site, params, xy)
    mem.mark("stitch_prune")
    acc = Accounting.of(results)
    ev = evaluate_district(site, params, xy, acc)
    timings["stitch"] = time.perf_counter() - t
    mem.mark("stitch_evaluate")
    db = district_bound(
        [tl.region for tl in tiles], [r.cover_bound for r in results], [r.duals for r in results]
    )  # fmt: skip
    bound, bound_tiles = db.bound, db.disjoint_tiles
    mem.mark("bound")
    saved = sum(w["before"] - w["after"] for w in seam_log)
    solver = _solver_json(results, ev, bound, n_union, added, saved, message, float(size), stats)
    solver.update(db.to_json())
    if params.connectivity and not ev.connected:
        solver["message"] = disconnected_message(params, len(ev.components)) + solver["message"]
    solver["candidates"] = len(cands)
    if seam_log:
        solver["seam_windows"] = seam_log
    solver["tiles"] = [
        _tile_json(site, tl, r, tl.id in set(bound_tiles))
        for tl, r in zip(tiles, results, strict=True)
    ]
    route_json = None
    if options.route and len(xy):
        from planner.route.route import plan_route

        progress(f"route through {len(xy)} standpoints", None)
        t = time.perf_counter()
        r = plan_route(cands, xy, closed=params.closed_route,
                       time_limit_s=options.route_time_limit_s, split_unreachable=True)  # fmt: skip
        routes = r if isinstance(r, list) else [r]
        route_json = routes[0].to_json() if len(routes) == 1 else {
            "groups": [g.to_json() for g in routes], **routes[0].to_json()
        }  # fmt: skip
        timings["route"] = time.perf_counter() - t
        mem.mark("route")
    plan = plan_dict(site, params, ev, solver=solver, route=route_json, timings_s=timings)
    mem.mark("plan_dict")
    plan["solver"]["driver_peak_mb"] = dict(mem.peak_mb)
    plan["solver"]["driver_rss_mb"] = dict(mem.rss_mb)
    return plan


def improve_seams(
    site: Site, params: PlanParameters, cands: Any, tiles: list[Tile], size_m: float,
    xy: NDArray[np.float64], get_client: Any, time_limit_s: float, progress: ProgressFn,
    timings: dict[str, float] | None = None, *, incremental: bool = True,
    memory: PhaseMemory | None = None,
) -> tuple[NDArray[np.float64], list[dict[str, Any]]]:  # fmt: skip
    """Re-solve the seam windows colour by colour (each colour's windows in parallel).

    With connectivity a window's result is accepted only if the whole network keeps at most
    as many components (exact overlap graph on the whole site, see :mod:`seams`).

    ``incremental`` (default): the driver cuts windows through spatial indexes
    (:class:`~planner.district.seams.SiteIndex`), keeps the overlap graph of the current
    standpoints and updates it for each accepted window
    (:meth:`~planner.district.seams.Network.replaced`), and windows skip their solve when
    their lower bound proves they cannot gain (status ``bound``). ``False``: the reference
    (every window cut by scanning the whole site, the overlap graph recomputed on the whole
    site per colour and per accepted window, every window solved); both accept the same
    windows with the same standpoints (tests/test_district_seams.py).
    ``timings`` receives ``seams_inputs`` / ``seams_solve`` / ``seams_accept`` (driver cut,
    Dask solves, acceptance; seconds) and ``seams_skipped_empty`` (windows with no standpoint);
    ``memory`` records the driver's peak of ``seams_index`` (the indexes and the overlap graph)
    and, over the rounds, of ``seams_inputs`` / ``seams_solve`` / ``seams_accept``.
    """
    mark = memory.mark if memory is not None else (lambda phase: None)
    log: list[dict[str, Any]] = []
    groups = [g for sh in SHIFTS for g in windows(site, params, size_m, tiles, sh)]
    wid = 0
    conn = params.connectivity
    tm = {"seams_inputs": 0.0, "seams_solve": 0.0, "seams_accept": 0.0}
    empty = 0
    t = time.perf_counter()
    index = SiteIndex.of(site, cands) if incremental else None
    net = Network.of(site, params, xy) if conn and incremental else None
    tm["seams_inputs"] += time.perf_counter() - t
    mark("seams_index")
    for g, group in enumerate(groups):
        t = time.perf_counter()
        if conn:
            adj = net.adjacency if net is not None else overlap_graph(site, params, xy)
        inputs = [
            dataclasses.replace(
                window_input(site, cands, w, xy, params, window_id=wid + i,
                             time_limit_s=time_limit_s, adjacency=adj if conn else None,
                             index=index),
                use_bound=incremental,
            )
            for i, w in enumerate(group)
        ]  # fmt: skip
        wid += len(group)
        todo = [inp for inp in inputs if inp.current > 0]
        empty += len(inputs) - len(todo)
        tm["seams_inputs"] += time.perf_counter() - t
        mark("seams_inputs")
        if not todo:
            continue
        t = time.perf_counter()
        results = map_tasks(get_client(), solve_window, todo, "scanplan-window")
        tm["seams_solve"] += time.perf_counter() - t
        mark("seams_solve")
        t = time.perf_counter()
        boxes = [inp.site.boundary for inp in todo]
        del inputs, todo  # the round's window inputs (sub-sites, candidates), no longer needed
        xy, net = _accept(site, params, xy, net, boxes, results, g, log, progress, incremental)
        tm["seams_accept"] += time.perf_counter() - t
        mark("seams_accept")
    if timings is not None:
        timings.update({k: round(v, 3) for k, v in tm.items()})
        timings["seams_skipped_empty"] = empty
    return xy, log


def _accept(
    site: Site, params: PlanParameters, xy: NDArray[np.float64], net: Network | None,
    boxes: list[Any], results: list[Any], g: int, log: list[dict[str, Any]],
    progress: ProgressFn, incremental: bool,
) -> tuple[NDArray[np.float64], Network | None]:  # fmt: skip
    """Apply one colour's window results (``boxes``: their window polygons) one by one (with
    connectivity: only those that keep the number of components); appends to ``log``."""
    conn = params.connectivity
    if conn:
        parts = net.n_components() if net is not None else n_components(site, params, xy)
    for window, res in zip(boxes, results, strict=True):
        if conn and res.improved:
            if net is not None:
                cand = net.replaced(site, params, window, res.chosen_xy)
                new, k = cand.xy, cand.n_components()
            else:
                new = apply(xy, window, res)
                k = n_components(site, params, new)
            if k > parts:
                res = dataclasses.replace(res, improved=False, status="rejected")
            else:
                parts, xy = k, new
                net = cand if net is not None else None
        else:
            xy = apply(xy, window, res)
        after = len(res.chosen_xy) if res.improved else res.current
        log.append({"id": res.window_id, "round": g, "status": res.status,
                    "before": res.current, "after": after, "bound": res.bound,
                    "seconds": round(res.seconds, 3),
                    "prep_seconds": round(res.prep_seconds, 3),
                    "bound_seconds": round(res.bound_seconds, 3)})  # fmt: skip
        if after < res.current:
            progress(f"seam window {res.window_id}: {res.current} -> {after} standpoints", None)
    return xy, net


def disconnected_message(params: PlanParameters, n_parts: int) -> str:
    """Head of ``solver.message`` when the stitched plan is not one registrable network (the
    wording of the untiled planner's infeasible message, with the registrability rule)."""
    rule = f"min_overlap_m = {params.min_overlap_m:g} m"
    head = (
        f"Connectivity is not achieved at {rule} (registrability '{params.registrability}'): "
        f"the stitched network has {n_parts} unlinked parts and the seam repair found no "
        "registrable link between them. "
    )
    if params.registrability == "geometry":
        head += (
            "With registrability 'geometry' an edge also needs shared walls that fix the pose, "
            f"min_constraint_m = {params.min_constraint_m:g} m, and min_ground_m2 = "
            f"{params.min_ground_m2:g} m² of shared ground; lower --min-constraint-m, "
            "--min-ground-m2 or --min-overlap-m, raise --max-range-m, or plan with "
            "--registrability length and check the result with `register`. "
        )
    else:
        head += "Lower --min-overlap-m or plan without connectivity (--no-connectivity). "
    return head + "Details: "


def _solver_json(
    results: list[TileResult],
    ev: Any,
    bound: int,
    n_union: int,
    added: int,
    saved: int,
    message: str,
    size_m: float,
    stats: dict[str, int],
) -> dict[str, Any]:
    k = len(ev.xy)
    complete = ev.uncovered_length_m <= 1e-3
    statuses = {r.status for r in results}
    status = "optimal" if k == bound and complete and ev.connected else "feasible"
    notes = [message] if message else []
    if not complete:
        notes.append(f"{ev.uncovered_length_m:.1f} m of observable wall is not covered")
    if not ev.connected:
        notes.append(f"the network has {len(ev.components)} unlinked parts")
    if "infeasible" in statuses:
        notes.append("some tiles cannot be linked on their own (see solver.tiles)")
    out: dict[str, Any] = {
        "status": status,
        "objective": k,
        "bound": float(bound),
        "gap": round((k - bound) / k, 6) if k else 0.0,
        "seconds": round(sum(r.seconds for r in results), 3),
        "tile_size_m": size_m,
        "tiles_cached": stats["cached"],
        "tiles_computed": stats["computed"],
        "stitch": {
            "union": n_union,
            "seam_added": added,
            "windows_saved": saved,
            "pruned": n_union + added - saved - k,
        },
    }
    if notes:
        out["message"] = "; ".join(notes) + "."
    return out
