"""``python -m planner export PLAN --geojson F --csv F --gpx F``: files for the field."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from planner.plan.export import export_plan


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``export`` subcommand."""
    p = subparsers.add_parser(
        "export",
        help="write a plan as GeoJSON, CSV waypoints and/or GPX",
        description=(
            "Export plan.json for the field: GeoJSON (WGS84; numbered standpoints, the route, "
            "overlap edges), CSV waypoints in visiting order (lon, lat, x, y, leg and cumulative "
            "walking length) and GPX 1.1 (waypoints, a route of them, the walking track)."
        ),
    )
    p.add_argument("plan", metavar="PLAN", help="plan.json written by `planner plan`")
    p.add_argument("--geojson", metavar="FILE", help="GeoJSON output file")
    p.add_argument("--csv", metavar="FILE", help="CSV waypoints output file")
    p.add_argument("--gpx", metavar="FILE", help="GPX 1.1 output file")
    return p


def run(args: argparse.Namespace) -> int:
    """Write the requested files; exit code 0, or 2 when no output was asked for."""
    if args.geojson is None and args.csv is None and args.gpx is None:
        print("error: give at least one of --geojson FILE, --csv FILE, --gpx FILE", file=sys.stderr)
        return 2
    # export_plan checks every output path before reading the plan, builds every text, then
    # replaces the files atomically: a failure leaves the previous files as they were.
    for path in export_plan(args.plan, geojson=args.geojson, csv_path=args.csv, gpx=args.gpx):
        print(f"wrote {path}")
    return 0
