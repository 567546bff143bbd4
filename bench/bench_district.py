"""Benchmark of district planning (``planner.district``): tiled on Dask vs untiled.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python bench/bench_district.py
[--sizes 300] [--workers 1,2] [--min-overlap-m 0] [--untiled] [--time-limit-s 120]``.
Prints a Markdown table.

Sites are square cuts (side ``--sizes`` metres) of ``../shared/data/osm/
helsinki_centre_complete.osm.bz2`` around Kamppi/Kluuvi (``bench/_common.py``), optionally of
``munich_altstadt_valhalla.osm.bz2`` (``--munich``, around Marienplatz). Parameters are the
paper's (grid 1.5 m, range 1-50 m, incidence 70 degrees) with ``--min-overlap-m`` (0: no
connectivity, the plain cover, which is what the 300 m Helsinki box can be solved to optimality
with; the paper's 50 m is infeasible there).

Columns: candidates (global grid), target walls, tiles and tile size, workers, standpoints,
global bound, gap, covered share and connectivity of the re-checked plan; seconds: to the first
complete plan (grid + tiles; without connectivity the union of the tile plans is already a
complete cover, with it the seam repair is included), to the final plan (wall clock), of the
seam windows (on Dask) / seam repair, of the serial stitch (union, prune, re-check on the whole
site); the sum and the largest of the tile seconds; the peak RSS of the busiest worker (MiB).
Every tiled run uses no cache (``use_cache=False``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from _common import DATA, HELSINKI, helsinki_bbox, table

from planner.district import DistrictOptions, plan_district
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import load_site

MUNICH = DATA / "osm" / "munich_altstadt_valhalla.osm.bz2"
HEADERS = (
    "site", "run", "candidates", "walls", "tiles", "workers", "standpoints", "bound", "gap %",
    "covered %", "connected", "first plan s", "final s", "seams s", "stitch s", "sum tile s",
    "max tile s", "peak RSS MiB",
)  # fmt: skip


def bbox_around(lon: float, lat: float, size_m: float) -> tuple[float, float, float, float]:
    dlat = size_m / 2 / 111_320.0
    dlon = size_m / 2 / (111_320.0 * math.cos(math.radians(lat)))
    return (lon - dlon, lat - dlat, lon + dlon, lat + dlat)


def _progress(message: str, fraction: float | None = None) -> None:
    print("  ..", message, file=sys.stderr, flush=True)


def run_tiled(name, site, params, tiles, workers, time_limit_s):
    t = time.perf_counter()
    opts = DistrictOptions(
        tiles=tiles, n_workers=workers, use_cache=False, route=False, time_limit_s=time_limit_s
    )
    plan = plan_district(site, params, opts, progress=_progress)
    wall = time.perf_counter() - t
    s = plan["solver"]
    tl = s["tiles"]
    tm = plan["timings_s"]
    windows = tm.get("seams", 0.0)
    first = tm["candidates"] + tm["tiling"] + tm["tiles"] + (windows if params.connectivity else 0)
    return [
        name, f"tiled {s['tile_size_m']:g} m", s["candidates"],
        int(sum(x["walls"] for x in tl)), len(tl), workers, len(plan["standpoints"]),
        s["bound"], round(100 * s["gap"], 1), plan["coverage"]["coverage_pct"],
        plan["network"]["connected"], round(first, 1), round(wall, 1), round(windows, 1),
        round(tm["stitch"], 2),
        round(sum(x["seconds"] for x in tl), 1), round(max(x["seconds"] for x in tl), 1),
        max(x["peak_rss_mb"] for x in tl),
    ]  # fmt: skip


def run_untiled(name, site, params, time_limit_s):
    t = time.perf_counter()
    res = make_plan(site, params, route=False, time_limit_s=time_limit_s, force=True)
    wall = time.perf_counter() - t
    p, s = res.plan, res.plan["solver"]
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return [
        name, "untiled", len(res.prepared.candidates), int(site.walls.target.sum()), 1, 1,
        len(p["standpoints"]), s["bound"], None if s["gap"] is None else round(100 * s["gap"], 1),
        p["coverage"]["coverage_pct"], p["network"]["connected"], round(wall, 1), round(wall, 1),
        "", "", "", "",
        round(rss, 1),
    ]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="300", help="cut sides in metres, comma separated")
    ap.add_argument("--munich", action="store_true", help="also cut Munich's Altstadt")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--tiles", default="auto")
    ap.add_argument("--min-overlap-m", type=float, default=0.0)
    ap.add_argument("--untiled", action="store_true", help="also plan untiled (slow)")
    ap.add_argument("--time-limit-s", type=float, default=120.0)
    args = ap.parse_args()
    if not HELSINKI.exists():
        raise SystemExit(f"real data not available: {HELSINKI}")
    conn = args.min_overlap_m > 0
    params = PlanParameters(min_overlap_m=args.min_overlap_m or 50.0, connectivity=conn)
    tiles = args.tiles if args.tiles == "auto" else float(args.tiles)
    sites = []
    for size in (float(v) for v in args.sizes.split(",")):
        sites.append((f"Helsinki {size:g} m", HELSINKI, helsinki_bbox(size)))
        if args.munich:
            sites.append((f"Munich {size:g} m", MUNICH, bbox_around(11.5755, 48.1374, size)))
    rows = []
    print(f"load before: {os.getloadavg()}", file=sys.stderr)
    for name, path, bbox in sites:
        site = load_site(path, bbox=bbox, max_range_m=params.max_range_m)
        for w in (int(v) for v in args.workers.split(",")):
            rows.append(run_tiled(name, site, params, tiles, w, args.time_limit_s))
            print(table(HEADERS, rows[-1:]), file=sys.stderr)
        if args.untiled:
            rows.append(run_untiled(name, site, params, args.time_limit_s))
    print(f"load after: {os.getloadavg()}", file=sys.stderr)
    overlap = f"min overlap {args.min_overlap_m:g} m" if conn else "no connectivity"
    print(f"Parameters: paper's, {overlap}; time limit {args.time_limit_s:g} s per tile.\n")
    print(table(HEADERS, rows))


if __name__ == "__main__":
    main()
