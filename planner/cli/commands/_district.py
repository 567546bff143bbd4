"""``planner plan --tiles``: the district options of ``planner plan`` and their dispatch."""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.params import PlanParameters
from planner.site.model import Site


def _tiles_arg(text: str) -> str | float:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected 'auto' or a tile size in metres, got {text!r}")
    return value


def add_district_args(p: argparse.ArgumentParser) -> None:
    """The ``district`` option group of ``planner plan``."""
    g = p.add_argument_group(
        "district (tiled planning on Dask)",
        "With --tiles the site is split into square tiles that own whole buildings, planned as "
        "Dask tasks and stitched into one plan (solver.tiles; solver.bound stays valid).",
    )
    g.add_argument(
        "--tiles",
        type=_tiles_arg,
        metavar="auto|SIZE_M",
        help="plan tile by tile: tile side in metres, or auto (from the candidates)",
    )
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="existing Dask scheduler (tcp://host:8786); default: a local cluster",
    )
    g.add_argument(
        "--workers",
        type=int,
        default=2,
        metavar="N",
        help="workers of the local cluster (1 thread each); default 2",
    )
    g.add_argument(
        "--cache-dir",
        metavar="DIR",
        help="tile result cache (default ~/.cache/scanplan/tiles or $SCANPLAN_CACHE)",
    )
    g.add_argument("--no-cache", action="store_true",
                   help="neither read nor write the tile cache")  # fmt: skip
    g.add_argument("--no-seam-windows", action="store_true",
                   help="skip re-optimising windows over the tile seams (faster, more "
                        "standpoints)")  # fmt: skip


def run_district(
    args: argparse.Namespace, site: Site, params: PlanParameters, progress, t0: float
) -> dict:
    """Plan with ``planner.district`` from the parsed ``planner plan`` arguments."""
    from planner.district import DistrictOptions, plan_district
    from planner.district.plan import check_district_parameters
    from planner.errors import ParameterError

    for flag, given in (("--pin", args.pin), ("--forbid", args.forbid), ("--end", args.end),
                        ("--split-unreachable", args.split_unreachable),
                        ("--start ID", isinstance(args.start, int))):  # fmt: skip
        if given:
            raise ParameterError(f"{flag} is not supported with --tiles yet; plan without tiles.")
    check_district_parameters(params)  # before any work: the survey-time objective is refused
    options = DistrictOptions(
        tiles=args.tiles,
        scheduler=args.scheduler,
        n_workers=args.workers,
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        time_limit_s=args.time_limit_s,
        seed=args.seed,
        connectivity_model=args.connectivity_model,
        route=not args.no_route,
        seam_windows=not args.no_seam_windows,
        start_xy=None if args.start is None else np.array(args.start, float),
    )
    plan = plan_district(site, params, options, progress=progress)
    plan["timings_s"]["total"] = round(time.perf_counter() - t0, 3)
    return plan
