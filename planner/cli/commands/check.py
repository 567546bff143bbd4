"""``planner check SITE STANDPOINTS``: judge any set of standpoints (e.g. an expert's)."""

from __future__ import annotations

import argparse

from planner.cli.commands._common import (
    Progress,
    add_output_args,
    add_param_args,
    add_site_args,
    emit,
    load_site_from_args,
    params_from_args,
)
from planner.cli.commands.plan import add_gap_arg
from planner.params import PlanParameters


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "check",
        help="judge a given set of standpoints: coverage, gaps, overlap graph, clearance",
        description=(
            "Report what a given set of standpoints achieves: coverage of the observable walls "
            "(%), every uncovered wall stretch with coordinates, the overlap graph between the "
            "standpoints and its connected components, each link rated by the geometry of the "
            "walls and ground it shares (links predicted to let ICP slide, and the rigid groups "
            "they leave), and standpoints that break clearance. "
            "The report uses the plan format with solver.status = 'given' and route = null."
        ),
    )
    add_site_args(p)
    p.add_argument(
        "standpoints",
        metavar="STANDPOINTS",
        help="CSV with x,y (site CRS) or lon,lat header; GeoJSON points; or a plan.json",
    )
    add_param_args(p)
    add_gap_arg(p)
    add_output_args(p, "report")
    return p


def run(args: argparse.Namespace) -> int:
    from planner.cli.commands._common import check_outputs, max_input_bytes
    from planner.pipeline import check
    from planner.plan.planfile import read_standpoint_source

    check_outputs(args, "out")
    progress = Progress(not (args.quiet or args.json))
    params = params_from_args(args, min_gap_m=args.min_gap_m)
    site = load_site_from_args(args)
    for note in site.notes:
        progress(f"note: {note}")
    xy, plan = read_standpoint_source(args.standpoints, site, max_input_bytes=max_input_bytes(args))
    if plan is not None and plan.parameters is not None:
        for note in planned_differently(plan.parameters, params):
            progress(f"note: {note}")
    ev, report = check(site, params, xy, force=args.force, progress=progress)
    emit(args, report)
    if not args.json:
        print(ev.summary(site.crs, more_hint=" (see --out / --json)"))
    return 0


#: The parameters that change what ``check`` reports for given standpoints (not the grid).
CHECKED_PARAMETERS = (
    "min_range_m",
    "max_range_m",
    "max_incidence_deg",
    "min_overlap_m",
    "clearance_m",
    "registrability",
    "min_constraint_m",
    "min_ground_m2",
    "min_gap_m",
)


def planned_differently(made: PlanParameters, checked: PlanParameters) -> list[str]:
    """One note when a plan was ``made`` with other values of :data:`CHECKED_PARAMETERS` than
    the ``checked`` ones (the options given, or their defaults), naming the options that check
    it as it was made; else nothing."""
    differ = [n for n in CHECKED_PARAMETERS if getattr(made, n) != getattr(checked, n)]
    if not differ:
        return []
    now = ", ".join(f"{n} {getattr(checked, n)} (plan: {getattr(made, n)})" for n in differ)
    flags = " ".join(f"--{n.replace('_', '-')} {getattr(made, n)}" for n in differ)
    return [f"checked with other parameters than the plan was made with: {now}; add {flags}"]
