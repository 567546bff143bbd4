"""Benchmark of district planning (``planner.district``): tiled on Dask vs untiled.

Run from the repository root: ``PYTHONPATH=. .venv/bin/python bench/bench_district.py
[--sizes 300] [--workers 1,2] [--min-overlap-m 0] [--registrability length] [--untiled]
[--time-limit-s 120]``.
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
site); the sum and the largest of the tile seconds; an estimate for 16 workers from this run's
parts (grid + tiling + LPT schedule of the tile seconds + LPT schedule of each seam-window round
+ stitch); the peak RSS of the busiest worker while running a tile and of the driver process
during the run (Linux ``VmHWM``, MiB: the largest of ``solver.driver_peak_mb``, the driver's
peak per phase) and the phase it was reached in; the load average (1/5/15 min) before and
after. A line per run on stderr lists the driver's peak and end-of-phase RSS per phase.
``--whole`` plans the whole extracts (Helsinki; Munich with ``--munich``).
Every tiled run uses no cache (``use_cache=False``) unless ``--cache-dir DIR`` is given (the tile
cache there is read and written: a second run re-solves only the seam windows). After each
tiled run a line on the seam windows goes to stderr (windows by status, improved, standpoints
saved, the sum of the window task seconds, ``timings_s.seams_*``: the driver's cut, the Dask
solves, the acceptance); ``--log-out FILE`` appends the run's ``timings_s`` and
``solver.seam_windows`` to FILE (JSON lines).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from _common import DATA, HELSINKI, helsinki_bbox, table

from planner.district import DistrictOptions, plan_district
from planner.district.task import peak_rss_mb, reset_peak_rss
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import load_site

MUNICH = DATA / "osm" / "munich_altstadt_valhalla.osm.bz2"
HEADERS = (
    "site", "run", "candidates", "walls", "tiles", "workers", "standpoints", "bound", "gap %",
    "covered %", "connected", "first plan s", "final s", "seams s", "stitch s", "sum tile s",
    "max tile s", "16-worker est s", "worker peak MiB", "driver peak MiB", "driver peak phase",
    "load",
)  # fmt: skip


def lpt(seconds: list[float], workers: int) -> float:
    """Makespan of the longest-processing-time-first schedule of ``seconds`` on ``workers``."""
    load = [0.0] * workers
    for s in sorted(seconds, reverse=True):
        load[load.index(min(load))] += s
    return max(load) if seconds else 0.0


def estimate(plan: dict, workers: int) -> float:
    """Wall clock on ``workers`` workers from this run's measured parts: grid + tiling (driver),
    the tiles scheduled LPT, each seam-window round scheduled LPT (rounds run one after the
    other), the serial stitch."""
    tm, s = plan["timings_s"], plan["solver"]
    rounds: dict[int, list[float]] = {}
    for w in s.get("seam_windows", []):
        rounds.setdefault(w["round"], []).append(w["seconds"])
    windows = sum(lpt(v, workers) for v in rounds.values())
    tiles = lpt([t["seconds"] for t in s["tiles"]], workers)
    return tm["candidates"] + tm["tiling"] + tiles + windows + tm["stitch"]


def window_summary(plan: dict) -> str:
    """One line on the seam windows: counts by status, improved, seconds by part."""
    log = plan["solver"].get("seam_windows", [])
    tm = plan["timings_s"]
    status: dict[str, int] = {}
    for w in log:
        status[w["status"]] = status.get(w["status"], 0) + 1
    improved = sum(w["after"] < w["before"] for w in log)
    saved = sum(w["before"] - w["after"] for w in log)
    solve = sum(w["seconds"] for w in log)
    parts = ", ".join(f"{k} {tm[k]:.1f} s" for k in tm if k.startswith("seams"))
    return (
        f"seam windows: {len(log)} logged {status}, {improved} improved, {saved} saved; "
        f"sum of window solve seconds {solve:.1f}; {parts}; tiles cached "
        f"{plan['solver']['tiles_cached']}"
    )


def bound_summary(plan: dict) -> str:
    """One line on the global bound: both bounds, the tile LPs' seconds and result sizes."""
    s = plan["solver"]
    tl = s["tiles"]
    sec = [t["lp_seconds"] or 0.0 for t in tl]
    size = [t["dual_bytes"] or 0 for t in tl]
    return (
        f"bound: {s['bound']:g} ({s['bound_method']}); disjoint tiles {s['disjoint_bound']}, "
        f"LP duals {s['lp_bound']} ({s['lp_method']}: sum {s['lp_value']}; scaled "
        f"{s['lp_scaled']}; unscaled sum of the tile LPs {s['lp_naive']}; driver "
        f"{s['lp_seconds']} s); tile LP + touchers seconds sum {sum(sec):.1f} max {max(sec):.2f}; "
        f"dual result bytes sum {sum(size):,} max {max(size):,}"
    )


