"""Benchmark: exact visibility + coverage + overlap, and the speed-up over brute force.

Run: ``.venv/bin/python bench/bench_visibility.py [--reachability-only]``. Prints Markdown
tables. Rows: the campus sample at the paper's parameters; Helsinki 300 m x 300 m (OSM) when
``../shared/data`` is present.

Reachability table: seconds to decide reachability on the continuous free space (free-space
polygon, its parts, the part of every candidate), the whole candidate build, and the wall
left unreachable by the old rule (largest component of the 8-neighbour 1.5 m grid graph) against
the free-space rule, on the samples, Munich Altstadt (Graggenau, 150 m, OSM) and Helsinki 300 m.
The brute-force reference (dense ray sampling with shapely at 1 cm,
:mod:`planner.coverage.reference`) is timed on a random sample of campus candidates and
compared per candidate with the exact kernel.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import scipy.sparse as sp
from _common import DATA, HELSINKI, SAMPLES, helsinki_bbox, table, timed
from scipy.sparse.csgraph import connected_components

from planner.coverage.grid import build_candidates, free_parts, free_space, part_of
from planner.coverage.pieces import build_coverage, cover_problem
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.site.model import load_site


def run_site(name: str, site, params: PlanParameters) -> list:
    cands = build_candidates(site, params)
    compute_visibility(site, cands.xy[:2], params)  # JIT warm-up (cached after first run)
    vis, t_vis = timed(lambda: compute_visibility(site, cands.xy, params), repeat=3)
    cov, t_cov = timed(lambda: build_coverage(site, params, cands, visibility=vis))
    prob, t_ov = timed(lambda: cover_problem(cov, params, n_walls=len(site.walls)))
    return [
        name,
        len(cands),
        len(site.walls),
        len(cov.piece_wall),
        cov.scan.shape[1],
        prob.n_candidates,
        t_vis,
        t_cov,
        t_ov,
        t_vis + t_cov + t_ov,
    ]


def speedup(site, params: PlanParameters, n_sample: int = 12) -> tuple[float, float, float]:
    from planner.coverage.reference import sampled_visibility

    cands = build_candidates(site, params)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(cands), size=n_sample, replace=False)
    _, t_exact = timed(lambda: compute_visibility(site, cands.xy, params), repeat=3)
    per_exact = t_exact / len(cands)
    _, t_brute = timed(
        lambda: [sampled_visibility(site, cands.xy[i], params, step_m=0.01) for i in pick]
    )
    per_brute = t_brute / n_sample
    return per_brute, per_exact, per_brute / per_exact


#: Munich Altstadt, Graggenau (narrow lanes east of Marienplatz), 150 m box centre (WGS84).
MUNICH = DATA / "osm" / "munich_altstadt_valhalla.osm.bz2"
MUNICH_CENTRE = (11.57685, 48.13830)


def box_lonlat(lon: float, lat: float, size_m: float) -> tuple[float, float, float, float]:
    dlat = size_m / 2 / 111_320.0
    dlon = size_m / 2 / (111_320.0 * math.cos(math.radians(lat)))
    return (lon - dlon, lat - dlat, lon + dlon, lat + dlat)


def reachability_row(name: str, site, params: PlanParameters) -> list:
    """Seconds of the free-space reachability and unreachable wall, grid rule vs free space."""
    c, t_build = timed(lambda: build_candidates(site, params))

    def reach() -> np.ndarray:
        parts = free_parts(free_space(site, params.clearance_m))
        return part_of(parts, c.xy)

    _, t_reach = timed(reach, repeat=3)
    n = len(c)
    adj = sp.coo_matrix((np.ones(len(c.edges)), (c.edges[:, 0], c.edges[:, 1])), shape=(n, n))
    comp = connected_components(adj, directed=False)[1]
    old = comp == np.argmax(np.bincount(comp))
    cov = build_coverage(site, params, c)
    groups = np.asarray(cov.scan[np.flatnonzero(old)].sum(axis=0)).ravel() > 0
    scanned = cov.piece_group >= 0
    old_reach = np.zeros(len(cov.piece_group), bool)
    old_reach[scanned] = groups[cov.piece_group[scanned]]
    m = cov.piece_target & (cov.piece_count > 0)
    before = float(cov.piece_length_m[m & ~old_reach].sum())
    return [name, n, t_reach, t_build, cov.wall_length_m, before, cov.unreachable_length_m]


def reachability_table(params: PlanParameters) -> None:
    rows = [
        reachability_row("campus", load_site(SAMPLES / "campus.geojson"), params),
        reachability_row("block sample", load_site(SAMPLES / "block.geojson"), params),
    ]
    if MUNICH.exists():
        site = load_site(MUNICH, bbox=box_lonlat(*MUNICH_CENTRE, 150.0))
        rows.append(reachability_row("Munich Altstadt 150 m (OSM)", site, params))
    if HELSINKI.exists():
        site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
        rows.append(reachability_row("Helsinki 300 m (OSM)", site, params))
    print(table(
        ["site", "candidates", "reachability s", "candidates s (all)", "wall m",
         "unreachable, grid rule m", "unreachable, free space m"],
        rows,
    ))  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reachability-only", action="store_true", help="only the reachability table")
    args = ap.parse_args()
    params = PlanParameters()
    print("\nReachability: continuous free space vs the grid graph\n")
    reachability_table(params)
    if args.reachability_only:
        return
    campus = load_site(SAMPLES / "campus.geojson")
    rows = [run_site("campus (paper parameters)", campus, params)]
    rows.append(run_site("block sample", load_site(SAMPLES / "block.geojson"), params))
    if HELSINKI.exists():
        hel = load_site(HELSINKI, bbox=helsinki_bbox(300.0), max_range_m=params.max_range_m)
        rows.append(run_site("Helsinki 300 m x 300 m (OSM)", hel, params))
    else:
        print(f"(skipping Helsinki: {HELSINKI} not found)")
    print(table(
        ["site", "candidates", "wall edges", "pieces", "merged pieces", "undominated",
         "visibility s", "coverage s", "reduce+overlap s", "total s"],
        rows,
    ))  # fmt: skip
    per_brute, per_exact, ratio = speedup(campus, params)
    print()
    print(table(
        ["campus, per candidate", "brute force (1 cm rays) ms", "exact kernel ms", "speed-up"],
        [["all walls", per_brute * 1e3, per_exact * 1e3, f"{ratio:,.0f}x"]],
    ))  # fmt: skip


if __name__ == "__main__":
    main()
