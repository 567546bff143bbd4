"""The LNS process's search with and without the swap search of :mod:`planner.network.swaps`.

Run from the repository root: ``.venv/bin/python bench/bench_swaps.py --runs
block:30,block:34,helsinki:30,helsinki:35 --seconds 150 --swap-s 0,5``.

Each run builds the cover problem as :mod:`bench_network` does (the paper's parameters;
pickled under ``--cache``, default ``/tmp``, on first use, shared with
:mod:`bench_partition`), presolves it with connectivity on
its feasible components as :func:`planner.network.milp.solve_network` does, takes the warm
start without exchange moves (what the parent hands the LNS process) and runs what that process
runs, :func:`planner.network.lns.improve_from_two_starts`, for ``--seconds`` with each
``LnsSettings.swap_s`` of ``--swap-s`` in turn (0: the LNS without the swap search). The
kernels are compiled before the clock starts. Every reported plan passes ``check_solution``.
Prints a Markdown table: start, final plan, LNS steps, and the time each smaller plan was
reached (seconds after the start).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _common import table
from bench_partition import problem_of

from planner.network.check import check_solution
from planner.network.connectivity import analyse_connectivity
from planner.network.lns import LnsSettings, improve_from_two_starts, warm_start
from planner.network.moves import MoveArrays
from planner.network.presolve import presolve
from planner.network.problem import CoverProblem
from planner.network.swaps import improve_by_swaps


def _recorder(
    problem: CoverProblem, rows: np.ndarray, reached: list[tuple[float, int]], t0: float
) -> Callable[[np.ndarray], None]:
    """``on_improve`` that re-checks each plan and notes when it came."""

    def seen(plan: np.ndarray) -> None:
        if check_solution(problem, rows[plan], connectivity=True):
            raise SystemExit("a reported plan fails check_solution")
        reached.append((time.perf_counter() - t0, len(plan)))

    return seen


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="block:30,block:34,helsinki:30,helsinki:35")
    ap.add_argument("--seconds", type=float, default=150.0)
    ap.add_argument("--swap-s", default="0,5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp"))
    args = ap.parse_args(argv)
    rows = []
    for run in args.runs.split(","):
        name, overlap = run.split(":")
        problem = dataclasses.replace(problem_of(name, args.cache), min_overlap_m=float(overlap))
        report = analyse_connectivity(problem, with_lstar=False)
        if not report.feasible:
            rows.append([name, overlap, "-", "infeasible", "", "", ""])
            continue
        allowed = np.isin(report.component, report.feasible_components)
        pre = presolve(problem, connectivity=True, allowed=allowed)
        start = warm_start(
            pre, connectivity=True, deadline=time.perf_counter() + 120, exchanges=False
        )
        if start is None:
            raise SystemExit(f"{run}: no warm start")
        improve_by_swaps(MoveArrays.of(pre), start, deadline=time.perf_counter() + 0.1)  # compile
        xy = problem.xy[pre.rows]
        for swap_s in (float(v) for v in args.swap_s.split(",")):
            reached: list[tuple[float, int]] = []
            t0 = time.perf_counter()
            seen = _recorder(problem, pre.rows, reached, t0)
            res = improve_from_two_starts(
                pre,
                xy,
                start,
                LnsSettings(
                    deadline=t0 + args.seconds, seed=args.seed, on_improve=seen, swap_s=swap_s
                ),
            )
            trace = ", ".join(f"{n} at {t:.1f}" for t, n in reached)
            rows.append(
                [name, f"{overlap} m", swap_s, len(start), len(res.chosen), res.steps, trace]
            )
            print(rows[-1], flush=True)
    print(
        table(
            ("site", "min overlap", "swap_s", "start", "plan", "LNS steps", "reached (size at s)"),
            rows,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
