"""Measurement of the partition lower bound (:mod:`planner.network.partition`) on real sites.

Run from the repository root: ``.venv/bin/python bench/bench_partition.py --site block
--overlap 30 --parts 2,3,4,6 --methods kmeans,bisection,spectral --part-time-s 60``.

The problem is built as :mod:`bench_network` builds it (the paper's parameters) and pickled
under ``--cache`` (default ``/tmp``) on first use; it is presolved with connectivity, the warm
start gives the incumbent (hints and per-part upper bounds), and each partition's bound is
printed with its parts (candidates, owned targets, boundary nodes, bound, incumbent's share,
optimal, seconds) next to the plain-cover bound of the same reduced problem.
``--coupled-time-s S`` also solves the coupled variant (one MILP, S seconds) for each
partition, ``--baseline-time-s S`` the connected MILP of the reduced problem itself, and
``--no-sum`` skips the per-part sum. Results: README method note "Partition bound".
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
import sys
import time
from pathlib import Path

from bench_network import load
from partition_bound import (
    bisection_parts,
    check_partition,
    coscan_parts,
    coupled_bound,
    kmeans_parts,
    part_problem,
    partition_bound,
    restriction_ok,
    spectral_parts,
)

from planner.coverage.pieces import cover_problem
from planner.network.bounds import cover_bound
from planner.network.lns import warm_start
from planner.network.lp import build_cuts_model
from planner.network.presolve import presolve
from planner.network.problem import CoverProblem
from planner.network.scip import MilpSettings, solve_milp
from planner.params import PlanParameters
from planner.pipeline import prepare


def problem_of(name: str, cache: Path) -> CoverProblem:
    path = cache / f"bench_partition_{name}.pkl"
    if path.exists():
        with path.open("rb") as f:
            return pickle.load(f)
    site = load(name)
    if site is None:
        raise SystemExit(f"{name}: ../shared/data not available")
    params = PlanParameters()
    problem = cover_problem(prepare(site, params).coverage, params, n_walls=len(site.walls))
    with path.open("wb") as f:
        pickle.dump(problem, f)
    return problem


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="block")
    ap.add_argument("--overlap", type=float, default=30.0)
    ap.add_argument("--parts", default="2,3,4,6")
    ap.add_argument("--methods", default="kmeans,bisection,spectral")
    ap.add_argument("--part-time-s", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp"))
    ap.add_argument("--cover-time-s", type=float, default=60.0)
    ap.add_argument(
        "--coupled-time-s",
        type=float,
        default=0.0,
        help="also solve the coupled relaxation (one MILP) for this long (0: skip)",
    )
    ap.add_argument("--no-sum", action="store_true", help="skip the per-part sum bound")
    ap.add_argument(
        "--baseline-time-s",
        type=float,
        default=0.0,
        help="also solve the connected MILP of the reduced problem itself this long (0: skip)",
    )
    args = ap.parse_args(argv)
    problem = dataclasses.replace(problem_of(args.site, args.cache), min_overlap_m=args.overlap)
    t = time.perf_counter()
    pre = presolve(problem, connectivity=True)
    inc = warm_start(pre, connectivity=True, deadline=time.perf_counter() + 60)
    if inc is None:
        raise SystemExit("no connected warm start")
    print(
        f"{args.site} {args.overlap:g} m: {pre.n_candidates} candidates, "
        f"{pre.cover.shape[1]} pieces, {int(pre.forced.sum())} forced, warm start {len(inc)} "
        f"({time.perf_counter() - t:.1f} s)",
        flush=True,
    )
    cb, _ = cover_bound(pre, len(inc), inc, time_limit_s=args.cover_time_s, seed=args.seed)
    print(f"plain cover bound of the reduced problem: {cb:g}", flush=True)
    if args.baseline_time_s > 0:
        t = time.perf_counter()
        out = solve_milp(
            pre,
            build_cuts_model(pre, len(inc), inc),
            MilpSettings(
                time_limit_s=args.baseline_time_s,
                seed=args.seed,
                separator_cuts=True,
                neighbour_rows=True,
                fractional_cuts="groups",
            ),
        )
        print(
            f"connected MILP of the reduced problem: dual {out.dual_bound:.3f}, plan "
            f"{None if out.chosen is None else len(out.chosen)} ({time.perf_counter() - t:.1f} s)",
            flush=True,
        )
    xy = problem.xy[pre.rows]
    for method in args.methods.split(","):
        for m in (int(v) for v in args.parts.split(",")):
            if method == "kmeans":
                part = kmeans_parts(xy, m, seed=args.seed)
            elif method == "bisection":
                part = bisection_parts(xy, m)
            elif method == "coscan":
                part = coscan_parts(pre.cover, m)
            else:
                part = spectral_parts(pre.graph(), m)
            errs = [
                e
                for r in range(part.max() + 1)
                for e in check_partition(pre, part, part_problem(pre, part, r), r)
            ]
            if errs or not restriction_ok(pre, part, inc):
                print(f"CHECK FAILED {method} {m}: {errs}", file=sys.stderr)
                return 1
            if args.coupled_time_s > 0:
                t = time.perf_counter()
                got = coupled_bound(
                    pre, part, incumbent=inc, time_limit_s=args.coupled_time_s, seed=args.seed
                )
                print(
                    f"{method} m={m}: coupled bound {got} ({time.perf_counter() - t:.1f} s)",
                    flush=True,
                )
            if args.no_sum:
                continue
            t = time.perf_counter()
            res = partition_bound(
                pre,
                part,
                incumbent=inc,
                deadline=time.perf_counter() + 1e9,
                part_time_s=args.part_time_s,
                seed=args.seed,
            )
            secs = time.perf_counter() - t
            if res is None:
                print(f"{method} m={m}: fewer than two anchor parts, no bound", flush=True)
                continue
            print(
                f"{method} m={m}: bound {res.bound} complete {res.complete} ({secs:.1f} s)",
                flush=True,
            )
            for i, p in enumerate(res.parts):
                print(f"    part {i}: {p}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
