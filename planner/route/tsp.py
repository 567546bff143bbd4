"""Exact travelling-salesperson tours and paths (DFJ ILP, lazy subtour cuts).

The visiting order of the chosen standpoints is the paper's TSP ILP (Dantzig, Fulkerson and
Johnson 1954) on the complete graph of the standpoints, weighted with walking distances. It is a
pure function of a distance matrix: :func:`solve_tsp`. The records and the independent checker
(:class:`TourResult`, :func:`check_tour`, :func:`tour_length`) live in
:mod:`planner.route.tour`, the baselines (:func:`nearest_neighbour_tour`,
:func:`ortools_routing_tour`, :func:`improve_tour`) in :mod:`planner.route.heuristics`; both are
re-exported here.

Formulation
-----------
Nodes ``V = {0, ..., n-1}`` (the standpoints), symmetric walking distances ``w_uv >= 0``
(metres). One binary variable per unordered pair ``e = {u, v}``, ``u < v``, so the paper's
symmetry constraint ``x_uv = x_vu`` (its eq. 6) holds by construction::

    (1)  minimise   sum_e w_e x_e                                   (paper eq. 5)
    (2)  sum_{e ∋ v} x_e = 2                      for every v in V'  (paper eq. 7)
    (3)  sum_{e ⊆ S} x_e <= |S| - 1               for every S ⊂ V', 2 <= |S| <= |V'| - 1
                                                                     (paper eq. 8, subtour
                                                                      elimination, lazy)
    (4)  x_{d,s} = 1   (open path, fixed start s);   x_{d,t} = 1   (open path, fixed end t)
         x_e in {0, 1}

* **Closed loop**: ``V' = V``. A fixed start only rotates the loop (every loop passes every
  node), so it adds no constraint; a closed loop ends where it starts.
* **Open path, solved exactly**: ``V' = V ∪ {d}`` with a dummy depot ``d`` at distance 0 from
  every node. Deleting ``d`` from a tour on ``V'`` leaves a Hamiltonian path of the same length
  whose ends are ``d``'s two neighbours, and every path arises this way: the optimal tour on
  ``V'`` is an optimal path. Constraint (4) pins the path's ends where the user fixed them.
* Constraints (3) are exponentially many; none is in the initial model. First the LP
  relaxation (GLOP) is solved repeatedly and (3) separated on it: connected components of the
  support at a few thresholds, then exactly by a minimum cut (max flow from node 0 to every
  other node); the cuts found go into the model (this is the Held–Karp bound). Then SCIP solves
  the integer model. At every integer solution it finds (MathOpt event ``MIP_SOLUTION``,
  backend GSCIP: the one whose lazy callbacks work in this OR-Tools build, see
  ``shared/notes/method.md``) the support graph's connected components are computed; if there
  is more than one, inequality (3) is added as a lazy constraint for every component ``S``,
  which cuts the solution off. A solution the callback accepts is one connected 2-regular
  graph, i.e. a Hamiltonian cycle on ``V'``.
* (5) **Reduced-cost fixing** (exact). Let ``z`` be the final root LP value, ``rc_e`` the
  reduced costs and ``U`` the length of a warm-start tour (nearest neighbour improved by 2-opt
  and Or-opt). Every tour is feasible for that LP, and for every feasible point
  ``c.x >= z + rc_e x_e`` when ``x_e`` sits at its lower bound 0 in the LP optimum (then
  ``rc_e >= 0``; variables at their upper bound and inequality rows only add non-negative
  terms). So every tour that uses an edge with ``z + rc_e > U`` is longer than ``U``, which is
  at least the optimum: fixing those ``x_e = 0`` removes no optimal tour. The warm start's own
  edges are never fixed (it stays feasible and is SCIP's hint), and a relative margin
  :data:`FIXING_TOL` guards against LP round-off.
* ``n = 1`` (no move) and a closed loop on ``n = 2`` (there and back: ``x`` would need the value
  2) are answered directly without a model.

The time limit is honest: when it hits, the best tour found is returned with ``status =
"feasible"``, SCIP's proven lower ``bound`` and the relative ``gap``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, maximum_flow

from planner.errors import ParameterError, SolverError
from planner.route.heuristics import (
    ORTOOLS_SCALE,
    improve_tour,
    nearest_neighbour_tour,
    ortools_routing_tour,
)
from planner.route.tour import (
    LENGTH_ATOL,
    LENGTH_RTOL,
    TourResult,
    augment_with_depot,
    check_tour,
    order_from_cycle,
    tour_length,
    trivial_tour,
    validate_distances,
)

__all__ = [
    "FIXING_TOL",
    "FRACTIONAL_THRESHOLDS",
    "INTEGER_THRESHOLDS",
    "LENGTH_ATOL",
    "LENGTH_RTOL",
    "ORTOOLS_SCALE",
    "VIOLATION_TOL",
    "TourResult",
    "check_tour",
    "improve_tour",
    "mincut_subtours",
    "nearest_neighbour_tour",
    "ortools_routing_tour",
    "solve_tsp",
    "tour_length",
    "violated_subtours",
]

#: Support thresholds whose connected components are tried as subtours ``S`` at an integer
#: solution (any threshold in (0, 1) gives the same components there).
INTEGER_THRESHOLDS = (0.5,)
#: ... and at a fractional LP solution of a node (heuristic candidates, each checked exactly).
FRACTIONAL_THRESHOLDS = (1e-6, 0.3, 0.5, 0.7)
#: A subtour inequality counts as violated above ``|S| - 1 + VIOLATION_TOL``.
VIOLATION_TOL = 1e-6
#: Relative safety margin of reduced-cost fixing (5), against LP round-off.
FIXING_TOL = 1e-4


def violated_subtours(
    val: NDArray[np.float64],
    iu: NDArray[np.int64],
    iv: NDArray[np.int64],
    n_nodes: int,
    *,
    thresholds: tuple[float, ...] = INTEGER_THRESHOLDS,
) -> list[tuple[NDArray[np.int64], int]]:
    """Violated subtour-elimination inequalities (3) for an edge vector.

    Candidate sets ``S`` are the connected components of the graphs ``{e : val_e >= t}`` for
    each threshold ``t``; each is kept when ``sum_{e in E(S)} val_e > |S| - 1`` (checked
    exactly, so every returned inequality is valid and violated). For an integral ``val``
    that satisfies the degree constraints (2) this finds every subtour.

    Parameters
    ----------
    val : ndarray, shape (m,)
        Edge values (LP or integer solution).
    iu, iv : ndarray, shape (m,)
        Edge end nodes, ``iu < iv``.
    n_nodes : int
    thresholds : tuple of float

    Returns
    -------
    list of (edges, rhs)
        Edge indices of ``E(S)`` and ``|S| - 1``.
    """
    seen: set[bytes] = set()
    out: list[tuple[NDArray[np.int64], int]] = []
    for t in thresholds:
        on = val >= t
        ncomp, label = connected_components(
            coo_matrix((np.ones(int(on.sum())), (iu[on], iv[on])), shape=(n_nodes, n_nodes)),
            directed=False,
        )
        if ncomp == 1:
            continue
        same = label[iu] == label[iv]
        inner = np.bincount(label[iu[same]], weights=val[same], minlength=ncomp)
        size = np.bincount(label, minlength=ncomp)
        for c in np.flatnonzero((size >= 2) & (inner > size - 1 + VIOLATION_TOL)):
            members = np.flatnonzero(label == c)
            key = members.tobytes()
            if key in seen:
                continue
            seen.add(key)
            out.append((np.flatnonzero(same & (label[iu] == c)), int(size[c]) - 1))
    return out


def mincut_subtours(
    val: NDArray[np.float64], iu: NDArray[np.int64], iv: NDArray[np.int64], n_nodes: int
) -> list[tuple[NDArray[np.int64], int]]:
    """Exact separation of (3) for a fractional ``val`` whose support is connected.

    Under the degree equations (2), ``sum_{E(S)} x = |S| - x(δ(S)) / 2``, so (3) is violated
    iff the cut ``δ(S)`` carries less than 2. A minimum ``0``-``t`` cut for every ``t != 0``
    (max flow, capacities ``val`` rounded to 1e-6) finds every such ``S`` that is a minimum
    cut; each is re-checked exactly before it is returned. Same output as
    :func:`violated_subtours`.
    """
    cap = np.rint(val * 1e6).astype(np.int32)
    on = cap > 0
    graph = sp.csr_array(
        (
            np.concatenate([cap[on], cap[on]]),
            (np.concatenate([iu[on], iv[on]]), np.concatenate([iv[on], iu[on]])),
        ),
        shape=(n_nodes, n_nodes),
    )
    graph.sort_indices()
    seen: set[bytes] = set()
    out: list[tuple[NDArray[np.int64], int]] = []
    for t in range(1, n_nodes):
        flow = maximum_flow(graph, 0, t, method="dinic")
        if flow.flow_value >= 2e6 * (1 - VIOLATION_TOL):
            continue
        residual = graph - flow.flow
        residual.data[residual.data <= 0] = 0
        residual.eliminate_zeros()
        members = np.sort(breadth_first_order(residual, 0, return_predecessors=False))
        inside = np.zeros(n_nodes, dtype=bool)
        inside[members] = True
        if 2 * inside.sum() > n_nodes:  # use the smaller side: fewer variables in the cut
            inside = ~inside
        key = np.flatnonzero(inside).tobytes()
        if key in seen:
            continue
        seen.add(key)
        e = np.flatnonzero(inside[iu] & inside[iv])
        size = int(inside.sum())
        if size >= 2 and val[e].sum() > size - 1 + VIOLATION_TOL:
            out.append((e, size - 1))
    return out


@dataclass(frozen=True, slots=True, eq=False)
class _Instance:
    """The instance on ``V'``: the validated matrix, the augmented one and the edge list.

    ``d`` is (n, n) metres; ``a`` is (N, N) with the dummy depot as node ``dummy = n`` for open
    paths (``N = n + 1``), else ``a = d``; edge ``e`` joins ``iu[e] < iv[e]``, shape (m,).
    """

    d: NDArray[np.float64]
    a: NDArray[np.float64]
    dummy: int | None
    closed: bool
    start: int | None
    end: int | None
    iu: NDArray[np.int64]
    iv: NDArray[np.int64]

    @property
    def n_total(self) -> int:
        return int(self.a.shape[0])

    @property
    def m(self) -> int:
        return len(self.iu)


@dataclass(frozen=True, slots=True, eq=False)
class _WarmStart:
    """Nearest neighbour improved by 2-opt/Or-opt: ``order`` (n,), its ``length`` (metres, the
    upper bound ``U`` of (5)) and which edges of ``V'`` it uses, ``on_edge`` (m,) bool."""

    order: NDArray[np.int64]
    length: float
    on_edge: NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class _RootResult:
    """Root LP separation of (3): cuts added, the LP bound (metres), edges fixed by (5)."""

    cuts: int
    lp_bound: float
    fixed: int


