"""Baseline tours: nearest neighbour, 2-opt/Or-opt local search and OR-Tools' routing solver.

They prove nothing (``status = "feasible"``, ``bound = 0``): the exact solver
(:func:`planner.route.tsp.solve_tsp`) uses :func:`nearest_neighbour_tour` improved by
:func:`improve_tour` as its warm start, and the benchmark compares all of them with the optimum.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, SolverError
from planner.route.tour import (
    TourResult,
    augment_with_depot,
    tour_length,
    trivial_tour,
    validate_distances,
)

#: OR-Tools routing works with integer arc costs: distances are scaled to this unit (1 mm).
ORTOOLS_SCALE = 1000.0


def nearest_neighbour_tour(
    dist: NDArray[np.float64],
    *,
    closed: bool = True,
    start: int | None = None,
    end: int | None = None,
) -> TourResult:
    """Nearest-neighbour heuristic: from ``start`` (default node 0; with only a fixed ``end``,
    the node farthest from it) always walk to the closest unvisited node; a fixed ``end`` of an
    open path is kept for last.

    Same parameters and validation as :func:`solve_tsp`; ``status`` is ``"feasible"``, ``bound``
    0 and ``gap`` 1 (nothing is proven).
    """
    t0 = time.perf_counter()
    d = validate_distances(dist, start, end, closed)
    n = d.shape[0]
    if closed and end is not None and start is None:
        start = end
    first = 0 if start is None else start
    if not closed and start is None and end is not None and n > 1:
        first = int(np.argmax(d[end]))  # an open path to a fixed end: start far from it
    free = np.ones(n, dtype=bool)
    free[first] = False
    keep_last = end if (not closed and end is not None and end != first) else None
    if keep_last is not None:
        free[keep_last] = False
    order = [first]
    cur = first
    for _ in range(int(free.sum())):
        cand = np.where(free, d[cur], np.inf)
        cur = int(np.argmin(cand))
        free[cur] = False
        order.append(cur)
    if keep_last is not None:
        order.append(keep_last)
    o = np.array(order, dtype=np.int64)
    return _heuristic_result(d, o, closed, t0, "nearest-neighbour")


def _heuristic_result(
    d: NDArray[np.float64], order: NDArray[np.int64], closed: bool, t0: float, method: str
) -> TourResult:
    """A heuristic's tour: its length under ``d`` (metres), no bound (gap 1, or 0 when the
    length is 0), seconds since ``t0`` (``time.perf_counter()``)."""
    length = tour_length(d, order, closed=closed)
    gap = 1.0 if length > 0 else 0.0
    return TourResult(order, closed, length, "feasible", 0.0, gap, time.perf_counter() - t0, method)


def ortools_routing_tour(
    dist: NDArray[np.float64],
    *,
    closed: bool = True,
    start: int | None = None,
    end: int | None = None,
    time_limit_s: float = 2.0,
) -> TourResult:
    """OR-Tools' routing solver: path-cheapest-arc start, then guided local search until
    ``time_limit_s`` (seconds). Arc costs are rounded to millimetres.

    Open paths use a dummy node at distance 0 as the free end(s). Same validation as
    :func:`solve_tsp`; ``status`` is ``"feasible"`` (GLS proves nothing), ``bound`` 0.
    """
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    t0 = time.perf_counter()
    if not (isinstance(time_limit_s, (int, float)) and time_limit_s > 0):
        raise ParameterError(f"time_limit_s must be a positive number, got {time_limit_s!r}.")
    d = validate_distances(dist, start, end, closed)
    n = d.shape[0]
    if closed and end is not None and start is None:
        start = end
    if n == 1 or (closed and n == 2):
        r = trivial_tour(d, closed, start, end, t0)
        return TourResult(r.order, closed, r.length, "feasible", 0.0, 0.0, r.seconds, "ortools-gls")
    a, dummy = augment_with_depot(d, closed)
    cost = np.rint(a * ORTOOLS_SCALE).astype(np.int64)
    if closed:
        s = 0 if start is None else start
        manager = pywrapcp.RoutingIndexManager(n, 1, s)
    else:
        assert dummy is not None  # augment_with_depot adds the depot for open paths
        s = dummy if start is None else start
        t = dummy if end is None else end
        manager = pywrapcp.RoutingIndexManager(n + 1, 1, [s], [t])
    routing = pywrapcp.RoutingModel(manager)
    cost_list = cost.tolist()

    def arc_cost(i: int, j: int) -> int:
        return cost_list[manager.IndexToNode(i)][manager.IndexToNode(j)]

    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitCallback(arc_cost))
    if not closed and start is not None and end is not None:
        # The dummy is not needed as an end: make it an optional visit that costs nothing.
        routing.AddDisjunction([manager.NodeToIndex(dummy)], 0)
    search = pywrapcp.DefaultRoutingSearchParameters()
    search.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    search.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    search.time_limit.FromMilliseconds(max(1, int(round(time_limit_s * 1000))))
    sol = routing.SolveWithParameters(search)
    if sol is None:
        raise SolverError("OR-Tools' routing solver found no tour.")
    idx = routing.Start(0)
    nodes = []
    while True:
        nodes.append(manager.IndexToNode(idx))
        if routing.IsEnd(idx):
            break
        idx = sol.Value(routing.NextVar(idx))
    if closed:
        nodes = nodes[:-1]  # the end is the depot again
    o = np.array([v for v in nodes if v != dummy], dtype=np.int64)
    return _heuristic_result(d, o, closed, t0, "ortools-gls")


def improve_tour(
    dist: NDArray[np.float64],
    cycle: NDArray[np.int64],
    *,
    fixed: NDArray[np.bool_] | None = None,
    max_moves: int = 100_000,
) -> NDArray[np.int64]:
    """2-opt and Or-opt local search on a closed tour (best improving move first).

    Parameters
    ----------
    dist : ndarray, shape (N, N)
        Symmetric distances, metres.
    cycle : ndarray, shape (N,), int64
        A closed tour (node order; the last node returns to the first).
    fixed : ndarray, shape (N, N), bool, optional
        Edges that must stay in the tour (e.g. constraint (4)); moves never remove them.
    max_moves : int
        Upper limit on applied moves.

    Returns
    -------
    ndarray, shape (N,), int64
        A tour at least as short, in which no 2-opt move and no move of a segment of 1 to 3
        nodes (either orientation) shortens it.
    """
    t = np.asarray(cycle, dtype=np.int64).copy()
    n = len(t)
    if n < 5:
        return t
    fx = np.zeros((n, n), dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    tol = 1e-9 * max(1.0, float(np.abs(dist).max()))
    ii, jj = np.triu_indices(n, 2)
    keep = ~((ii == 0) & (jj == n - 1))
    ii, jj = ii[keep], jj[keep]
    for _ in range(max_moves):
        nxt = np.roll(t, -1)
        edge_d = dist[t, nxt]
        edge_fixed = fx[t, nxt]
        # 2-opt: remove (t_i, t_i+1), (t_j, t_j+1); add (t_i, t_j), (t_i+1, t_j+1).
        delta = dist[t[ii], t[jj]] + dist[nxt[ii], nxt[jj]] - edge_d[ii] - edge_d[jj]
        delta[edge_fixed[ii] | edge_fixed[jj]] = np.inf
        k2 = int(np.argmin(delta))
        best, move = float(delta[k2]), ("2opt", k2, 0, False)
        # Or-opt: move the segment t_i .. t_i+L-1 between the rest's nodes a = rest_k and
        # b = rest_k+1 (rest = the tour without the segment, starting after it).
        for seg in (1, 2, 3):
            if n < seg + 3:
                break
            i = np.arange(n)
            p_, s0, s1 = t[(i - 1) % n], t[i], t[(i + seg - 1) % n]
            q = t[(i + seg) % n]
            k = np.arange(n - seg - 1)
            pa = (i[:, None] + seg + k[None, :]) % n
            a, b = t[pa], t[(pa + 1) % n]
            base = dist[p_, q] - dist[p_, s0] - dist[s1, q]
            bad = edge_fixed[(i - 1) % n] | edge_fixed[(i + seg - 1) % n]
            rm = dist[a, b]
            for rev in (False, True):
                add = (
                    dist[a, s1[:, None]] + dist[s0[:, None], b]
                    if rev
                    else (dist[a, s0[:, None]] + dist[s1[:, None], b])
                )
                dl = base[:, None] + add - rm
                dl[bad] = np.inf
                dl[edge_fixed[pa]] = np.inf
                kk = int(np.argmin(dl))
                if dl.flat[kk] < best:
                    best, move = float(dl.flat[kk]), ("or", kk, seg, rev)
        if best >= -tol:
            break
        kind, idx, seg, rev = move
        if kind == "2opt":
            i0, j0 = int(ii[idx]), int(jj[idx])
            t[i0 + 1 : j0 + 1] = t[i0 + 1 : j0 + 1][::-1].copy()
        else:
            i0, k0 = divmod(idx, n - seg - 1)
            r = np.roll(t, -i0)
            segment, rest = r[:seg], r[seg:]
            if rev:
                segment = segment[::-1]
            t = np.concatenate([rest[: k0 + 1], segment, rest[k0 + 1 :]])
    return t
