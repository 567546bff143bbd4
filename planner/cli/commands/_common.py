"""Options shared by several subcommands (site selection, parameters, output)."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from planner._files import MAX_INPUT_BYTES
from planner.errors import ParameterError
from planner.params import NUMERIC_PARAMETERS, PlanParameters
from planner.site import MAX_POLYGON_VERTICES, MAX_SITE_EDGES, Site, load_site

_HELP = {
    "grid_step_m": "candidate grid spacing, m (paper: 1.5)",
    "min_range_m": "minimum scanner range, m (paper: 1)",
    "max_range_m": "maximum scanner range, m (paper: 50)",
    "max_incidence_deg": "largest angle between beam and wall normal, deg (paper: 70)",
    "min_overlap_m": "shared wall length that makes two scans registrable, m (paper: 50)",
    "clearance_m": "distance kept from buildings and obstacles, m (default 1)",
}


def bbox_arg(text: str) -> tuple[float, float, float, float]:
    """An argparse type: ``--bbox minlon,minlat,maxlon,maxlat``, parsed by
    :func:`planner.site.readers.parse_bbox` (the WGS84 range is checked when the site is read).
    The workbench's ``--bbox`` uses it too."""
    from planner.site.readers import parse_bbox

    try:
        return parse_bbox(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def xy_arg(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y in the site CRS, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected finite x,y in the site CRS, got {text!r}")
    return x, y


def finite_float(text: str) -> float:
    """An argparse type: a finite number (``nan`` and ``inf`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_mb(text: str) -> float:
    """An argparse type: a positive number of MiB."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number of MiB, got {text!r}")
    return value


def add_site_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", metavar="SITE", help="site file: .geojson, .osm, .osm.bz2 or .osm.gz")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--bbox", type=bbox_arg, metavar="MINLON,MINLAT,MAXLON,MAXLAT",
                   help="WGS84 box used as the site boundary")  # fmt: skip
    g.add_argument("--boundary", metavar="FILE", help="GeoJSON polygon used as the boundary")
    p.add_argument(
        "--crs",
        help="metric CRS to work in (default: UTM zone of the centroid; a CRS that distorts "
        "distances at the site is accepted with a warning)",
    )
    add_input_args(p)


def add_input_args(p: argparse.ArgumentParser) -> None:
    """``--max-input-mb``, ``--simplify-m`` and ``--force`` (input and geometry limits)."""
    g = p.add_argument_group("input limits")
    g.add_argument(
        "--max-input-mb",
        type=positive_mb,
        default=MAX_INPUT_BYTES / 2**20,
        metavar="MB",
        help="largest input file after decompression, MiB (refused beyond; default "
        f"{MAX_INPUT_BYTES // 2**20})",
    )
    g.add_argument(
        "--simplify-m",
        type=finite_float,
        default=0.0,
        metavar="M",
        help="simplify footprints with this tolerance, m (e.g. 0.05); default 0 (off)",
    )
    g.add_argument(
        "--force",
        action="store_true",
        help=f"accept a site above the geometry limits ({MAX_POLYGON_VERTICES:,} vertices per "
        f"polygon, {MAX_SITE_EDGES:,} in all) and a candidate grid above its size limit",
    )


def max_input_bytes(args: argparse.Namespace) -> int:
    """The ``--max-input-mb`` option in bytes."""
    return max(1, int(getattr(args, "max_input_mb", MAX_INPUT_BYTES / 2**20) * 2**20))


def add_param_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scanner and planning parameters")
    defaults = PlanParameters()
    for name in NUMERIC_PARAMETERS:
        g.add_argument(
            "--" + name.replace("_", "-"),
            type=finite_float,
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
    g.add_argument(
        "--min-ground-m2",
        type=float,
        default=defaults.min_ground_m2,
        metavar="V",
        help="with --registrability geometry: observable ground two neighbours must share "
        f"(it alone fixes the height), m²; default {defaults.min_ground_m2}",
    )


def check_outputs(args: argparse.Namespace, *names: str) -> None:
    """Check, before any work, that the output files named by these options can be written."""
    from planner._files import check_writable

    for name in names:
        value = getattr(args, name, None)
        if value:
            check_writable(value, what=f"--{name.replace('_', '-')} file")


def add_output_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", metavar="FILE", help=f"write the {what} (plan format JSON) here")
    p.add_argument("--json", action="store_true", help=f"print the {what} JSON to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def params_from_args(args: argparse.Namespace, **overrides: Any) -> PlanParameters:
    values: dict[str, Any] = {name: getattr(args, name) for name in NUMERIC_PARAMETERS}
    for name in ("registrability", "min_constraint_m", "min_ground_m2"):
        if getattr(args, name, None) is not None:
            values[name] = getattr(args, name)
    values.update(overrides)
    return PlanParameters(**values)


def load_site_from_args(args: argparse.Namespace) -> Site:
    max_range = getattr(args, "max_range_m", 50.0)
    if max_range is None or max_range <= 0:
        raise ParameterError(f"max_range_m must be > 0, got {max_range}.")
    return load_site(
        args.site,
        bbox=args.bbox,
        boundary=args.boundary,
        crs=args.crs,
        max_range_m=max_range,
        max_input_bytes=max_input_bytes(args),
        simplify_m=args.simplify_m,
        force=args.force,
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
    from planner._files import dumps_json
    from planner.plan.planfile import write_plan

    text = dumps_json(doc, what="plan") if args.json else None  # strict JSON, checked first
    if args.out:
        write_plan(doc, args.out)
    if text is not None:
        sys.stdout.write(text)