def solve_tsp(
    dist: NDArray[np.float64],
    *,
    closed: bool = True,
    start: int | None = None,
    end: int | None = None,
    time_limit_s: float = 30.0,
    seed: int = 0,
    root_cuts: bool = True,
) -> TourResult:
    """Shortest closed loop or open path through all nodes, solved exactly (see module doc).

    Parameters
    ----------
    dist : ndarray, shape (n, n)
        Symmetric non-negative finite distances, metres.
    closed : bool
        Closed loop (default) or open path (solved exactly, constraint 4 / dummy depot).
    start, end : int, optional
        Node that must come first / last. For a closed loop ``end`` may only equal ``start``.
    time_limit_s : float
        Wall-clock limit of the whole solve, seconds. When it hits, the best tour found is
        returned with ``status = "feasible"``, the proven bound and the gap.
    seed : int
        SCIP's random seed (results are deterministic for a given seed).
    root_cuts : bool
        Separate (3) exactly on the LP relaxation first (the Held–Karp bound), apply
        reduced-cost fixing (5) and start SCIP with those cuts (default; faster in total on the
        Helsinki benchmark instances). ``False`` leaves all of (3) to the lazy callback.

    Returns
    -------
    TourResult

    Raises
    ------
    ParameterError
        Malformed matrix (not square, negative, infinite, asymmetric) or endpoints.
    SolverError
        SCIP failed for a reason other than the time limit.
    """
    t0 = time.perf_counter()
    if (
        isinstance(time_limit_s, bool)
        or not isinstance(time_limit_s, (int, float))
        or not time_limit_s > 0
    ):
        raise ParameterError(f"time_limit_s must be a positive number, got {time_limit_s!r}.")
    d = validate_distances(dist, start, end, closed)
    n = d.shape[0]
    if closed and end is not None and start is None:
        start = end  # the loop ends where it starts
    if n == 1 or (closed and n == 2):
        return trivial_tour(d, closed, start, end, t0)

    a, dummy = augment_with_depot(d, closed)
    iu, iv = np.triu_indices(a.shape[0], 1)
    inst = _Instance(d, a, dummy, closed, start, end, iu.astype(np.int64), iv.astype(np.int64))
    model, x = _build_model(inst)
    warm = _warm_start(inst)
    root = _RootResult(0, 0.0, 0)
    if root_cuts:
        root = _separate_root(model, x, inst, warm, deadline=t0 + 0.5 * time_limit_s)
    for xv in x:
        xv.integer = True
    remaining = max(time_limit_s - (time.perf_counter() - t0), 0.05)
    res, lazy = _solve_mip(model, x, inst, warm, time_limit_s=remaining, seed=seed)
    order, length, bound, optimal = _best_tour(res, x, inst, warm, root.lp_bound)
    gap = 0.0 if length <= 0 else (length - bound) / length
    problems = check_tour(d, order, closed=closed, start=start, end=end if not closed else None)
    if problems:
        raise SolverError(f"SCIP returned an invalid tour: {'; '.join(problems)}.")
    return TourResult(
        order,
        closed,
        length,
        "optimal" if optimal else "feasible",
        bound,
        gap,
        time.perf_counter() - t0,
        "dfj-gscip",
        root.cuts + lazy,
        root.fixed,
        inst.m,
    )


