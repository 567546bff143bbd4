"""``python -m planner export PLAN --geojson F --csv F --gpx F --html F``: files for the field."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from planner.plan.export import export_plan


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``export`` subcommand."""
    p = subparsers.add_parser(
        "export",
        help="write a plan as GeoJSON, CSV waypoints, GPX and/or a 3D HTML page",
        description=(
            "Export plan.json for the field: GeoJSON (WGS84; numbered standpoints, the route, "
            "overlap edges), CSV waypoints in visiting order (lon, lat, x, y, leg and cumulative "
            "walking length), GPX 1.1 (waypoints, a route of them, the walking track) and a "
            "self-contained 3D HTML page (viser's scene serializer; opens in any browser "
            "without Python)."
        ),
    )
    p.add_argument("plan", metavar="PLAN", help="plan.json written by `planner plan`")
    p.add_argument("--geojson", metavar="FILE", help="GeoJSON output file")
    p.add_argument("--csv", metavar="FILE", help="CSV waypoints output file")
    p.add_argument("--gpx", metavar="FILE", help="GPX 1.1 output file")
    p.add_argument("--html", metavar="FILE", help="self-contained 3D view (HTML, needs viser)")
    p.add_argument(
        "--site",
        metavar="SITE",
        help="site file for --html (default: the file the plan names in site.source)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    """Write the requested files; exit code 0, or 2 when no output was asked for."""
    if args.geojson is None and args.csv is None and args.gpx is None and args.html is None:
        print(
            "error: give at least one of --geojson FILE, --csv FILE, --gpx FILE, --html FILE",
            file=sys.stderr,
        )
        return 2
    # export_plan checks every output path before reading the plan, builds every text, then
    # replaces the files atomically: a failure leaves the previous files as they were.
    if args.geojson is not None or args.csv is not None or args.gpx is not None:
        for path in export_plan(args.plan, geojson=args.geojson, csv_path=args.csv, gpx=args.gpx):
            print(f"wrote {path}")
    if args.html is not None:
        from planner.plan.html import export_html  # imports viser only when asked for

        print(f"wrote {export_html(args.plan, args.html, site=args.site)}")
    return 0
