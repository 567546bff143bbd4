"""Benchmark of the standpoint network: presolve, greedy baseline, both connectivity models.

Run from the repository root: ``.venv/bin/python bench/bench_network.py [--sites campus,block,
helsinki] [--time-limit-s 120]``. Prints a Markdown table (about 15 minutes for every row).

Rows: the campus sample with the paper's parameters (grid 1.5 m, range 1-50 m, incidence 70
degrees, min overlap 50 m); the block sample; Helsinki 300 m x 300 m (OSM, when
``../shared/data`` is present). Where the paper's 50 m cannot be connected (the planner says so
and reports the largest connectable overlap), the site is also run at a connectable
``min_overlap_m`` (the largest multiple of 5 m below it) and without connectivity.

Columns: candidates and pieces before/after presolve, greedy count, MILP count, proven lower
bound, the plain cover's bound on the reduced problem, gap, seconds to the first connected
plan, and seconds for each connectivity model (``solve``: :func:`solve_network` alone;
``e2e``: plus the geometry, i.e. grid, exact visibility and pieces).

``--overlaps 30,34`` runs the given ``min_overlap_m`` values instead (issue 10's rows).
``--excess-cut none|bound|model|auto`` sets ``NetworkOptions.excess_cut`` (the excess-length
inequality (12); default ``auto``) for before/after comparisons; the ``excess LB`` column is
its instant bound. ``--no-exact-search`` turns off the exact small-k search (stage 3a of
:mod:`planner.network.milp`) to compare with SCIP's proofs.

Targets: campus solved to proven optimality in <= 20 s; block 30 m gap <= 5 % in 120 s;
Helsinki 300 m gap <= 10 % in 300 s; a first plan in <= 5 s; the MILP never uses more
standpoints than greedy (checked: the script fails otherwise).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

from _common import HELSINKI, SAMPLES, helsinki_bbox, table

from planner.coverage.pieces import cover_problem
from planner.network.milp import (
    CONNECTIVITY_MODELS,
    EXCESS_CUTS,
    NetworkOptions,
    NetworkProgress,
    NetworkResult,
    solve_network,
)
from planner.network.problem import CoverProblem
from planner.params import PlanParameters
from planner.pipeline import prepare
from planner.site.model import Site, load_site

HEADERS = (
    "site", "min overlap", "cands before/after", "pieces before/after", "greedy", "model",
    "status", "MILP", "bound", "excess LB", "cover LB", "gap %", "first plan s", "solve s", "e2e s",
    "max conn. overlap",
)  # fmt: skip


def load(name: str) -> Site | None:
    if name == "helsinki":
        if not HELSINKI.exists():
            return None
        site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
        if len(site.buildings) == 0:
            raise SystemExit("The Helsinki cut has no buildings: check the bbox.")
        return site
    return load_site(SAMPLES / f"{name}.geojson")


def _print_progress(p: NetworkProgress) -> None:
    if p.chosen is not None or p.stage in ("cover bound", "done"):
        print(
            f"    {p.seconds:8.1f} s {p.stage:11s} plan {p.objective} bound {p.bound:g}",
            file=sys.stderr,
            flush=True,
        )


#: ``NetworkOptions.excess_cut`` for every row (``--excess-cut``).
EXCESS_CUT = ["auto"]
#: ``NetworkOptions.exact_search`` for every row (``--no-exact-search``).
EXACT_SEARCH = [True]


def solve(
    problem: CoverProblem, model: str, time_limit_s: float, seed: int, verbose: bool = False
) -> NetworkResult:
    conn = model != "cover"
    opts = NetworkOptions(
        connectivity=conn,
        connectivity_model=model if conn else "cuts",
        time_limit_s=time_limit_s,
        seed=seed,
        excess_cut=EXCESS_CUT[0],
        exact_search=EXACT_SEARCH[0],
        on_progress=_print_progress if verbose else None,
    )
    res = solve_network(problem, opts)
    print(
        f"  {model:5s} overlap {problem.min_overlap_m:g}: {res.status} {res.objective} "
        f"({res.seconds:.1f} s)",
        file=sys.stderr,
        flush=True,
    )
    if verbose and res.objective is not None:
        print(f"  plan rows: {res.chosen.tolist()}", file=sys.stderr, flush=True)
    return res


def row(name: str, label: str, model: str, res: NetworkResult, geometry_s: float) -> list:
    size = res.model_size
    gap = "-" if res.objective is None else f"{100 * res.gap:.1f}"
    lstar = res.max_connectable_overlap_m
    return [
        name,
        label,
        f"{size.get('candidates_before')} / {size.get('candidates_after', '-')}",
        f"{size.get('pieces_before')} / {size.get('pieces_after', '-')}",
        "-" if res.greedy_count is None else res.greedy_count,
        model,
        res.status,
        "-" if res.objective is None else res.objective,
        "-" if math.isinf(res.bound) else f"{res.bound:.0f}",
        size.get("excess_bound", "-"),
        size.get("cover_bound", "-"),
        gap,
        size.get("first_plan_s", "-"),
        round(res.seconds, 1),
        round(res.seconds + geometry_s, 1),
        "-" if lstar is None else f"{lstar:.2f}",
    ]


def run_site(
    name: str,
    models: list[str],
    time_limit_s: float,
    seed: int,
    overlaps: list[float],
    verbose: bool = False,
) -> list[list]:
    site = load(name)
    if site is None:
        print(f"{name}: ../shared/data not available, skipped", file=sys.stderr)
        return []
    params = PlanParameters()  # the paper's parameters
    t = time.perf_counter()
    prep = prepare(site, params)
    problem = cover_problem(prep.coverage, params, n_walls=len(site.walls))
    geometry_s = time.perf_counter() - t
    print(f"{name}: geometry {geometry_s:.1f} s", file=sys.stderr, flush=True)
    out = []
    if overlaps:  # explicit min_overlap_m values instead of the paper's and a connectable one
        for ov in overlaps:
            at = dataclasses.replace(problem, min_overlap_m=ov)
            for model in models:
                res = solve(at, model, time_limit_s, seed, verbose)
                out.append(row(name, f"{ov:g}", model, res, geometry_s))
        return out
    first = None
    for model in models:
        res = solve(problem, model, time_limit_s, seed)
        out.append(row(name, f"{params.min_overlap_m:g} (paper)", model, res, geometry_s))
        first = first or res
        if res.status == "infeasible":
            break  # the same analysis for both models
    lstar = first.max_connectable_overlap_m if first else None
    if first and first.status == "infeasible" and lstar is not None and lstar >= 5.0:
        connectable = 5.0 * math.floor(lstar / 5.0)
        lower = dataclasses.replace(problem, min_overlap_m=connectable)
        for model in models:
            res = solve(lower, model, time_limit_s, seed)
            out.append(row(name, f"{connectable:g}", model, res, geometry_s))
    res = solve(problem, "cover", time_limit_s, seed)
    out.append(row(name, "none (no connectivity)", "cover", res, geometry_s))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Benchmark of the standpoint network MILP.")
    ap.add_argument("--sites", default="campus,block,helsinki")
    ap.add_argument("--models", default=",".join(CONNECTIVITY_MODELS))
    ap.add_argument("--time-limit-s", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--overlaps", default="", help="comma-separated min_overlap_m values (default: paper's)"
    )
    ap.add_argument(
        "--verbose", action="store_true", help="print every better plan/bound and the plan rows"
    )
    ap.add_argument(
        "--excess-cut",
        default="auto",
        choices=EXCESS_CUTS,
        help="use of the excess-length inequality (12) (NetworkOptions.excess_cut)",
    )
    ap.add_argument(
        "--no-exact-search",
        action="store_true",
        help="leave every proof to the MILP (NetworkOptions.exact_search=False)",
    )
    args = ap.parse_args(argv)
    EXCESS_CUT[0] = args.excess_cut
    EXACT_SEARCH[0] = not args.no_exact_search
    rows: list[list] = []
    for name in args.sites.split(","):
        overlaps = [float(v) for v in args.overlaps.split(",") if v]
        rows += run_site(
            name, args.models.split(","), args.time_limit_s, args.seed, overlaps, args.verbose
        )
    print(table(HEADERS, rows))
    worse = [r for r in rows if isinstance(r[7], int) and isinstance(r[4], int) and r[7] > r[4]]
    if worse:
        print(f"MILP uses more standpoints than greedy: {worse}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
