"""The exact joint MILP of the survey-time objective, for small instances.

Formulation (1)–(6) is written out in :mod:`planner.network.survey_time`; the numbers in the
comments below refer to it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from planner.errors import ParameterError, SolverError
from planner.network.problem import CoverProblem
from planner.network.survey_time import (
    EXACT_MAX_CANDIDATES,
    SurveyTimeOptions,
    SurveyTimeResult,
    heuristic_tour,
    is_feasible,
    overlap_adjacency,
)

# --------------------------------------------------------------------------------------------
# Exact joint MILP (small instances)
# --------------------------------------------------------------------------------------------


def _single_station(problem: CoverProblem) -> int | None:
    """A candidate that scans every target (and is every pin), if any."""
    if len(problem.pinned) > 1:
        return None
    hits = np.asarray(problem.scan[:, problem.targets].sum(axis=1)).ravel()
    ok = np.flatnonzero(hits == len(problem.targets))
    if len(problem.pinned):
        ok = ok[ok == problem.pinned[0]]
    return int(ok[0]) if len(ok) else None


@dataclass(frozen=True, slots=True, eq=False)
class _Model:
    """The MathOpt model of (1)–(6) and its variables."""

    model: Any
    x: list[Any]  # x_p, p < n
    y: list[Any]  # y_e for the usable node pairs (iu[e], iv[e])
    iu: NDArray[np.int64]
    iv: NDArray[np.int64]
    n_nodes: int
    depot: int | None


def _build(problem: CoverProblem, d: NDArray[np.float64], opts: SurveyTimeOptions) -> _Model:
    from ortools.math_opt.python import mathopt

    n = problem.n_candidates
    depot = None if opts.closed else n
    n_nodes = n + (0 if opts.closed else 1)
    iu, iv = np.triu_indices(n_nodes, 1)
    w = np.zeros(len(iu))  # depot edges cost 0
    real = iv < n
    w[real] = d[iu[real], iv[real]]
    usable = np.isfinite(w)  # no walk: no edge
    iu, iv, w = iu[usable], iv[usable], w[usable]
    model = mathopt.Model(name="survey-time")
    x = [model.add_binary_variable(name=f"x_{p}") for p in range(n)]
    y = [model.add_integer_variable(lb=0, ub=2, name=f"y_{a}_{b}") for a, b in zip(iu, iv)]
    if depot is not None:  # the depot takes single edges only: a path, not a back-and-forth
        for e in np.flatnonzero(iv == depot):
            y[e].upper_bound = 1
    model.minimize(
        opts.scan_time_s * mathopt.fast_sum(x)
        + mathopt.fast_sum((wi / opts.walk_speed_mps) * ye for wi, ye in zip(w, y))
    )  # (1)
    tcsc = problem.scan.tocsc()
    for k in problem.targets:  # (2)
        rows = tcsc.indices[tcsc.indptr[k] : tcsc.indptr[k + 1]]
        model.add_linear_constraint(mathopt.fast_sum(x[p] for p in rows) >= 1)
    inc: list[list[int]] = [[] for _ in range(n_nodes)]
    for edge, (u, v) in enumerate(zip(iu.tolist(), iv.tolist())):
        inc[u].append(edge)
        inc[v].append(edge)
    for p in range(n):  # (3)
        model.add_linear_constraint(mathopt.fast_sum(y[e] for e in inc[p]) == 2 * x[p])
    if depot is not None:
        model.add_linear_constraint(mathopt.fast_sum(y[e] for e in inc[depot]) == 2)
    model.add_linear_constraint(mathopt.fast_sum(x) >= 2)  # (6)
    for p in problem.pinned:
        x[int(p)].lower_bound = 1.0
    return _Model(model, x, y, iu.astype(np.int64), iv.astype(np.int64), n_nodes, depot)


def _callback(m: _Model, adj: sp.csr_matrix, connectivity: bool) -> Any:
    """Lazy (4) and (5) on every integer solution SCIP finds."""
    from ortools.math_opt.python import mathopt

    def callback(data: mathopt.CallbackData) -> mathopt.CallbackResult:
        result = mathopt.CallbackResult()
        if data.event != mathopt.Event.MIP_SOLUTION or data.solution is None:
            return result
        chosen = np.flatnonzero(np.array([data.solution[v] for v in m.x]) > 0.5)
        yv = np.array([data.solution[v] for v in m.y]) > 0.5
        for lhs_edges, i, j in _subtour_cuts(m.iu, m.iv, yv, chosen, m.n_nodes, m.depot):
            result.add_lazy_constraint(  # (4)
                mathopt.fast_sum(m.y[e] for e in lhs_edges) >= 2 * (m.x[i] + m.x[j] - 1)
            )
        if connectivity:
            for sep, i, j in _separator_cuts(adj, chosen):
                result.add_lazy_constraint(  # (5)
                    mathopt.fast_sum(m.x[s] for s in sep) >= m.x[i] + m.x[j] - 1
                )
        return result

    return callback


def _solve(m: _Model, opts: SurveyTimeOptions, seconds: float, hints: list[Any], cb: Any) -> Any:
    from ortools.math_opt.python import mathopt

    params = mathopt.SolveParameters(
        time_limit=timedelta(seconds=max(seconds, 0.1)),
        random_seed=int(opts.seed),
        relative_gap_tolerance=1e-9,
        absolute_gap_tolerance=1e-6,
        enable_output=False,
    )
    reg = mathopt.CallbackRegistration(
        events={mathopt.Event.MIP_SOLUTION}, add_lazy_constraints=True
    )
    try:
        return mathopt.solve(
            m.model, mathopt.SolverType.GSCIP, params=params,
            model_params=mathopt.ModelSolveParameters(solution_hints=hints),
            callback_reg=reg, cb=cb,
        )  # fmt: skip
    except Exception as exc:  # this wheel wraps the real error (see method.md)
        real = exc.__context__ if exc.__context__ is not None else exc
        raise SolverError(f"SCIP failed on the survey-time model: {real}") from None


def solve_survey_time_exact(
    problem: CoverProblem,
    dist_m: NDArray[np.float64],
    options: SurveyTimeOptions,
    *,
    hint: NDArray[np.int64] | None = None,
) -> SurveyTimeResult:
    """The joint MILP (1)–(6) on every candidate of ``problem``.

    Parameters
    ----------
    dist_m : ndarray, shape (n, n)
        Walking distances between all candidates, metres (``inf``: no walk).
    hint : ndarray of int, optional
        A feasible plan (rows) handed to SCIP as a warm start.

    Raises
    ------
    ParameterError
        More than :data:`EXACT_MAX_CANDIDATES` candidates, or a malformed matrix.
    SolverError
        SCIP failed, or no plan exists (then the count stage would have said so).
    """
    from ortools.math_opt.python import mathopt

    t0 = time.perf_counter()
    n = problem.n_candidates
    if n > EXACT_MAX_CANDIDATES:
        raise ParameterError(
            f"The exact survey-time model takes at most {EXACT_MAX_CANDIDATES} candidates, "
            f"got {n}; use the local search."
        )
    d = np.asarray(dist_m, float)
    if d.shape != (n, n) or (d < 0).any() or np.isnan(d).any():
        raise ParameterError("dist_m must be an (n, n) matrix of non-negative distances.")
    adj = overlap_adjacency(problem)
    m = _build(problem, d, options)
    hints = (
        [] if hint is None or len(hint) < 2 else [_hint(m, np.asarray(hint, np.int64), d, options)]
    )
    res = _solve(m, options, options.time_limit_s - (time.perf_counter() - t0), hints,
                 _callback(m, adj, options.connectivity))  # fmt: skip
    single = _single_station(problem)
    one = options.seconds(1, 0.0) if single is not None else math.inf
    term = res.termination.reason
    ok = (mathopt.TerminationReason.OPTIMAL, mathopt.TerminationReason.FEASIBLE)
    found = term in ok and res.has_primal_feasible_solution()
    total = float(res.objective_value()) if found else math.inf
    if single is not None and one <= total:  # (6) left the one-station plan to this check
        return SurveyTimeResult(
            np.array([single]), np.zeros(1, np.int64), 0.0, one, one, "optimal", "single",
            time.perf_counter() - t0,
        )  # fmt: skip
    if not found:
        raise SolverError(f"SCIP found no survey-time plan ({term.name}).")
    chosen = np.flatnonzero(np.array([res.variable_values(v) for v in m.x]) > 0.5)
    if not is_feasible(problem, chosen, connectivity=options.connectivity, adj=adj):
        raise SolverError("SCIP returned a survey-time plan that fails the independent check.")
    optimal = term == mathopt.TerminationReason.OPTIMAL
    dual = float(res.termination.objective_bounds.dual_bound)
    bound = total if optimal else min(dual if math.isfinite(dual) else 0.0, one, total)
    order, length = heuristic_tour(d[np.ix_(chosen, chosen)], closed=options.closed)
    return SurveyTimeResult(
        chosen.astype(np.int64), order, length, total, bound,
        "optimal" if optimal else "feasible", "exact", time.perf_counter() - t0,
    )  # fmt: skip


def _subtour_cuts(
    iu: NDArray[np.int64],
    iv: NDArray[np.int64],
    yv: NDArray[np.bool_],
    chosen: NDArray[np.int64],
    n_nodes: int,
    depot: int | None,
) -> list[tuple[NDArray[np.int64], int, int]]:
    """(4) for each route component ``W`` not holding the depot (or, closed, all but one)."""
    g = sp.coo_matrix((np.ones(int(yv.sum())), (iu[yv], iv[yv])), shape=(n_nodes, n_nodes))
    _, label = connected_components(g, directed=False)
    nodes = chosen if depot is None else np.append(chosen, depot)
    comps = np.unique(label[nodes])
    if len(comps) <= 1:
        return []
    out = []
    skip = label[depot] if depot is not None else comps[0]
    for c in comps:
        if c == skip:
            continue
        in_w = label == c
        cut = np.flatnonzero(in_w[iu] != in_w[iv])
        i = int(chosen[label[chosen] == c][0])
        outside = chosen[label[chosen] != c]
        if len(outside):
            out.append((cut, i, int(outside[0])))
    return out


def _separator_cuts(
    adj: sp.csr_matrix, chosen: NDArray[np.int64]
) -> list[tuple[NDArray[np.int64], int, int]]:
    """(5) for each component ``C`` of ``G_L`` on the chosen stations, against another one."""
    if len(chosen) <= 1:
        return []
    n_comp, label = connected_components(adj[chosen][:, chosen], directed=False)
    if n_comp <= 1:
        return []
    out = []
    for c in range(n_comp):
        comp = chosen[label == c]
        nb = np.unique(adj[comp].indices)
        sep = np.setdiff1d(nb, comp)
        j = int(chosen[label != c][0])
        out.append((sep, int(comp[0]), j))
    return out


def _hint(
    m: _Model, hint: NDArray[np.int64], d: NDArray[np.float64], opts: SurveyTimeOptions
) -> Any:
    """Solution hint for SCIP: the stations of ``hint`` and a heuristic tour through them."""
    from ortools.math_opt.python import mathopt

    h = np.unique(hint)
    order, _ = heuristic_tour(d[np.ix_(h, h)], closed=opts.closed)
    seq = h[order]
    pairs = list(zip(seq, np.roll(seq, -1))) if opts.closed else list(zip(seq[:-1], seq[1:]))
    if m.depot is not None:
        pairs += [(seq[0], m.depot), (seq[-1], m.depot)]
    val = {v: 0.0 for v in m.y}
    pos = {(int(a), int(b)): e for e, (a, b) in enumerate(zip(m.iu, m.iv))}
    for a, b in pairs:
        e = pos.get((int(min(a, b)), int(max(a, b))))
        if e is not None:
            val[m.y[e]] += 1.0
    chosen = set(h.tolist())
    values = {**{m.x[p]: float(p in chosen) for p in range(len(m.x))}, **val}
    return mathopt.SolutionHint(variable_values=values)


def refine_in_pool(
    problem: CoverProblem,
    current: SurveyTimeResult,
    options: SurveyTimeOptions,
    *,
    distance: Callable[[NDArray[np.int64]], NDArray[np.float64]],
    per_station: int = 0,
) -> SurveyTimeResult:
    """Re-solve (1)–(6) exactly on a neighbourhood of ``current`` and keep what is better.

    The neighbourhood is the current stations plus, for each, its nearest candidates that scan
    a piece only it covers, up to :data:`EXACT_MAX_CANDIDATES` in all. Optimal within that
    pool is not optimal overall: the result keeps ``current``'s status and bound (the bound of
    the whole problem stays the one computed before) and only its plan may improve.
    """
    from planner.network.survey_time import station_pool

    k = len(current.chosen)
    if 2 * k > EXACT_MAX_CANDIDATES:
        return current  # no room for alternatives
    per = per_station or (EXACT_MAX_CANDIDATES - k) // k
    pool = station_pool(problem, current.chosen, per_station=per)
    sub = subproblem(problem, pool)
    hint = np.searchsorted(pool, current.chosen)
    try:
        res = solve_survey_time_exact(sub, distance(pool), options, hint=hint)
    except SolverError:
        return current
    if res.total_s >= current.total_s - 1e-6:
        return current
    return SurveyTimeResult(
        np.sort(pool[res.chosen]), _reorder(pool, res), res.length_m, res.total_s,
        min(current.bound_s, res.total_s), current.status, "local-search+pool-milp",
        current.seconds + res.seconds, current.moves + 1,
    )  # fmt: skip


def _reorder(pool: NDArray[np.int64], res: SurveyTimeResult) -> NDArray[np.int64]:
    """``res.order`` (into ``res.chosen``) as an order into ``sort(pool[res.chosen])``."""
    rows = pool[res.chosen]
    rank = np.argsort(np.argsort(rows, kind="stable"), kind="stable")
    return rank[res.order].astype(np.int64)


def subproblem(problem: CoverProblem, rows: NDArray[np.int64]) -> CoverProblem:
    """The :class:`CoverProblem` restricted to candidate ``rows`` (sorted, unique).

    Targets no kept row scans are dropped (a plan of the subproblem may then leave them
    uncovered: only pass pools that contain a feasible plan).
    """
    rows = np.asarray(rows, np.int64)
    scan = problem.scan[rows].tocsr()
    scanned = np.asarray(scan.sum(axis=0)).ravel() > 0
    pos = np.full(problem.n_candidates, -1, np.int64)
    pos[rows] = np.arange(len(rows))
    pins = pos[problem.pinned]
    return CoverProblem(
        xy=problem.xy[rows],
        candidate=problem.candidate[rows],
        scan=scan,
        piece_length_m=problem.piece_length_m,
        piece_target_length_m=problem.piece_target_length_m,
        targets=problem.targets[scanned[problem.targets]],
        overlap_m=problem.overlap_m[rows][:, rows].tocsr(),
        min_overlap_m=problem.min_overlap_m,
        pinned=pins[pins >= 0],
    )
