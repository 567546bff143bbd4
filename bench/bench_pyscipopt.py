"""PySCIPOpt with a connectivity constraint handler against the current GSCIP solve (issue 10).

Run from the repository root with PySCIPOpt on the path (it is not in ``environment.txt``)::

    PYTHONPATH=$PWD:/work/pyscip-site .venv/bin/python bench/bench_pyscipopt.py \
        --rows campus:50:20,block:30:120,block:34:120,helsinki:35:300

Each row is ``site:min_overlap_m:time_limit_s``. For every row the reduced problem is built once
the way :func:`planner.network.milp.solve_network` builds it (connectivity analysis, greedy,
presolve, warm start; the excess row (12) is left out of both models, as the default
``excess_cut="bound"`` does), then solved with the same time limit and the same warm start by

- ``gscip``: the current :func:`planner.network.scip.solve_milp` on
  :func:`planner.network.lp.build_cuts_model` (``separator_cuts=True``,
  ``fractional_cuts="groups"``), i.e. OR-Tools MathOpt with callbacks;
- ``pyscip``: :func:`bench.pyscip_connected.solve_pyscip` (SCIP 10 through PySCIPOpt with the
  connectivity constraint handler, propagation included), and optionally ``pyscip-noprop``
  (the same without the propagator), ``--variants``.

Every plan is re-checked with :func:`planner.network.check.check_solution` on the original
problem. The reduced problems are cached in ``--cache`` (a pickle per site and overlap; the
geometry of Helsinki takes minutes) so the solver runs can be repeated. Prints a Markdown table:
plan, dual bound (rounded up), gap, B&B nodes, seconds, and the load average at the start.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import pickle
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from _common import HELSINKI, SAMPLES, helsinki_bbox, table
from numpy.typing import NDArray

from planner.network.check import check_solution
from planner.network.connectivity import analyse_connectivity, overlap_adjacency
from planner.network.greedy import greedy_cover
from planner.network.lns import warm_start
from planner.network.presolve import Presolved, presolve
from planner.network.problem import CoverProblem

HEADERS = (
    "site", "min overlap", "limit s", "cands", "pieces", "warm start", "solver", "plan",
    "bound", "gap %", "nodes", "solve s", "load", "check",
)  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class Instance:
    """One reduced problem with its warm start, as :func:`solve_network` would solve it.

    Attributes
    ----------
    problem : CoverProblem
        The original problem (for the re-check).
    pre : Presolved
        The reduced problem without the excess row (12).
    hint : ndarray (int64)
        The warm start in local indices (its size is the upper bound (4)).
    neighbour_rows : bool
        Whether the neighbour rows (5) are valid (no one-node solution).
    """

    problem: CoverProblem
    pre: Presolved
    hint: NDArray[np.int64]
    neighbour_rows: bool


def _site_problem(name: str) -> CoverProblem:
    from planner.coverage.pieces import cover_problem
    from planner.params import PlanParameters
    from planner.pipeline import prepare
    from planner.site.model import load_site

    if name == "helsinki":
        site = load_site(HELSINKI, bbox=helsinki_bbox(300.0))
    else:
        site = load_site(SAMPLES / f"{name}.geojson")
    params = PlanParameters()
    prep = prepare(site, params)
    return cover_problem(prep.coverage, params, n_walls=len(site.walls))


def build_instance(problem: CoverProblem) -> Instance:
    """The reduced problem and warm start of ``problem`` (connected), as ``solve_network``."""
    from planner.network.milp import _single_solution  # the same test solve_network uses

    adjacency = overlap_adjacency(problem)
    report = analyse_connectivity(problem, with_lstar=False, adjacency=adjacency)
    if not report.feasible:
        raise SystemExit(f"no connected cover at {problem.min_overlap_m} m: {report.message}")
    allowed = np.isin(report.component, report.feasible_components)
    greedy = greedy_cover(problem, connectivity=True, report=report, adjacency=adjacency)
    pre = presolve(problem, connectivity=True, allowed=allowed)
    pre = dataclasses.replace(pre, excess=None)
    local = warm_start(pre, connectivity=True, deadline=time.perf_counter() + 60.0)
    pos = np.full(problem.n_candidates, -1, np.int64)
    pos[pre.rows] = np.arange(pre.n_candidates)
    tries = [] if local is None else [np.asarray(local, np.int64)]
    g = pos[greedy]
    if np.all(g >= 0):
        tries.append(g)
    hint = np.sort(min(tries, key=len))
    if check_solution(problem, pre.rows[hint], connectivity=True):
        raise SystemExit("internal error: the warm start fails the check")
    return Instance(
        problem=problem, pre=pre, hint=hint, neighbour_rows=_single_solution(pre) is None
    )


def load_instance(name: str, overlap: float, cache: Path) -> Instance:
    """The cached instance of ``name`` at ``overlap`` metres (built and cached if missing)."""
    path = cache / f"{name}_{overlap:g}.pkl"
    if path.exists():
        with path.open("rb") as fh:
            return pickle.load(fh)
    base = cache / f"{name}_problem.pkl"
    if base.exists():
        with base.open("rb") as fh:
            problem = pickle.load(fh)
    else:
        t = time.perf_counter()
        problem = _site_problem(name)
        print(f"{name}: geometry {time.perf_counter() - t:.1f} s", file=sys.stderr, flush=True)
        cache.mkdir(parents=True, exist_ok=True)
        with base.open("wb") as fh:
            pickle.dump(problem, fh, protocol=pickle.HIGHEST_PROTOCOL)
    t = time.perf_counter()
    inst = build_instance(dataclasses.replace(problem, min_overlap_m=overlap))
    print(
        f"{name} {overlap:g} m: presolve + warm start {time.perf_counter() - t:.1f} s, "
        f"{inst.pre.n_candidates} candidates, warm start {len(inst.hint)}",
        file=sys.stderr,
        flush=True,
    )
    with path.open("wb") as fh:
        pickle.dump(inst, fh, protocol=pickle.HIGHEST_PROTOCOL)
    return inst


def _load() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def run_gscip(inst: Instance, limit_s: float, seed: int) -> dict:
    """The current solve: :func:`solve_milp` on :func:`build_cuts_model` (GSCIP callbacks)."""
    import planner.network.scip as scip
    from planner.network.lp import build_cuts_model

    stats: list = []
    solve = scip.mathopt.solve

    def recording_solve(*args: object, **kwargs: object):  # keeps MathOpt's node count
        result = solve(*args, **kwargs)  # type: ignore[arg-type]
        stats.append(result.solve_stats)
        return result

    t = time.perf_counter()
    built = build_cuts_model(inst.pre, len(inst.hint), inst.hint)
    scip.mathopt.solve = recording_solve  # type: ignore[assignment]
    try:
        out = scip.solve_milp(
            inst.pre,
            built,
            scip.MilpSettings(
                time_limit_s=limit_s,
                seed=seed,
                separator_cuts=True,
                neighbour_rows=inst.neighbour_rows,
                fractional_cuts="groups",
            ),
        )
    finally:
        scip.mathopt.solve = solve
    seconds = time.perf_counter() - t
    return {
        "chosen": out.chosen,
        "dual": out.dual_bound,
        "optimal": out.optimal,
        "nodes": int(stats[0].node_count) if stats else "-",
        "seconds": seconds,
        "counters": out.counters,
    }


def run_pyscip(inst: Instance, limit_s: float, seed: int, **kw: object) -> dict:
    """The PySCIPOpt model with the connectivity constraint handler."""
    from pyscip_connected import PyscipSettings, solve_pyscip

    t = time.perf_counter()
    out = solve_pyscip(
        inst.pre,
        len(inst.hint),
        inst.hint,
        PyscipSettings(time_limit_s=limit_s, seed=seed, **kw),  # type: ignore[arg-type]
        neighbour_rows=inst.neighbour_rows,
    )
    return {
        "chosen": out.chosen,
        "dual": out.dual_bound,
        "optimal": out.optimal,
        "nodes": out.nodes,
        "seconds": time.perf_counter() - t,
        "counters": out.counters,
    }


#: Solver variants (``--variants``): name to runner.
VARIANTS = {
    "gscip": run_gscip,
    "pyscip": run_pyscip,
    "pyscip-noprop": lambda inst, limit, seed: run_pyscip(inst, limit, seed, propagate=False),
    "pyscip-deep": lambda inst, limit, seed: run_pyscip(inst, limit, seed, group_cut_depth=5),
    "pyscip-opt": lambda inst, limit, seed: run_pyscip(inst, limit, seed, emphasis="optimality"),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="campus:50:20,block:30:120,block:34:120,helsinki:35:300")
    ap.add_argument("--variants", default="gscip,pyscip")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/bench_pyscipopt_cache"))
    args = ap.parse_args(argv)
    rows = []
    for spec in args.rows.split(","):
        name, ov, limit = spec.split(":")
        inst = load_instance(name, float(ov), args.cache)
        for variant in args.variants.split(","):
            load = _load()
            res = VARIANTS[variant](inst, float(limit), args.seed)
            chosen = res["chosen"]
            plan = None if chosen is None else len(chosen)
            errs = (
                ["no plan"]
                if chosen is None
                else check_solution(inst.problem, inst.pre.rows[chosen], connectivity=True)
            )
            bound = math.ceil(res["dual"] - 1e-6) if math.isfinite(res["dual"]) else None
            if res["optimal"] and plan is not None:
                bound = plan
            gap = "-" if plan is None or bound is None else f"{100 * (plan - bound) / plan:.1f}"
            print(
                f"  {name} {ov} m {variant}: plan {plan} bound {bound} ({res['seconds']:.1f} s, "
                f"load {load}-{_load()}) {res['counters']}",
                file=sys.stderr,
                flush=True,
            )
            rows.append(
                [
                    name,
                    f"{ov} m",
                    limit,
                    inst.pre.n_candidates,
                    inst.pre.cover.shape[1],
                    len(inst.hint),
                    variant,
                    "-" if plan is None else plan,
                    "-" if bound is None else bound,
                    gap,
                    res["nodes"],
                    round(res["seconds"], 1),
                    f"{load}-{_load()}",
                    "ok" if not errs else "FAILS: " + " ".join(errs),
                ]
            )
    print(table(HEADERS, rows))
    return 1 if any(r[-1] != "ok" for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
