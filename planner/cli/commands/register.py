"""``python -m planner register DIR --plan PLAN --out registered.ply``: ICP + pose graph."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``register`` subcommand."""
    p = subparsers.add_parser(
        "register",
        help="register station scans along the plan's overlap edges (ICP + pose graph)",
        description=(
            "Pairwise point-to-plane ICP along the plan's overlap edges (from the initial "
            "poses in DIR/poses.json; FPFH + RANSAC and an exhaustive levelled search where a "
            "pose is missing), then a pose graph over all working edges. Reports per edge the "
            "fitness, inlier RMSE and how well the shared geometry constrains the alignment "
            "(smallest eigenvalues, weak sliding direction), and per station the final pose "
            "error when the true pose is known. Stations without a working edge to the "
            "network are reported and left out of the cloud. Exit code 1 when some station "
            "could not be registered."
        ),
    )
    p.add_argument("scans", metavar="DIR", help="folder of station scans (e.g. from `simulate`)")
    p.add_argument(
        "--plan",
        metavar="PLAN",
        help="plan.json whose overlap_edges to register along (default: all pairs)",
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        required=True,
        help="registered cloud (.ply .pcd .las .laz .e57), with a 'station' field",
    )
    p.add_argument(
        "--report", metavar="FILE", help="JSON report (default: next to --out, suffix .report.json)"
    )
    p.add_argument(
        "--voxel-m",
        type=float,
        metavar="V",
        help="finest ICP voxel, m (default 0.1; the schedule scales with it)",
    )
    p.add_argument(
        "--no-initial-poses",
        action="store_true",
        help="ignore the initial poses (global initialisation for every edge)",
    )
    p.add_argument("--anchor", type=int, metavar="ID", help="station held fixed (default: auto)")
    p.add_argument(
        "--anchor-pose",
        choices=("auto", "true", "initial"),
        default="auto",
        help="place the anchor at its true pose (known for simulated scans: like "
        "georeferencing with targets) or its initial pose; auto = true if known",
    )
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    return p


def run(args: argparse.Namespace) -> int:
    """Register, write the cloud and the report, print tables."""
    import itertools

    from planner.errors import SiteFileError
    from planner.plan.planfile import read_plan
    from planner.rehearsal.clouds import write_cloud
    from planner.rehearsal.registration import (
        RegistrationOptions,
        edges_from_plan,
        load_scan_dir,
        register_scans,
        registered_cloud,
        write_report,
    )

    scans = load_scan_dir(args.scans, use_initial_poses=not args.no_initial_poses)
    if args.plan:
        plan = read_plan(args.plan)
        edges, overlap = edges_from_plan(plan)
        have = set(scans.station_ids.tolist())
        missing = sorted({int(x) for x in edges.ravel()} - have)
        if missing:
            raise SiteFileError(
                f"The plan's overlap edges name stations {missing} that have no scan in "
                f"{args.scans!r} (scans: {sorted(have)})."
            )
    else:
        edges = np.array(
            list(itertools.combinations(scans.station_ids.tolist(), 2)), dtype=np.int64
        ).reshape(-1, 2)
        overlap = None
        print("no --plan: trying every pair of stations", file=sys.stderr)
    opts = RegistrationOptions()
    if args.voxel_m is not None:
        if not args.voxel_m > 0:
            raise SiteFileError(f"--voxel-m must be > 0, got {args.voxel_m}.")
        f = args.voxel_m / opts.voxel_m
        opts = RegistrationOptions(levels=tuple((v * f, d * f) for v, d in opts.levels))
    anchor_pose = args.anchor_pose
    if anchor_pose == "auto":
        idx = 0 if args.anchor is None else int(np.flatnonzero(scans.station_ids == args.anchor)[0])
        anchor_pose = "true" if scans.has_true.all() or scans.has_true[idx] else "initial"
    result = register_scans(
        scans,
        edges,
        overlap_m=overlap,
        anchor_id=args.anchor,
        anchor_pose=anchor_pose,
        options=opts,
    )
    cloud = registered_cloud(scans, result)
    write_cloud(args.out, cloud)
    report_path = Path(args.report) if args.report else Path(args.out).with_suffix(".report.json")
    write_report(report_path, result)
    if args.json:
        import json

        json.dump(result.to_json(), sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(summary(result, anchor_pose))
        print(f"wrote {args.out} ({len(cloud):,} points) and {report_path}")
    return 0 if result.registrable else 1


def summary(result: Any, anchor_pose: str) -> str:
    """Markdown tables of the edges and stations, then the messages."""
    e, s = result.edges, result.stations
    lines = [
        f"anchor: station {result.anchor_id} (placed at its {anchor_pose} pose); "
        f"{result.seconds:.1f} s",
        "",
        "| edge | overlap m | init | status | fitness | RMSE mm | min eig (t) | horiz. spread "
        "| weak slide (world) | graph residual mm |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for j in range(len(e)):
        d = e.weak_translation_world[j]
        lines.append(
            f"| {e.a[j]}-{e.b[j]} | {e.overlap_m[j]:.1f} | {e.init[j]} | {e.status[j]} | "
            f"{e.fitness[j]:.3f} | {e.inlier_rmse_m[j] * 1000:.2f} | "
            f"{e.translation_eigenvalues[j, 0]:.4f} | {e.horizontal_eigenvalues[j, 0]:.4f} | "
            f"({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) | {e.graph_residual_m[j] * 1000:.2f} |"
        )
    lines += [
        "",
        "| station | registered | points | error mm | error deg | initial error m / deg |",
        "|---|---|---|---|---|---|",
    ]
    for i in range(len(s.station_id)):
        lines.append(
            f"| {s.station_id[i]} | {'yes' if s.registered[i] else 'NO'} | {s.n_points[i]:,} | "
            f"{s.error_m[i] * 1000:.2f} | {s.error_deg[i]:.4f} | "
            f"{s.initial_error_m[i]:.3f} / {s.initial_error_deg[i]:.2f} |"
        )
    if result.messages:
        lines.append("")
        lines += [f"- {m}" for m in result.messages]
    return "\n".join(lines)