def driver_summary(plan: dict) -> str:
    """The driver's peak and end-of-phase RSS per phase (``solver.driver_peak_mb`` /
    ``driver_rss_mb``), e.g. ``candidates 732/548, tiles 610/560``."""
    s = plan["solver"]
    peak, rss = s.get("driver_peak_mb", {}), s.get("driver_rss_mb", {})
    return ", ".join(f"{k} {peak[k]:.0f}/{rss.get(k, 0.0):.0f}" for k in peak) or "not measured"


def _load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def bbox_around(lon: float, lat: float, size_m: float) -> tuple[float, float, float, float]:
    dlat = size_m / 2 / 111_320.0
    dlon = size_m / 2 / (111_320.0 * math.cos(math.radians(lat)))
    return (lon - dlon, lat - dlat, lon + dlon, lat + dlat)


def _progress(message: str, fraction: float | None = None) -> None:
    print("  ..", message, file=sys.stderr, flush=True)


def run_tiled(
    name, site, params, tiles, workers, time_limit_s, seam_windows=True, cache_dir=None,
    log_out=None,
):  # fmt: skip
    load0 = _load()
    reset_peak_rss()
    t = time.perf_counter()
    opts = DistrictOptions(
        tiles=tiles, n_workers=workers, use_cache=cache_dir is not None, cache_dir=cache_dir,
        route=False, time_limit_s=time_limit_s, seam_windows=seam_windows,
    )  # fmt: skip
    plan = plan_district(site, params, opts, progress=_progress)
    wall = time.perf_counter() - t
    s = plan["solver"]
    phases = s.get("driver_peak_mb", {})
    # plan_district resets VmHWM at its phase boundaries: the run's peak is the largest phase's
    driver = max(phases.values()) if phases else peak_rss_mb()
    top = max(phases, key=phases.__getitem__) if phases else ""
    print(window_summary(plan), file=sys.stderr)
    print(bound_summary(plan), file=sys.stderr)
    print(f"driver peak / RSS at the end per phase, MiB: {driver_summary(plan)}", file=sys.stderr)
    if log_out:
        with open(log_out, "a") as f:
            f.write(json.dumps({"site": name, "workers": workers, "timings_s": plan["timings_s"],
                                "seam_windows": s.get("seam_windows", []),
                                "driver_peak_mb": phases,
                                "driver_rss_mb": s.get("driver_rss_mb", {})}) + "\n")  # fmt: skip
    tl = s["tiles"]
    tm = plan["timings_s"]
    repair = tm.get("seam_repair", 0.0)
    windows = tm.get("seams", 0.0)
    first = tm["candidates"] + tm["tiling"] + tm["tiles"] + repair
    return [
        name, f"tiled {s['tile_size_m']:g} m", s["candidates"],
        int(sum(x["walls"] for x in tl)), len(tl), workers, len(plan["standpoints"]),
        s["bound"], round(100 * s["gap"], 1), plan["coverage"]["coverage_pct"],
        plan["network"]["connected"], round(first, 1), round(wall, 1), round(windows, 1),
        round(tm["stitch"], 2),
        round(sum(x["seconds"] for x in tl), 1), round(max(x["seconds"] for x in tl), 1),
        round(estimate(plan, 16), 1), max(x["peak_rss_mb"] for x in tl), round(driver), top,
        f"{load0} -> {_load()}",
    ]  # fmt: skip


