"""The planning pipeline: site -> candidates -> coverage -> network -> route -> plan.

:func:`prepare` does the geometry (candidate grid, exact visibility, pieces), :func:`check`
judges a given set of standpoints, :func:`make_plan` solves the standpoint network and the route
and returns the plan in the public format, re-checked by :func:`planner.plan.evaluate`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planner.coverage.grid import Candidates, build_candidates
from planner.coverage.pieces import Coverage, build_coverage, cover_problem
from planner.coverage.registrability import registrable_overlap
from planner.errors import InfeasibleError, ParameterError
from planner.network.problem import CoverProblem, scanned_columns
from planner.params import PlanParameters
from planner.plan.evaluate import Evaluation, evaluate_standpoints
from planner.plan.planfile import plan_dict
from planner.site.model import Site

#: Largest number of reachable candidates the survey-time search draws from in full; above
#: it, the count stage's undominated candidates are the pool.
SURVEY_FULL_POOL_MAX = 6000

ProgressFn = Callable[[str, "float | None"], None]


def _quiet(message: str, fraction: float | None = None) -> None:
    return None


@dataclass(frozen=True, slots=True, eq=False)
class Prepared:
    """Geometry of a site under some parameters (everything before optimisation).

    Attributes
    ----------
    site, params
    candidates : Candidates
    coverage : Coverage
        Viewers are the grid candidates followed by ``extra_xy`` (pins).
    n_extra : int
        Number of extra viewers appended (pins).
    timings_s : dict
        Seconds per stage (``candidates``, ``visibility``).
    """

    site: Site
    params: PlanParameters
    candidates: Candidates
    coverage: Coverage
    n_extra: int
    timings_s: dict[str, float] = field(default_factory=dict)


def prepare(
    site: Site,
    params: PlanParameters,
    *,
    extra_xy: NDArray[np.float64] | None = None,
    start_xy: NDArray[np.float64] | None = None,
    force: bool = False,
    progress: ProgressFn = _quiet,
) -> Prepared:
    """Candidate grid, walking graph and exact coverage of a site."""
    t0 = time.perf_counter()
    progress("candidate grid and walking graph", None)
    cands = build_candidates(site, params, start_xy=start_xy, force=force)
    t1 = time.perf_counter()
    progress(f"exact visibility of {len(cands):,} candidates on {len(site.walls):,} walls", None)
    extra = None if extra_xy is None else np.atleast_2d(np.asarray(extra_xy, float))
    cov = build_coverage(site, params, cands, extra_xy=extra)
    t2 = time.perf_counter()
    return Prepared(
        site, params, cands, cov, 0 if extra is None else len(extra),
        {"candidates": t1 - t0, "visibility": t2 - t1},
    )  # fmt: skip


def check(
    site: Site,
    params: PlanParameters,
    standpoints_xy: NDArray[np.float64],
    *,
    prepared: Prepared | None = None,
    force: bool = False,
    progress: ProgressFn = _quiet,
) -> tuple[Evaluation, dict[str, Any]]:
    """Judge a given set of standpoints; returns the evaluation and a plan-format report."""
    xy = np.asarray(standpoints_xy, float).reshape(-1, 2)
    if len(xy) == 0:
        raise ParameterError("No standpoint given: the file lists none.")
    prep = prepared or prepare(site, params, force=force, progress=progress)
    t = time.perf_counter()
    ev = evaluate_standpoints(site, params, prep.coverage, xy)
    seconds = time.perf_counter() - t
    report = plan_dict(
        site,
        params,
        ev,
        solver={
            "status": "given",
            "objective": len(xy),
            "bound": None,
            "gap": None,
            "seconds": round(seconds, 3),
        },
        route=None,
        timings_s={**prep.timings_s, "evaluate": seconds},
    )
    report["survey_time_s"] = survey_time_json(params, len(xy), None)
    return ev, report


def forbid_geometry(site: Site, polygons_lonlat: BaseGeometry | None) -> BaseGeometry | None:
    """Project WGS84 forbidden areas into the site CRS."""
    if polygons_lonlat is None:
        return None
    from planner.site.crs import transformer as _transformer

    fwd = _transformer("EPSG:4326", site.crs)
    return shapely.transform(
        polygons_lonlat, lambda c: np.stack(fwd.transform(c[:, 0], c[:, 1]), axis=1)
    )


@dataclass(frozen=True, slots=True, eq=False)
class PlanResult:
    """Everything a planning run produced (the plan dict is the public output)."""

    plan: dict[str, Any]
    prepared: Prepared
    problem: CoverProblem | None
    network: Any
    route: Any
    evaluation: Evaluation | None


def make_plan(
    site: Site,
    params: PlanParameters,
    *,
    pins_xy: NDArray[np.float64] | None = None,
    forbid: BaseGeometry | None = None,
    connectivity_model: str | None = None,
    time_limit_s: float = 60.0,
    seed: int = 0,
    route: bool = True,
    start: int | NDArray[np.float64] | None = None,
    end: int | NDArray[np.float64] | None = None,
    split_unreachable: bool = False,
    route_time_limit_s: float = 30.0,
    force: bool = False,
    prepared: Prepared | None = None,
    lean: bool = False,
    progress: ProgressFn = _quiet,
    on_network_progress: Callable[[Any], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> PlanResult:
    """Solve the standpoint network (and the route) and return the plan.

    Parameters
    ----------
    site, params
        ``params.connectivity`` and ``params.closed_route`` select the variants.
    pins_xy : ndarray, shape (k, 2), optional
        Standpoints the user insists on (site CRS).
    forbid : shapely geometry, optional
        Areas (site CRS) where no standpoint may be chosen.
    connectivity_model : {"flow", "cuts"}, optional
        Default: the faster one (see :mod:`planner.network.milp`).
    time_limit_s : float
        Time limit of the whole network stage (greedy, presolve, bounds, search, MILP), seconds.
    on_network_progress : callable, optional
        ``on_network_progress(report)`` with a :class:`planner.network.milp.NetworkProgress`
        (incumbent, bound, gap; ``report.xy`` holds the standpoints of each new best plan).
    stop : callable, optional
        ``stop() -> bool``: ``True`` ends the network search with the best plan so far (status
        ``feasible``); the route is then solved for that plan.
    start, end : int or (x, y), optional
        Fix the route's first / last standpoint (index into the chosen standpoints, or a point).
    lean : bool
        Hold only what this plan needs (the CLI passes ``True``): when this call prepares the
        geometry itself (no ``prepared``) and the objective is ``count``, drop the coverage
        matrix and the candidates' intervals
        (:meth:`~planner.coverage.pieces.Coverage.without_matrices`) once the cover problem is
        built (244 MiB on Helsinki 300 m), and for a plain cover (no connectivity, the
        ``length`` rule) build the problem without the overlap pairs, which nothing then reads
        (``cover_problem(..., overlap=False)``; 151 MiB). ``PlanResult.prepared`` is then the
        slim copy: enough for :func:`check` and the route, not for another ``make_plan``.
    """
    from planner.network.milp import NetworkOptions, solve_network

    if time_limit_s <= 0:
        raise ParameterError(f"time_limit_s must be > 0 s, got {time_limit_s}.")
    timings: dict[str, float] = {}
    pins = _checked_pins(site, params, pins_xy)
    start_xy = (
        np.asarray(start, float) if start is not None and not isinstance(start, int) else None
    )
    prep = prepared or prepare(
        site, params, extra_xy=pins, start_xy=start_xy, force=force, progress=progress
    )
    timings.update(prep.timings_s)
    n_grid = len(prep.candidates)
    pinned_rows = np.arange(n_grid, n_grid + prep.n_extra, dtype=np.int64)
    t = time.perf_counter()
    plain = not params.connectivity and params.objective == "count"
    problem = cover_problem(
        prep.coverage, params, n_walls=len(site.walls), pinned=pinned_rows, forbid=forbid,
        walls=site.walls, overlap=not (lean and plain and params.registrability == "length"),
    )  # fmt: skip
    problem = _with_registrability(problem, prep, params)
    prep = _released(prep, params, owned=prepared is None, keep=not lean)
    timings["problem"] = time.perf_counter() - t
    if len(problem.targets) == 0:
        raise ParameterError(
            "No candidate standpoint can scan any target wall with these parameters (e.g. "
            f"max_incidence_deg = {params.max_incidence_deg:g} leaves no visible wall, or the "
            f"range {params.min_range_m:g}..{params.max_range_m:g} m misses every wall): "
            "nothing to plan. Use the paper's values (max_incidence_deg 70, range 1..50 m)."
        )
    # With the survey-time objective the count stage (its warm start and bound) gets half.
    survey_share = time_limit_s / 2 if params.objective == "survey-time" else time_limit_s
    opts: dict[str, Any] = {
        "connectivity": params.connectivity,
        "time_limit_s": survey_share,
        "seed": seed,
        "progress": progress,
        "on_progress": on_network_progress,
        "stop": stop,
    }
    if connectivity_model is not None:
        opts["connectivity_model"] = connectivity_model
    progress(f"network: {problem.n_candidates:,} candidates, {len(problem.targets):,} pieces", None)
    t = time.perf_counter()
    net = solve_network(problem, NetworkOptions(**opts))
    timings["network"] = time.perf_counter() - t
    solver = {
        "status": net.status,
        "objective": net.objective,
        "bound": _finite(net.bound, 4),
        "gap": _finite(net.gap, 6),
        "seconds": round(net.seconds, 3),
        "greedy_count": net.greedy_count,
        "model_size": net.model_size,
        "connectivity_model": getattr(net, "connectivity_model", connectivity_model),
    }
    if net.max_connectable_overlap_m is not None:
        # inf: one standpoint scans every target wall, so any min_overlap_m links the site
        solver["max_connectable_overlap_m"] = _finite(net.max_connectable_overlap_m, 3)
        solver["single_standpoint_suffices"] = not np.isfinite(net.max_connectable_overlap_m)
    if net.status == "infeasible":
        message = net.message
        if params.registrability == "geometry":
            message += (
                f" (With registrability 'geometry' an edge also needs shared walls that fix the "
                f"pose, min_constraint_m = {params.min_constraint_m:g} m, and "
                f"min_ground_m2 = {params.min_ground_m2:g} m² of shared ground: some wall "
                "groups are only linkable along one straight facade, where scans slide, or "
                "from standpoints too far apart to share ground, which leaves the height free. "
                "Lower --min-constraint-m, --min-ground-m2 or --min-overlap-m, raise "
                "--max-range-m, or plan with "
                "--registrability length and check the result with `register`.)"
            )
        solver["message"] = message
        solver["unlinked_wall_groups"] = _unlinked_walls(prep, problem, net.unlinked)
        ev = evaluate_standpoints(site, params, prep.coverage, np.zeros((0, 2)))
        plan = plan_dict(site, params, ev, solver=solver, route=None, timings_s=timings)
        plan["standpoints"] = []
        return PlanResult(plan, prep, problem, net, None, None)
    xy = problem.xy[net.chosen]
    if params.objective == "survey-time":
        progress("survey time: trading stations for walking", None)
        t = time.perf_counter()
        survey, xy = _survey_time_plan(
            prep, params, problem, net, pinned_rows=pinned_rows, forbid=forbid,
            time_limit_s=time_limit_s - survey_share, seed=seed,
        )  # fmt: skip
        timings["survey_time"] = time.perf_counter() - t
        solver["survey_time"] = survey
        # "optimal" only when the survey time is proven optimal
        solver["status"] = "optimal" if survey["status"] == "optimal" else "feasible"
    t = time.perf_counter()
    ev = evaluate_standpoints(site, params, prep.coverage, xy)
    timings["evaluate"] = time.perf_counter() - t
    if params.connectivity and not ev.connected:
        raise InfeasibleError(
            "Internal check failed: the solver's network is not connected when re-checked from "
            "the exact intervals. Please report this with the site and parameters."
        )
    # Wall that only forbidden candidates could scan is expected to stay uncovered.
    cov = prep.coverage
    allowed_groups = scanned_columns(problem.scan)
    pg = cov.piece_group
    blocked_only = cov.piece_target & cov.piece_reachable & ~allowed_groups[np.maximum(pg, 0)]
    blocked_len = float(cov.piece_length_m[blocked_only].sum())
    if ev.uncovered_length_m > blocked_len + 1e-3:
        raise InfeasibleError(
            f"Internal check failed: {ev.uncovered_length_m - blocked_len:.3f} m of observable "
            "wall is not covered by the solver's standpoints when re-checked. Please report this."
        )
    forbid_extra = None
    if blocked_len > 0:
        forbid_extra = {
            "forbidden_only_length_m": round(blocked_len, 3),
            "forbidden_only": cov.segments(blocked_only, site.walls.start, site.walls.direction)
            .round(3)
            .tolist(),
        }
    route_json = None
    route_obj = None
    if route and len(xy):
        from planner.route.route import plan_route

        progress(f"route through {len(xy)} standpoints", None)
        t = time.perf_counter()
        route_obj = plan_route(
            prep.candidates,
            xy,
            closed=params.closed_route,
            start=_standpoint_index(start, xy),
            end=_standpoint_index(end, xy),
            time_limit_s=route_time_limit_s,
            split_unreachable=split_unreachable,
            walk_model=params.walk_model,
        )
        timings["route"] = time.perf_counter() - t
        if isinstance(route_obj, list):
            route_json = route_obj[0].to_json() if len(route_obj) == 1 else {
                "groups": [r.to_json() for r in route_obj], **route_obj[0].to_json()
            }  # fmt: skip
        else:
            route_json = route_obj.to_json()
    plan = plan_dict(site, params, ev, solver=solver, route=route_json, timings_s=timings)
    plan["survey_time_s"] = survey_time_json(params, len(xy), route_json)
    if forbid_extra:
        plan["coverage"].update(forbid_extra)
        solver["message"] = (
            f"{blocked_len:.1f} m of observable wall can only be scanned from the forbidden "
            "areas and stays uncovered (coverage.forbidden_only)."
        )
    return PlanResult(plan, prep, problem, net, route_obj, ev)


def _released(prep: Prepared, params: PlanParameters, *, owned: bool, keep: bool) -> Prepared:
    """``prep`` with its coverage matrix and intervals dropped when ``make_plan`` built it
    (``owned``), may drop them (not ``keep``) and nothing after the cover problem reads them
    (the count objective: the survey-time stage builds a second cover problem)."""
    if keep or not owned or params.objective != "count":
        return prep
    return dataclasses.replace(prep, coverage=prep.coverage.without_matrices())


def _with_registrability(
    problem: CoverProblem, prep: Prepared, params: PlanParameters
) -> CoverProblem:
    """The cover problem with the overlap edges the registrability rule allows: unchanged for
    ``length``; for ``geometry`` only pairs whose shared walls fix the pose and that share
    observable ground (criteria (7) and (10) of :mod:`planner.coverage.registrability`). Only
    the edge set changes."""
    if params.registrability == "length":
        return problem
    vis = prep.coverage.visibility.subset(problem.candidate)
    return dataclasses.replace(
        problem,
        overlap_m=registrable_overlap(
            problem.overlap_m,
            vis,
            prep.site.walls,
            registrability=params.registrability,
            min_constraint_m=params.min_constraint_m,
            max_range_m=params.max_range_m,
            ground=(prep.site, problem.xy, params.min_range_m, params.min_ground_m2),
        ),
    )


def _checked_pins(
    site: Site, params: PlanParameters, pins_xy: NDArray[np.float64] | None
) -> NDArray[np.float64] | None:
    """Pins as an (k, 2) array, refused when one breaks the clearance or stands in a building."""
    pins = None if pins_xy is None else np.atleast_2d(np.asarray(pins_xy, float))
    if pins is not None and len(pins):
        from planner.plan.evaluate import clearance_violations

        bad = clearance_violations(site, pins, params)
        if bad:
            i, why = bad[0]
            raise ParameterError(f"Pinned standpoint {pins[i].tolist()} {why}.")
    return pins


def survey_time_json(
    params: PlanParameters, n_stations: int, route_json: dict[str, Any] | None
) -> dict[str, float | None]:
    """The plan's ``survey_time_s``: scans, walking and total, seconds (walking needs a route)."""
    scans = n_stations * params.scan_time_s
    if route_json is None:
        return {"scans": round(scans, 1), "walking": None, "total": None}
    walking = float(route_json["length_m"]) / params.walk_speed_mps
    return {
        "scans": round(scans, 1),
        "walking": round(walking, 1),
        "total": round(scans + walking, 1),
    }


