"""``python -m planner compare CLOUD REFERENCE``: cloud-to-cloud / cloud-to-mesh distances."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``compare`` subcommand."""
    p = subparsers.add_parser(
        "compare",
        help="distances of a cloud to a reference cloud, mesh, site or CityGML/CityJSON model",
        description=(
            "For every point of CLOUD the distance to REFERENCE: a point cloud (nearest point), "
            "a mesh (.ply with faces, .glb, .obj, ...), a site (.geojson/.osm, extruded to 3D) "
            "or a city model (CityGML .gml, CityJSON .json; buildings at --lod). Prints summary "
            "statistics (median, percentiles, share within 0.5/1/2/5/10 cm; per surface kind "
            "for meshes) and writes a histogram PNG like the paper's Figure 8."
        ),
    )
    p.add_argument("cloud", metavar="CLOUD", help="point cloud (.ply .pcd .las .laz .e57 .bin)")
    p.add_argument("reference", metavar="REFERENCE", help="cloud, mesh, site or city model")
    p.add_argument("--crs", help="CRS of CLOUD when its file does not say (e.g. EPSG:28992)")
    p.add_argument(
        "--reference-crs",
        metavar="CRS",
        help="CRS of REFERENCE when its file does not say (sites: working CRS)",
    )
    p.add_argument("--lod", type=int, default=2, help="level of detail of a city model (2)")
    p.add_argument(
        "--max-distance-m",
        type=float,
        metavar="D",
        help="do not count points farther than this (vegetation, cars, ...)",
    )
    p.add_argument("--histogram", metavar="PNG", help="write the histogram (and top view) here")
    p.add_argument(
        "--coloured",
        metavar="FILE",
        help="write CLOUD coloured by distance (red/green/blue + distance fields)",
    )
    p.add_argument("--report", metavar="FILE", help="write the JSON summary here")
    p.add_argument("--json", action="store_true", help="print the JSON summary to stdout")
    return p


def run(args: argparse.Namespace) -> int:
    """Compare and print the statistics."""
    import numpy as np

    from planner._files import dumps_json, write_text
    from planner.cli.commands._common import check_outputs
    from planner.rehearsal.clouds import PointCloud, read_cloud, write_cloud
    from planner.rehearsal.compare import colour_by_distance, compare, histogram_png, load_reference
    from planner.rehearsal.mesh3d import SceneMesh

    check_outputs(args, "histogram", "coloured", "report")  # before any work
    cloud = read_cloud(args.cloud, crs=args.crs)
    ref = load_reference(args.reference, crs=args.reference_crs or cloud.crs, lod=args.lod)
    result = compare(cloud, ref, max_distance_m=args.max_distance_m)
    doc = result.to_json()
    doc["cloud"], doc["reference_file"] = str(args.cloud), str(args.reference)
    text = dumps_json(doc, what="comparison summary")  # strict JSON, checked before writing
    if args.histogram:
        histogram_png(
            result,
            args.histogram,
            xy=cloud.xyz[:, :2],
            title=f"{Path(args.cloud).name} to {Path(args.reference).name}",
        )
    if args.coloured:
        rgb = colour_by_distance(result.distances_m)
        fields = dict(cloud.fields)
        fields.update(
            red=rgb[:, 0],
            green=rgb[:, 1],
            blue=rgb[:, 2],
            distance=np.where(np.isfinite(result.distances_m), result.distances_m, -1.0).astype(
                np.float32
            ),
        )
        write_cloud(args.coloured, PointCloud(cloud.xyz, fields, crs=cloud.crs))
    if args.report:
        write_text(args.report, text, what="--report file")
    if args.json:
        sys.stdout.write(text)
        return 0
    s = result.stats
    kind = "mesh" if isinstance(ref, SceneMesh) else "cloud"
    print(
        f"{len(cloud):,} points of {args.cloud} against the reference {kind} {args.reference}"
        f" ({result.crs or 'CRS unknown'})"
    )
    if args.max_distance_m is not None:
        print(
            f"counted: {s.n:,} within {args.max_distance_m} m "
            f"({len(cloud) - s.n:,} farther, not counted)"
        )
    print("| subset | n | median cm | mean cm | p90 cm | p95 cm | <= 1 cm | <= 2 cm | <= 5 cm |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = [("all", s), *result.stats_by_kind().items()]
    for name, st in rows:
        w = dict(zip(st.thresholds_m, st.fraction_within, strict=True))
        print(
            f"| {name} | {st.n:,} | {st.median_m * 100:.2f} | {st.mean_m * 100:.2f} | "
            f"{st.p90_m * 100:.2f} | {st.p95_m * 100:.2f} | {w.get(0.01, 0) * 100:.1f} % | "
            f"{w.get(0.02, 0) * 100:.1f} % | {w.get(0.05, 0) * 100:.1f} % |"
        )
    if args.histogram:
        print(f"histogram: {args.histogram}")
    return 0
