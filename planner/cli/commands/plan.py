"""``planner plan SITE``: the optimal standpoint network and route, written as plan.json."""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from planner.cli.commands._common import (
    Progress,
    add_output_args,
    add_param_args,
    add_site_args,
    emit,
    load_site_from_args,
    params_from_args,
    xy_arg,
)
from planner.cli.commands._district import add_district_args, run_district
from planner.params import OBJECTIVES, WALK_MODELS, PlanParameters


def add_gap_arg(p: argparse.ArgumentParser) -> None:
    """``--min-gap-m`` (plan and check)."""
    p.add_argument(
        "--min-gap-m",
        type=float,
        default=PlanParameters().min_gap_m,
        metavar="V",
        help="observable wall may stay uncovered only in contiguous stretches shorter than "
        "this, m; they are listed as coverage.ignored_slivers (0 = cover exactly); default "
        f"{PlanParameters().min_gap_m}",
    )


def _start_arg(text: str) -> int | tuple[float, float]:
    if "," in text:
        return xy_arg(text)
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a standpoint id or x,y in the site CRS, got {text!r}"
        ) from None


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "plan",
        help="optimal standpoint network (MILP) and walking route (exact TSP)",
        description=(
            "Find the fewest standpoints that scan every observable wall such that every scan "
            "can be registered to the network (overlap >= min_overlap_m, connected), and the "
            "shortest walkable route through them. Writes the plan format (plan.json)."
        ),
    )
    add_site_args(p)
    add_param_args(p)
    add_gap_arg(p)
    g = p.add_argument_group("network")
    g.add_argument(
        "--no-connectivity",
        action="store_true",
        help="plain set cover: do not require a registrable (connected) network",
    )
    g.add_argument(
        "--connectivity-model",
        choices=("flow", "cuts"),
        help="connectivity formulation (default: the faster one)",
    )
    g.add_argument(
        "--time-limit-s",
        type=float,
        default=60.0,
        metavar="S",
        help="time limit of the whole network stage (greedy, presolve, bounds, search, "
        "MILP), seconds (best plan + bound + gap when hit); default 60",
    )
    g.add_argument(
        "--pin",
        type=xy_arg,
        action="append",
        default=[],
        metavar="X,Y",
        help="standpoint that must be used (site CRS); repeatable",
    )
    g.add_argument(
        "--forbid",
        metavar="FILE",
        help="GeoJSON polygons (WGS84) where no standpoint may be chosen",
    )
    g.add_argument("--seed", type=int, default=0, help="solver random seed (default 0)")
    o = p.add_argument_group("objective")
    o.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="count",
        help="count: fewest standpoints, then the shortest route (the paper); survey-time: "
        "least time on site, n * scan time + route length / walking speed (default count)",
    )
    o.add_argument(
        "--scan-time-s",
        type=float,
        default=PlanParameters().scan_time_s,
        metavar="S",
        help="time per station, setup and scan, seconds (default 120)",
    )
    o.add_argument(
        "--walk-speed-mps",
        type=float,
        default=PlanParameters().walk_speed_mps,
        metavar="V",
        help="walking speed between stations, m/s (default 1.0)",
    )
    r = p.add_argument_group("route")
    r.add_argument(
        "--open-route",
        action="store_true",
        help="an open path instead of a closed loop (solved exactly)",
    )
    r.add_argument(
        "--start",
        type=_start_arg,
        metavar="ID|X,Y",
        help="first standpoint (id, or x,y: the nearest standpoint; also picks the "
        "walkable area the robot is unloaded in)",
    )
    r.add_argument("--end", type=_start_arg, metavar="ID|X,Y", help="last standpoint (open route)")
    r.add_argument(
        "--split-unreachable",
        action="store_true",
        help="route each reachable group separately instead of failing",
    )
    r.add_argument("--no-route", action="store_true", help="skip the route")
    r.add_argument(
        "--walk-model",
        choices=WALK_MODELS,
        default=PlanParameters().walk_model,
        help="free: shortest walks in the continuous walkable space, any angle (default); "
        "grid: the paper's octilinear moves on the candidate grid",
    )
    add_district_args(p)
    add_output_args(p, "plan")
    return p  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from planner.cli.commands._common import check_outputs, max_input_bytes
    from planner.errors import ParameterError
    from planner.pipeline import forbid_geometry, make_plan
    from planner.site.model import check_site_point
    from planner.site.readers import read_polygons_lonlat

    check_outputs(args, "out")
    progress = Progress(not (args.quiet or args.json))
    if args.end is not None and not args.open_route:
        raise ParameterError("--end only makes sense with --open-route.")
    params = params_from_args(
        args,
        connectivity=not args.no_connectivity,
        closed_route=not args.open_route,
        objective=args.objective,
        scan_time_s=args.scan_time_s,
        walk_speed_mps=args.walk_speed_mps,
        min_gap_m=args.min_gap_m,
        walk_model=args.walk_model,
    )
    if params.objective == "survey-time" and (args.start is not None or args.end is not None):
        raise ParameterError(
            "--start/--end cannot be combined with --objective survey-time yet: the joint "
            "optimisation chooses where the route begins. Plan with the count objective to fix "
            "the ends."
        )
    t0 = time.perf_counter()
    site = load_site_from_args(args)
    for note in site.notes:
        progress(f"note: {note}")
    if args.tiles is not None:
        return _emit_plan(args, run_district(args, site, params, progress, t0))
    forbid = None
    if args.forbid:
        forbid_ll = read_polygons_lonlat(
            args.forbid, what="--forbid file", max_input_bytes=max_input_bytes(args)
        )
        forbid = forbid_geometry(site, forbid_ll)
    for what, value in (("--start", args.start), ("--end", args.end)):
        if value is not None and not isinstance(value, int):
            check_site_point(site, value, what)
    for pin in args.pin:
        check_site_point(site, pin, "--pin")
    start = (
        args.start if isinstance(args.start, int) or args.start is None else np.array(args.start)
    )
    end = args.end if isinstance(args.end, int) or args.end is None else np.array(args.end)
    result = make_plan(
        site,
        params,
        pins_xy=np.array(args.pin, float) if args.pin else None,
        forbid=forbid,
        connectivity_model=args.connectivity_model,
        time_limit_s=args.time_limit_s,
        seed=args.seed,
        route=not args.no_route,
        start=start,
        end=end,
        split_unreachable=args.split_unreachable,
        force=args.force,
        lean=True,  # only the plan is used: hold no more than it needs
        progress=progress,
    )
    plan = result.plan
    plan["timings_s"]["total"] = round(time.perf_counter() - t0, 3)
    return _emit_plan(args, plan)


def _emit_plan(args: argparse.Namespace, plan: dict[str, Any]) -> int:
    from planner.plan.model import Plan

    emit(args, plan)
    model = Plan.from_dict(plan)
    if not args.json:
        print(model.summary())
    return 0 if model.status != "infeasible" else 3