def _survey_time_plan(
    prep: Prepared,
    params: PlanParameters,
    problem: CoverProblem,
    net: Any,
    *,
    pinned_rows: NDArray[np.int64],
    forbid: BaseGeometry | None,
    time_limit_s: float,
    seed: int,
) -> tuple[dict[str, Any], NDArray[np.float64]]:
    """Survey-time stage: exact joint MILP on small problems, else local search from the
    count plan (see :mod:`planner.network.survey_time`). Returns the JSON summary and the
    chosen standpoints (site CRS)."""
    from planner.network import survey_time as st
    from planner.network.survey_exact import refine_in_pool, solve_survey_time_exact

    reachable = int(prep.coverage.reachable.sum())
    full = reachable <= SURVEY_FULL_POOL_MAX
    if full:  # every reachable candidate: dominance for the count is not exact for time
        sprob = _with_registrability(
            cover_problem(
                prep.coverage, params, n_walls=len(prep.site.walls), pinned=pinned_rows,
                forbid=forbid, reduce=False, walls=prep.site.walls,
            ),
            prep,
            params,
        )  # fmt: skip
        row_of = {int(c): i for i, c in enumerate(sprob.candidate)}
        start = np.array([row_of[int(c)] for c in problem.candidate[net.chosen]], np.int64)
    else:
        sprob, start = problem, np.asarray(net.chosen, np.int64)
    opts = st.SurveyTimeOptions(
        scan_time_s=params.scan_time_s,
        walk_speed_mps=params.walk_speed_mps,
        closed=params.closed_route,
        connectivity=params.connectivity,
        time_limit_s=max(time_limit_s, 1.0),
        seed=seed,
    )

    def distance(rows: NDArray[np.int64]) -> NDArray[np.float64]:
        return _walking_matrix(prep, sprob.xy[rows])

    bound = st.survey_time_lower_bound(sprob, opts, count_bound=float(net.bound))
    if sprob.n_candidates <= st.EXACT_MAX_CANDIDATES:
        all_rows = np.arange(sprob.n_candidates, dtype=np.int64)
        res = solve_survey_time_exact(sprob, distance(all_rows), opts, hint=start)
    else:
        t_end = time.perf_counter() + opts.time_limit_s
        half = opts.replace(time_limit_s=opts.time_limit_s / 2)
        res = st.improve_survey_time(sprob, start, half, distance=distance, bound_s=bound)
        left = t_end - time.perf_counter()
        if left > 1.0 and res.status != "optimal":
            res = refine_in_pool(sprob, res, opts.replace(time_limit_s=left), distance=distance)
    summary = {
        "status": res.status,
        "method": res.method,
        "objective_s": round(res.total_s, 1),
        "bound_s": round(res.bound_s, 1),
        "gap": round(res.gap, 6),
        "seconds": round(res.seconds, 3),
        "moves": res.moves,
        "count_plan_stations": len(start),
        "candidates": sprob.n_candidates,
        "candidate_pool": "all reachable" if full else "undominated",
    }
    return summary, sprob.xy[res.chosen]


