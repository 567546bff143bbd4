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
            "(smallest translation and rotation eigenvalues, weak sliding direction). Per "
            "station a status: registered, weakly constrained (predicted uncertainty above "
            "the tolerance), inconsistent (a loop, the model or -- in simulation -- the true "
            "pose contradicts it) or not registered (no working edge to the network; left out "
            "of the cloud). Exit code 1 unless every station is registered."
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
    p.add_argument(
        "--model",
        metavar="SITE",
        help="site file (GeoJSON/OSM, extruded) or reference cloud to check each station's "
        "distances against (p50/p95; inconsistent above --model-tolerance-m)",
    )
    p.add_argument(
        "--model-tolerance-m",
        type=float,
        metavar="M",
        help="largest allowed p95 distance of a station's points to --model, m (default 0.05)",
    )
    p.add_argument("--json", action="store_true", help="print the JSON report to stdout")
    return p


def run(args: argparse.Namespace) -> int:
    """Register, write the cloud and the report, print tables."""
    import dataclasses
    import itertools

    from planner._files import check_writable, dumps_json, nonfinite_to_null, write_text
    from planner.errors import InputFileError
    from planner.plan.planfile import read_plan
    from planner.rehearsal.clouds import write_cloud
    from planner.rehearsal.registration import (
        RegistrationOptions,
        load_scan_dir,
        register_scans,
        registered_cloud,
    )

    report_path = Path(args.report) if args.report else Path(args.out).with_suffix(".report.json")
    check_writable(args.out, what="--out cloud")  # before any work
    check_writable(report_path, what="report file")
    plan = read_plan(args.plan) if args.plan else None  # cheap checks first
    scans = load_scan_dir(args.scans, use_initial_poses=not args.no_initial_poses)
    if plan is not None:
        edges, overlap = plan.edge_ids(), np.array(plan.overlap_m)
        have = set(scans.station_ids.tolist())
        missing = sorted({int(x) for x in edges.ravel()} - have)
        if missing:
            raise InputFileError(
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
            raise InputFileError(f"--voxel-m must be > 0, got {args.voxel_m}.")
        f = args.voxel_m / opts.voxel_m
        opts = RegistrationOptions(levels=tuple((v * f, d * f) for v, d in opts.levels))
    if args.model_tolerance_m is not None:
        opts = dataclasses.replace(opts, model_tolerance_m=args.model_tolerance_m)
    model = _load_model(args.model) if args.model else None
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
        model=model,
        options=opts,
    )
    cloud = registered_cloud(scans, result)
    # Strict JSON, built before writing; NaN ("not known") is written as null (README).
    report_text = dumps_json(nonfinite_to_null(result.to_json()), what="registration report")
    write_cloud(args.out, cloud)
    write_text(report_path, report_text, what="report file")
    if args.json:
        sys.stdout.write(report_text)
    else:
        print(summary(result, anchor_pose))
        print(f"wrote {args.out} ({len(cloud):,} points) and {report_path}")
    return 0 if result.registrable else 1


def _load_model(path: str) -> Any:
    """A site file (extruded) or a reference point cloud, by suffix."""
    from planner.rehearsal.clouds import CLOUD_SUFFIXES, read_cloud

    if Path(path).suffix.lower() in CLOUD_SUFFIXES:
        return read_cloud(path)
    from planner.rehearsal.mesh3d import extrude_site
    from planner.site.model import load_site

    return extrude_site(load_site(path))


def summary(result: Any, anchor_pose: str) -> str:
    """Markdown tables of the edges and stations (the library's per-station table), then the
    messages."""
    from planner.rehearsal.registration.report import station_markdown

    e = result.edges
    lines = [
        f"anchor: station {result.anchor_id} (placed at its {anchor_pose} pose); "
        f"{result.seconds:.1f} s",
        "",
        "| edge | overlap m | init | status | fitness | RMSE mm | min eig (t) | min eig (r) "
        "| horiz. spread | weak slide (world) | graph residual mm |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for j in range(len(e)):
        d = e.weak_translation_world[j]
        lines.append(
            f"| {e.a[j]}-{e.b[j]} | {e.overlap_m[j]:.1f} | {e.init[j]} | {e.status[j]} | "
            f"{e.fitness[j]:.3f} | {e.inlier_rmse_m[j] * 1000:.2f} | "
            f"{e.translation_eigenvalues[j, 0]:.4f} | {e.rotation_eigenvalues[j, 0]:.4f} | "
            f"{e.horizontal_eigenvalues[j, 0]:.4f} | "
            f"({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) | {e.graph_residual_m[j] * 1000:.2f} |"
        )
    lines += ["", result.headline, "", station_markdown(result)]
    if result.messages:
        lines.append("")
        lines += [f"- {m}" for m in result.messages]
    return "\n".join(lines)