def _build_model(inst: _Instance) -> tuple[Any, list[Any]]:
    """The LP/MIP model with (1), (2) and (4); (3) comes later, as cuts. Returns (model, x)."""
    from ortools.math_opt.python import mathopt

    iu, iv, m, n_total = inst.iu, inst.iv, inst.m, inst.n_total
    model = mathopt.Model(name="tsp-dfj")
    x = [model.add_variable(lb=0.0, ub=1.0, name=f"x_{u}_{v}") for u, v in zip(iu, iv)]
    model.minimize(mathopt.fast_sum(float(w) * xv for w, xv in zip(inst.a[iu, iv], x)))  # (1)
    inc = np.concatenate([iu, iv])
    inc_edge = np.concatenate([np.arange(m), np.arange(m)])
    by_node = np.argsort(inc, kind="stable")
    bounds = np.searchsorted(inc[by_node], np.arange(n_total + 1))
    for v in range(n_total):  # (2) degree 2
        edges_v = inc_edge[by_node[bounds[v] : bounds[v + 1]]]
        model.add_linear_constraint(mathopt.fast_sum(x[e] for e in edges_v) == 2)
    if inst.dummy is not None:  # (4) fixed ends of an open path
        for fixed in {s for s in (inst.start, inst.end) if s is not None}:
            e = int(np.flatnonzero((iu == fixed) & (iv == inst.dummy))[0])
            x[e].lower_bound = 1.0
    return model, x