def _walking_matrix(prep: Prepared, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Walking distances between points (metres, ``inf``: no walk) under the site's model."""
    from planner.route.walking import walking_distances

    return walking_distances(prep.candidates, xy).matrix


def _finite(value: float | None, digits: int) -> float | None:
    """JSON-safe number: None for missing, infinite or NaN values."""
    if value is None or not np.isfinite(value):
        return None
    return round(float(value), digits)


def _standpoint_index(sel: int | NDArray[np.float64] | None, xy: NDArray[np.float64]) -> int | None:
    """A start/end selector as an index into the chosen standpoints (nearest for a point)."""
    if sel is None:
        return None
    if isinstance(sel, (int, np.integer)):
        if not 0 <= int(sel) < len(xy):
            raise ParameterError(
                f"Standpoint id {int(sel)} does not exist: the plan has ids 0..{len(xy) - 1}."
            )
        return int(sel)
    p = np.asarray(sel, float).reshape(2)
    return int(np.argmin(np.hypot(*(xy - p).T)))


def _unlinked_walls(
    prep: Prepared, problem: CoverProblem, unlinked: list[NDArray[np.int64]]
) -> list[dict[str, Any]]:
    """Describe groups of target pieces that cannot be linked as wall stretches."""
    cov = prep.coverage
    walls = prep.site.walls
    out = []
    for grp in unlinked:
        mask = np.isin(cov.piece_group, np.asarray(grp, np.int64)) & cov.piece_target
        segs = cov.segments(mask, walls.start, walls.direction)
        length = float(np.hypot(*(segs[:, 2:] - segs[:, :2]).T).sum()) if len(segs) else 0.0
        out.append({
            "length_m": round(length, 2),
            "walls": sorted(set(cov.piece_wall[mask].tolist())),
            "segments": [[round(float(v), 2) for v in s] for s in segs[:50]],
        })  # fmt: skip
    return out
