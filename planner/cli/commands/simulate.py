"""``python -m planner simulate PLAN SITE --out DIR``: ray-cast a panoramic scan per standpoint."""

from __future__ import annotations

import argparse
from typing import Any

from planner.cli.commands._common import add_site_args, finite_float


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``simulate`` subcommand."""
    from planner.rehearsal.scanner import ScannerModel

    d = ScannerModel()
    p = subparsers.add_parser(
        "simulate",
        help="rehearse a plan: simulated panoramic scans of the extruded site",
        description=(
            "Extrude the site to 3D (buildings to their heights, obstacles, a ground plane) and "
            "ray-cast a panoramic scan at every standpoint of the plan. Writes DIR/station_<id>"
            ".ply (points in the station's own frame), DIR/poses.json (true poses and "
            "deliberately perturbed initial poses, as odometry would give them) and the scene "
            "as DIR/scene.ply (site CRS) and DIR/scene.glb (local, y-up). Range and incidence "
            "limits default to the plan's parameters (same convention: angle to the normal)."
        ),
    )
    p.add_argument("plan", metavar="PLAN", help="plan.json written by `planner plan`")
    add_site_args(p)
    p.add_argument(
        "--out",
        metavar="DIR",
        required=True,
        help="folder to write the scans to (created; an existing file there is refused)",
    )
    g = p.add_argument_group("scanner model")
    g.add_argument(
        "--angular-step-deg",
        type=finite_float,
        default=d.angular_step_deg,
        metavar="V",
        help=f"angle between rays, deg; default {d.angular_step_deg}",
    )
    g.add_argument(
        "--elevation-min-deg",
        type=finite_float,
        default=d.elevation_min_deg,
        metavar="V",
        help=f"lowest ray above the horizon, deg; default {d.elevation_min_deg}",
    )
    g.add_argument(
        "--elevation-max-deg",
        type=finite_float,
        default=d.elevation_max_deg,
        metavar="V",
        help=f"highest ray, deg; default {d.elevation_max_deg}",
    )
    g.add_argument(
        "--instrument-height-m",
        type=finite_float,
        default=d.instrument_height_m,
        metavar="V",
        help=f"scanner height above ground, m; default {d.instrument_height_m}",
    )
    g.add_argument("--min-range-m", type=finite_float, metavar="V", help="default: the plan's")
    g.add_argument("--max-range-m", type=finite_float, metavar="V", help="default: the plan's")
    g.add_argument(
        "--max-incidence-deg",
        type=finite_float,
        metavar="V",
        help="largest beam-to-normal angle on walls, deg; default: the plan's",
    )
    g.add_argument(
        "--ground-max-incidence-deg",
        type=finite_float,
        default=d.ground_max_incidence_deg,
        metavar="V",
        help=f"the same on the ground; default {d.ground_max_incidence_deg}",
    )
    g.add_argument(
        "--range-noise-mm",
        type=finite_float,
        default=d.range_noise_mm,
        metavar="V",
        help=f"range noise (standard deviation), mm; default {d.range_noise_mm}",
    )
    e = p.add_argument_group("initial-pose error (odometry)")
    e.add_argument(
        "--pose-error-m",
        type=finite_float,
        default=0.3,
        metavar="V",
        help="horizontal error of every initial pose, m; default 0.3",
    )
    e.add_argument(
        "--pose-error-deg",
        type=finite_float,
        default=2.0,
        metavar="V",
        help="heading error of every initial pose, deg; default 2",
    )
    e.add_argument("--seed", type=int, default=0, help="random seed (headings, errors, noise)")
    return p


def run(args: argparse.Namespace) -> int:
    """Simulate the scans and print a per-station summary."""
    from planner._files import check_writable_dir
    from planner.cli.commands._common import max_input_bytes
    from planner.errors import InputFileError
    from planner.params import PlanParameters
    from planner.plan.planfile import read_plan
    from planner.rehearsal.mesh3d import extrude_site
    from planner.rehearsal.scanner import ScannerModel, simulate_scans, write_simulation
    from planner.site import load_site

    check_writable_dir(args.out, what="--out folder")  # before any work
    plan = read_plan(args.plan, max_input_bytes=max_input_bytes(args))
    ids, xy = plan.ids, plan.xy
    if len(ids) == 0:
        raise InputFileError(
            f"The plan {args.plan!r} has no standpoints (solver status {plan.status!r}); nothing "
            "to simulate. Plan the site again, e.g. with a smaller --min-overlap-m."
        )
    params = plan.parameters or PlanParameters()
    scanner = ScannerModel.from_parameters(
        params,
        angular_step_deg=args.angular_step_deg,
        elevation_min_deg=args.elevation_min_deg,
        elevation_max_deg=args.elevation_max_deg,
        instrument_height_m=args.instrument_height_m,
        ground_max_incidence_deg=args.ground_max_incidence_deg,
        range_noise_mm=args.range_noise_mm,
        **{
            k: getattr(args, k)
            for k in ("min_range_m", "max_range_m", "max_incidence_deg")
            if getattr(args, k) is not None
        },
    )
    site = load_site(
        args.site,
        bbox=args.bbox,
        boundary=args.boundary,
        crs=args.crs or plan.crs,
        max_range_m=scanner.max_range_m,
        max_input_bytes=max_input_bytes(args),
        simplify_m=args.simplify_m,
        force=args.force,
    )
    mesh = extrude_site(site, ground_margin_m=scanner.max_range_m)
    sim = simulate_scans(
        mesh,
        xy,
        station_ids=ids,
        scanner=scanner,
        translation_error_m=args.pose_error_m,
        rotation_error_deg=args.pose_error_deg,
        seed=args.seed,
    )
    write_simulation(sim, args.out, mesh=mesh)
    print(
        f"{len(sim.scans)} stations simulated in {args.out} ({site.crs}); scanner "
        f"{scanner.angular_step_deg} deg step, {scanner.n_rays:,} rays per station"
    )
    print("| station | x | y | points |")
    print("|---|---|---|---|")
    for s, (x, y) in zip(sim.scans, xy, strict=True):
        print(f"| {s.station_id} | {x:.2f} | {y:.2f} | {len(s.points):,} |")
    rate = sim.rays_cast / sim.cast_seconds if sim.cast_seconds > 0 else float("nan")
    print(
        f"rays cast: {sim.rays_cast:,} ({rate / 1e6:.1f} M rays/s); simulation {sim.seconds:.2f} s"
    )
    return 0