def run_untiled(name, site, params, time_limit_s):
    load0 = _load()
    reset_peak_rss()
    t = time.perf_counter()
    res = make_plan(site, params, route=False, time_limit_s=time_limit_s, force=True)
    wall = time.perf_counter() - t
    p, s = res.plan, res.plan["solver"]
    rss = peak_rss_mb()
    return [
        name, "untiled", len(res.prepared.candidates), int(site.walls.target.sum()), 1, 1,
        len(p["standpoints"]), s["bound"], None if s["gap"] is None else round(100 * s["gap"], 1),
        p["coverage"]["coverage_pct"], p["network"]["connected"], round(wall, 1), round(wall, 1),
        "", "", "", "", "", "", round(rss), "", f"{load0} -> {_load()}",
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
    ap.add_argument("--whole", action="store_true", help="the whole extracts instead of cuts")
    ap.add_argument("--no-seam-windows", action="store_true")
    ap.add_argument(
        "--log-out",
        default=None,
        help="append each run's timings and seam-window log here (JSON lines)",
    )
    ap.add_argument("--cache-dir", default=None,
                    help="read/write the tile cache here (default: no cache)")  # fmt: skip
    ap.add_argument("--no-helsinki", action="store_true", help="only Munich (with --munich)")
    ap.add_argument("--registrability", choices=("length", "geometry"), default="length",
                    help="edge rule with connectivity (geometry: pose, ground)")  # fmt: skip
    args = ap.parse_args()
    if not HELSINKI.exists():
        raise SystemExit(f"real data not available: {HELSINKI}")
    conn = args.min_overlap_m > 0
    params = PlanParameters(
        min_overlap_m=args.min_overlap_m or 50.0, connectivity=conn,
        registrability=args.registrability,
    )  # fmt: skip
    tiles = args.tiles if args.tiles == "auto" else float(args.tiles)
    sites = []
    if args.whole:
        if not args.no_helsinki:
            sites.append(("Helsinki whole", HELSINKI, None))
        if args.munich:
            sites.append(("Munich whole", MUNICH, None))
    for size in (float(v) for v in ([] if args.whole else args.sizes.split(","))):
        if not args.no_helsinki:
            sites.append((f"Helsinki {size:g} m", HELSINKI, helsinki_bbox(size)))
        if args.munich:
            sites.append((f"Munich {size:g} m", MUNICH, bbox_around(11.5755, 48.1374, size)))
    rows = []
    print(f"load before: {os.getloadavg()}", file=sys.stderr)
    for name, path, bbox in sites:
        site = load_site(path, bbox=bbox, max_range_m=params.max_range_m)
        for w in (int(v) for v in args.workers.split(",")):
            rows.append(
                run_tiled(
                    name,
                    site,
                    params,
                    tiles,
                    w,
                    args.time_limit_s,
                    not args.no_seam_windows,
                    args.cache_dir,
                    args.log_out,
                )
            )
            print(table(HEADERS, rows[-1:]), file=sys.stderr)
        if args.untiled:
            rows.append(run_untiled(name, site, params, args.time_limit_s))
    print(f"load after: {os.getloadavg()}", file=sys.stderr)
    overlap = f"min overlap {args.min_overlap_m:g} m" if conn else "no connectivity"
    if conn:
        overlap += f", registrability {args.registrability}"
    print(f"Parameters: paper's, {overlap}; time limit {args.time_limit_s:g} s per tile.\n")
    print(table(HEADERS, rows))


if __name__ == "__main__":
    main()