def _warm_start(inst: _Instance) -> _WarmStart:
    """Nearest neighbour + 2-opt/Or-opt on ``V'`` (also the answer if SCIP finds nothing)."""
    d, a, dummy, n_total = inst.d, inst.a, inst.dummy, inst.n_total
    heur = nearest_neighbour_tour(d, closed=inst.closed, start=inst.start, end=inst.end)
    fixed = np.zeros((n_total, n_total), dtype=bool)
    if dummy is not None:  # (4): the depot's edges to fixed ends stay
        for f in (inst.start, inst.end):
            if f is not None:
                fixed[f, dummy] = fixed[dummy, f] = True
    cyc0 = heur.order if dummy is None else np.concatenate([[dummy], heur.order])
    cyc = improve_tour(a, cyc0, fixed=fixed)
    order = order_from_cycle(
        np.stack([cyc, np.roll(cyc, -1)], axis=1), n_total, dummy, inst.start, inst.end
    )
    on = np.zeros((n_total, n_total), dtype=bool)
    on[np.minimum(cyc, np.roll(cyc, -1)), np.maximum(cyc, np.roll(cyc, -1))] = True
    return _WarmStart(order, tour_length(d, order, closed=inst.closed), on[inst.iu, inst.iv])


def _separate_root(
    model: Any, x: list[Any], inst: _Instance, warm: _WarmStart, *, deadline: float
) -> _RootResult:
    """Add (3) on the LP relaxation until none is violated (Held–Karp), then fix edges by (5).

    Stops early at ``deadline`` (``time.perf_counter()`` seconds). Mutates ``model``: the cuts
    are added to it and fixed edges get upper bound 0.
    """
    from ortools.math_opt.python import mathopt

    lp = mathopt.IncrementalSolver(model, mathopt.SolverType.GLOP)
    lp_res = None
    cuts = 0
    while time.perf_counter() < deadline:
        res = lp.solve()
        if res.termination.reason != mathopt.TerminationReason.OPTIMAL:
            break
        lp_res = res
        val = np.array([res.variable_values(xv) for xv in x])
        found = violated_subtours(
            val, inst.iu, inst.iv, inst.n_total, thresholds=FRACTIONAL_THRESHOLDS
        )
        if not found:
            found = mincut_subtours(val, inst.iu, inst.iv, inst.n_total)
        if not found:
            break
        for in_s, rhs in found:
            model.add_linear_constraint(mathopt.fast_sum(x[e] for e in in_s) <= rhs)  # (3)
        cuts += len(found)
    del lp
    if lp_res is None:
        return _RootResult(cuts, 0.0, 0)
    # (5) Reduced-cost fixing, exact: see the module docstring.
    lp_bound = float(lp_res.objective_value())
    val = np.array([lp_res.variable_values(xv) for xv in x])
    rc_map = lp_res.reduced_costs()
    rc = np.array([rc_map[xv] for xv in x])
    slack = warm.length - lp_bound + FIXING_TOL * max(1.0, warm.length)
    drop = (val <= 1e-9) & (rc > slack) & ~warm.on_edge
    for e in np.flatnonzero(drop):
        x[e].upper_bound = 0.0
    return _RootResult(cuts, lp_bound, int(drop.sum()))


