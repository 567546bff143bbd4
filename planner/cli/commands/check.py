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


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "check",
        help="judge a given set of standpoints: coverage, gaps, overlap graph, clearance",
        description=(
            "Report what a given set of standpoints achieves: coverage of the observable walls "
            "(%), every uncovered wall stretch with coordinates, the overlap graph between the "
            "standpoints and its connected components, and standpoints that break clearance. "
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
    from planner.plan.planfile import read_standpoints

    check_outputs(args, "out")
    progress = Progress(not (args.quiet or args.json))
    params = params_from_args(args, min_gap_m=args.min_gap_m)
    site = load_site_from_args(args)
    for note in site.notes:
        progress(f"note: {note}")
    xy = read_standpoints(args.standpoints, site, max_input_bytes=max_input_bytes(args))
    ev, report = check(site, params, xy, force=args.force, progress=progress)
    emit(args, report)
    if not args.json:
        print(ev.summary(site.crs, more_hint=" (see --out / --json)"))
    return 0
