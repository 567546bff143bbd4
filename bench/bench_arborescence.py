"""Root LP of the directed-cut (Steiner-arborescence) formulation against the cover LP.

Run from the repository root: ``.venv/bin/python bench/bench_arborescence.py [--runs
campus:50,block:30,block:34] [--time-limit-s 600] [--rounds 50] [--no-excess] [--no-groups]``.
Prints a Markdown table, one row per run (site:min_overlap_m).

Each run builds the cover problem with the paper's parameters, keeps the feasible components
of the overlap graph and presolves exactly as :func:`planner.network.milp.solve_network` does,
then solves three root LPs: the cover LP (every cover row (2), forced bounds; HiGHS), the same
with the excess-length row (12), and :func:`planner.network.arborescence.arborescence_lp`
(with (12) unless ``--no-excess``) for up to ``--rounds`` separation rounds or
``--time-limit-s`` (checked between rounds). Every round's value is a valid lower bound.
The load average is printed at the start and the end of each run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import scipy.sparse as sp
from _common import SAMPLES, table
from scipy.optimize import linprog

from planner.coverage.pieces import cover_problem
from planner.network.arborescence import arborescence_lp
from planner.network.bounds import excess_row
from planner.network.connectivity import analyse_connectivity
from planner.network.presolve import ExcessRow, Presolved, presolve
from planner.params import PlanParameters
from planner.pipeline import prepare
from planner.site.model import load_site

HEADERS = (
    "site", "min overlap", "cands", "edges", "arcs", "cover LP", "+ (12)", "directed LP",
    "first rounds", "rounds", "complete", "cuts (A3/A4/A5)", "s", "LP s", "load",
)  # fmt: skip


def cover_lp(pre: Presolved, row: ExcessRow | None) -> float:
    """LP of every cover row (2) with the forced bounds, and (12) when ``row`` is given."""
    m, q = pre.cover.shape
    a = -sp.csr_matrix(pre.cover.T, dtype=float)
    b = -np.ones(q)
    if row is not None:
        a = sp.vstack([a, sp.csr_matrix(-row.coef_m[None])]).tocsr()
        b = np.r_[b, -row.rhs_m]
    bounds = np.stack([pre.forced.astype(float), np.ones(m)], 1)
    res = linprog(np.ones(m), A_ub=a, b_ub=b, bounds=bounds, method="highs")
    if res.status != 0:
        raise SystemExit(f"cover LP failed: {res.message}")
    return float(res.fun)


def load_text() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def run(name: str, overlap: float, args: argparse.Namespace) -> list:
    site = load_site(SAMPLES / f"{name}.geojson")
    params = PlanParameters()
    prep = prepare(site, params)
    problem = dataclasses.replace(
        cover_problem(prep.coverage, params, n_walls=len(site.walls)), min_overlap_m=overlap
    )
    report = analyse_connectivity(problem, with_lstar=False)
    allowed = np.isin(report.component, report.feasible_components)
    pre = presolve(problem, connectivity=True, allowed=allowed)
    row = excess_row(problem, pre)
    base, with_row = cover_lp(pre, None), cover_lp(pre, row)
    load0 = load_text()

    def said(rnd: int, value: float, n: int, s: float) -> None:
        msg = f"  {name} {overlap:g}: round {rnd} {value:.3f} (+{n} rows, {s:.0f} s)"
        print(msg, file=sys.stderr, flush=True)

    t = time.perf_counter()
    res = arborescence_lp(
        pre,
        excess=None if args.no_excess else row,
        group_cuts=not args.no_groups,
        max_rounds=args.rounds,
        time_limit_s=args.time_limit_s,
        on_round=said,
    )
    return [
        name,
        f"{overlap:g}",
        pre.n_candidates,
        pre.graph().nnz // 2,
        res.n_arcs,
        round(base, 3),
        round(with_row, 3),
        round(res.value, 3),
        " → ".join(f"{v:.2f}" for v in res.history[:6]),
        len(res.history) - 1,
        res.complete,
        f"{res.pair_rows}/{res.node_cuts}/{res.group_cuts}",
        round(time.perf_counter() - t, 1),
        round(res.lp_seconds, 1),
        f"{load0}–{load_text()}",
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Directed-cut root LP of the connected cover.")
    ap.add_argument("--runs", default="campus:50,block:30,block:34")
    ap.add_argument("--time-limit-s", type=float, default=600.0)
    ap.add_argument("--rounds", type=int, default=50)
    ap.add_argument("--no-excess", action="store_true", help="without the row (12)")
    ap.add_argument("--no-groups", action="store_true", help="node cuts (A4) only, no (A5)")
    args = ap.parse_args(argv)
    rows = []
    for spec in args.runs.split(","):
        name, ov = spec.split(":")
        rows.append(run(name, float(ov), args))
    print(table(HEADERS, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
