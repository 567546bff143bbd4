"""Options shared by several subcommands (site selection, parameters, output)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from planner.errors import ParameterError
from planner.params import NUMERIC_PARAMETERS, PlanParameters
from planner.site.model import Site, load_site

_HELP = {
    "grid_step_m": "candidate grid spacing, m (paper: 1.5)",
    "min_range_m": "minimum scanner range, m (paper: 1)",
    "max_range_m": "maximum scanner range, m (paper: 50)",
    "max_incidence_deg": "largest angle between beam and wall normal, deg (paper: 70)",
    "min_overlap_m": "shared wall length that makes two scans registrable, m (paper: 50)",
    "clearance_m": "distance kept from buildings and obstacles, m (default 1)",
}


def bbox_arg(text: str) -> tuple[float, float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--bbox needs minlon,minlat,maxlon,maxlat numbers, got {text!r}"
        ) from None
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(f"--bbox needs 4 numbers, got {len(vals)}")
    return vals  # type: ignore[return-value]


def xy_arg(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y in the site CRS, got {text!r}") from None
    return x, y


def add_site_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", metavar="SITE", help="site file: .geojson, .osm, .osm.bz2 or .osm.gz")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--bbox", type=bbox_arg, metavar="MINLON,MINLAT,MAXLON,MAXLAT",
                   help="WGS84 box used as the site boundary")  # fmt: skip
    g.add_argument("--boundary", metavar="FILE", help="GeoJSON polygon used as the boundary")
    p.add_argument("--crs", help="metric CRS to work in (default: UTM zone of the centroid)")


def add_param_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scanner and planning parameters")
    defaults = PlanParameters()
    for name in NUMERIC_PARAMETERS:
        g.add_argument(
            "--" + name.replace("_", "-"),
            type=float,
            default=getattr(defaults, name),
            metavar="V",
            help=f"{_HELP[name]}; default {getattr(defaults, name)}",
        )
    g.add_argument(
        "--registrability",
        choices=("length", "geometry"),
        default=defaults.registrability,
        help="when two standpoints are registrable neighbours: 'length' = at least "
        "--min-overlap-m of shared wall (the paper); 'geometry' = also the shared walls fix "
        f"the planar pose (see --min-constraint-m); default {defaults.registrability}",
    )
    g.add_argument(
        "--min-constraint-m",
        type=float,
        default=defaults.min_constraint_m,
        metavar="V",
        help="with --registrability geometry: the shared wall length in the weaker direction "
        "(smallest eigenvalue of sum l n n^T) and its rotation equivalent at --max-range-m "
        f"must be at least this, m; default {defaults.min_constraint_m}",
    )
    g.add_argument("--force", action="store_true",
                   help="build the candidate grid even above the size limit")  # fmt: skip


def add_output_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", metavar="FILE", help=f"write the {what} (plan format JSON) here")
    p.add_argument("--json", action="store_true", help=f"print the {what} JSON to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def params_from_args(args: argparse.Namespace, **overrides: Any) -> PlanParameters:
    values: dict[str, Any] = {name: getattr(args, name) for name in NUMERIC_PARAMETERS}
    for name in ("registrability", "min_constraint_m"):
        if getattr(args, name, None) is not None:
            values[name] = getattr(args, name)
    values.update(overrides)
    return PlanParameters(**values)


def load_site_from_args(args: argparse.Namespace) -> Site:
    max_range = getattr(args, "max_range_m", 50.0)
    if max_range is None or max_range <= 0:
        raise ParameterError(f"max_range_m must be > 0, got {max_range}.")
    return load_site(
        args.site, bbox=args.bbox, boundary=args.boundary, crs=args.crs, max_range_m=max_range
    )


class Progress:
    """Progress lines on stderr (silent with ``--quiet`` or ``--json``)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, message: str, fraction: float | None = None) -> None:
        if not self.enabled:
            return
        pct = f" {100 * fraction:5.1f}%" if fraction is not None else ""
        print(f"  ..{pct} {message}", file=sys.stderr, flush=True)


def emit(args: argparse.Namespace, doc: dict[str, Any]) -> None:
    from planner.plan.planfile import write_plan

    if args.out:
        write_plan(doc, args.out)
    if args.json:
        json.dump(doc, sys.stdout, indent=1)
        sys.stdout.write("\n")