def _solve_mip(
    model: Any, x: list[Any], inst: _Instance, warm: _WarmStart, *, time_limit_s: float, seed: int
) -> tuple[Any, int]:
    """SCIP on the integer model with (3) as lazy constraints; returns (result, lazy cuts)."""
    from ortools.math_opt.python import mathopt

    cuts = [0]
    hint = mathopt.SolutionHint(variable_values={xv: float(w) for xv, w in zip(x, warm.on_edge)})

    def callback(data: mathopt.CallbackData) -> mathopt.CallbackResult:
        result = mathopt.CallbackResult()
        if data.event != mathopt.Event.MIP_SOLUTION or data.solution is None:
            return result
        val = np.fromiter((data.solution[xv] for xv in x), dtype=float, count=inst.m)
        for in_s, rhs in violated_subtours(val, inst.iu, inst.iv, inst.n_total):
            # (3) subtour elimination for S: sum_{e in E(S)} x_e <= |S| - 1
            result.add_lazy_constraint(mathopt.fast_sum(x[e] for e in in_s) <= rhs)
            cuts[0] += 1
        return result

    params = mathopt.SolveParameters(
        time_limit=timedelta(seconds=float(time_limit_s)),
        random_seed=int(seed),
        relative_gap_tolerance=0.0,
        absolute_gap_tolerance=LENGTH_ATOL,
        enable_output=False,
        # SCIP's own separators cost ~0.1 s per root round on these models and add little
        # beyond (3); LOW halved the total time on the Helsinki benchmark instances.
        cuts=mathopt.Emphasis.LOW,
    )
    reg = mathopt.CallbackRegistration(
        events={mathopt.Event.MIP_SOLUTION}, add_lazy_constraints=True
    )
    try:
        res = mathopt.solve(
            model,
            mathopt.SolverType.GSCIP,
            params=params,
            model_params=mathopt.ModelSolveParameters(solution_hints=[hint]),
            callback_reg=reg,
            cb=callback,
        )
    except Exception as exc:  # this wheel wraps the real error (see method.md)
        real = exc.__context__ if exc.__context__ is not None else exc
        raise SolverError(f"SCIP failed on the TSP model: {real}") from None
    return res, cuts[0]


def _best_tour(
    res: Any, x: list[Any], inst: _Instance, warm: _WarmStart, lp_bound: float
) -> tuple[NDArray[np.int64], float, float, bool]:
    """The tour to return (never worse than the warm start), its length, bound and optimality.

    Raises
    ------
    SolverError
        SCIP stopped for a reason other than optimality, a feasible stop or no solution.
    """
    from ortools.math_opt.python import mathopt

    term = res.termination.reason
    optimal = term == mathopt.TerminationReason.OPTIMAL
    if term not in (
        mathopt.TerminationReason.OPTIMAL,
        mathopt.TerminationReason.FEASIBLE,
        mathopt.TerminationReason.NO_SOLUTION_FOUND,
    ):
        raise SolverError(
            f"SCIP stopped on the TSP model with {term.name}: {res.termination.detail}"
        )
    order = warm.order  # time limit before SCIP accepted any tour: the warm start is best known
    if res.has_primal_feasible_solution():
        val = np.array([res.variable_values(xv) for xv in x])
        order = order_from_cycle(
            np.stack([inst.iu[val > 0.5], inst.iv[val > 0.5]], axis=1),
            inst.n_total,
            inst.dummy,
            inst.start,
            inst.end,
        )
    length = tour_length(inst.d, order, closed=inst.closed)
    if warm.length < length:  # SCIP stopped with a worse tour than the warm start: never worse
        order, length = warm.order, warm.length
    if optimal:
        bound = length
    else:
        dual = float(res.termination.objective_bounds.dual_bound)
        bound = max(dual if math.isfinite(dual) else 0.0, lp_bound)
    return order, length, min(max(bound, 0.0), length), optimal
