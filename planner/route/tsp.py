"""Exact travelling-salesperson tours and paths (DFJ ILP, lazy subtour cuts) plus baselines.

The visiting order of the chosen standpoints is the paper's TSP ILP (Dantzig, Fulkerson and
Johnson 1954) on the complete graph of the standpoints, weighted with walking distances. It is a
pure function of a distance matrix: :func:`solve_tsp`. :func:`check_tour` re-verifies any order
independently of the solver, :func:`nearest_neighbour_tour` and :func:`ortools_routing_tour` are
the baselines of the benchmark.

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

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, maximum_flow

from planner.errors import ParameterError, SolverError

#: Relative tolerance when comparing tour lengths (metres are summed over many legs).
LENGTH_RTOL = 1e-9
#: Absolute tolerance, metres.
LENGTH_ATOL = 1e-6
#: OR-Tools routing works with integer arc costs: distances are scaled to this unit (1 mm).
ORTOOLS_SCALE = 1000.0


@dataclass(frozen=True, slots=True, eq=False)
class TourResult:
    """A visiting order and how good it is.

    Attributes
    ----------
    order : ndarray, shape (n,), int64
        Node indices in visiting order. A closed loop returns from ``order[-1]`` to ``order[0]``.
    closed : bool
        Closed loop (``True``) or open path.
    length : float
        Length of the tour or path under the distance matrix, metres.
    status : str
        ``"optimal"`` (proven) or ``"feasible"`` (time limit hit, or a heuristic).
    bound : float
        Proven lower bound on the optimal length, metres (0 for heuristics).
    gap : float
        ``(length - bound) / length`` (0 when ``length`` is 0).
    seconds : float
        Wall-clock time of the solve.
    method : str
        ``"dfj-gscip"``, ``"trivial"``, ``"nearest-neighbour"`` or ``"ortools-gls"``.
    cuts : int
        Number of subtour cuts (3) added, at the root LP and lazily (DFJ only).
    edges_fixed : int
        Edge variables removed by reduced-cost fixing (5) (DFJ only).
    edges : int
        Edge variables of the model (DFJ only).
    """

    order: NDArray[np.int64]
    closed: bool
    length: float
    status: str
    bound: float
    gap: float
    seconds: float
    method: str
    cuts: int = 0
    edges_fixed: int = 0
    edges: int = 0


# --------------------------------------------------------------------------------------------
# Validation and the independent checker
# --------------------------------------------------------------------------------------------


def _validate(
    dist: NDArray[np.float64], start: int | None, end: int | None, closed: bool
) -> NDArray[np.float64]:
    d = np.asarray(dist, dtype=float)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or d.shape[0] == 0:
        raise ParameterError(
            f"The distance matrix must be square (n x n, n >= 1), got shape {d.shape}."
        )
    n = d.shape[0]
    bad = ~np.isfinite(d)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise ParameterError(
            f"The distance matrix has {int(bad.sum())} non-finite entries (first: [{i}, {j}] = "
            f"{d[i, j]}): some points cannot reach each other. Route each reachable group "
            "separately (planner.route.route.plan_route(..., split_unreachable=True))."
        )
    if (d < 0).any():
        i, j = np.argwhere(d < 0)[0]
        raise ParameterError(f"Distances must be >= 0 metres; d[{i}, {j}] = {d[i, j]}.")
    asym = np.abs(d - d.T)
    if asym.max() > LENGTH_ATOL + LENGTH_RTOL * np.abs(d).max():
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise ParameterError(
            f"The distance matrix must be symmetric (walking distances are): d[{i}, {j}] = "
            f"{d[i, j]} but d[{j}, {i}] = {d[j, i]}."
        )
    for name, v in (("start", start), ("end", end)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))):
            raise ParameterError(f"{name} must be a node index (int) or None, got {v!r}.")
        if v is not None and not 0 <= v < n:
            raise ParameterError(f"{name} = {v} is not a node index in 0..{n - 1}.")
    if closed and end is not None and start is not None and end != start:
        raise ParameterError(
            f"A closed route ends where it starts, so end ({end}) must equal start ({start}); "
            "ask for an open route to end elsewhere."
        )
    if not closed and start is not None and end is not None and start == end and n > 1:
        raise ParameterError(
            f"An open route cannot start and end at the same standpoint ({start}) when it has "
            f"{n} standpoints; ask for a closed route instead."
        )
    return 0.5 * (d + d.T)


def tour_length(dist: NDArray[np.float64], order: NDArray[np.int64], *, closed: bool) -> float:
    """Length of visiting ``order`` under ``dist`` (metres), closing the loop if ``closed``."""
    o = np.asarray(order, dtype=np.int64)
    if len(o) < 2:
        return 0.0
    nxt = np.roll(o, -1) if closed else o[1:]
    cur = o if closed else o[:-1]
    return float(np.asarray(dist, dtype=float)[cur, nxt].sum())


def check_tour(
    dist: NDArray[np.float64],
    order: NDArray[np.int64],
    *,
    closed: bool,
    start: int | None = None,
    end: int | None = None,
    length: float | None = None,
) -> list[str]:
    """Independently re-check a visiting order; return the problems found (``[]`` if none).

    Checks that ``order`` is a permutation of all nodes, that it starts at ``start`` and (open
    paths) ends at ``end``, and, if given, that ``length`` equals the recomputed length.
    """
    d = np.asarray(dist, dtype=float)
    n = d.shape[0]
    o = np.asarray(order)
    problems: list[str] = []
    if o.ndim != 1 or len(o) != n:
        return [f"order has shape {o.shape}, expected ({n},)"]
    if not np.issubdtype(o.dtype, np.integer):
        return [f"order must hold integers, got dtype {o.dtype}"]
    if not np.array_equal(np.sort(o), np.arange(n)):
        missing = sorted(set(range(n)) - set(o.tolist()))
        problems.append(f"order is not a permutation of 0..{n - 1} (missing {missing[:10]})")
        return problems
    if start is not None and o[0] != start:
        problems.append(f"order starts at {o[0]}, not at the fixed start {start}")
    if end is not None:
        last = o[0] if closed else o[-1]
        if last != end:
            problems.append(f"the route ends at {last}, not at the fixed end {end}")
    if length is not None:
        real = tour_length(d, o, closed=closed)
        if not math.isclose(real, length, rel_tol=1e-7, abs_tol=1e-6):
            problems.append(f"reported length {length} m differs from the recomputed {real} m")
    return problems


# --------------------------------------------------------------------------------------------
# Exact solver
# --------------------------------------------------------------------------------------------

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


def _augment(d: NDArray[np.float64], closed: bool) -> tuple[NDArray[np.float64], int | None]:
    """Distance matrix of ``V'`` (with the dummy depot as last node for open paths)."""
    if closed:
        return d, None
    n = d.shape[0]
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = d
    return a, n


def _order_from_tour(
    succ_edges: NDArray[np.int64],
    n_total: int,
    dummy: int | None,
    start: int | None,
    end: int | None,
) -> NDArray[np.int64]:
    """Walk the cycle given by its edges; rotate/orient it for start, end and the dummy."""
    nbr: list[list[int]] = [[] for _ in range(n_total)]
    for u, v in succ_edges.tolist():
        nbr[u].append(v)
        nbr[v].append(u)
    first = dummy if dummy is not None else (start if start is not None else 0)
    cycle = [first]
    prev, cur = -1, first
    for _ in range(n_total - 1):
        a, b = nbr[cur]
        nxt = a if a != prev else b
        cycle.append(nxt)
        prev, cur = cur, nxt
    order = np.array(cycle, dtype=np.int64)
    if dummy is None:
        # Closed loop: it starts at `first`; orient it canonically (smaller second node first).
        if len(order) > 2 and order[1] > order[-1]:
            order = np.concatenate([order[:1], order[1:][::-1]])
        return order
    path = order[1:]
    if (
        (start is not None and path[0] != start)
        or (start is None and end is not None and path[-1] != end)
        or (start is None and end is None and len(path) > 1 and path[0] > path[-1])
    ):
        path = path[::-1]
    return np.ascontiguousarray(path)


def _trivial(
    d: NDArray[np.float64], closed: bool, start: int | None, end: int | None, t0: float
) -> TourResult:
    n = d.shape[0]
    if n == 1:
        order = np.zeros(1, np.int64)
    else:  # n == 2, closed
        s = 0 if start is None else start
        order = np.array([s, 1 - s], dtype=np.int64)
    length = tour_length(d, order, closed=closed)
    return TourResult(
        order, closed, length, "optimal", length, 0.0, time.perf_counter() - t0, "trivial"
    )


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
    graph = sp.csr_matrix(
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
    d = _validate(dist, start, end, closed)
    n = d.shape[0]
    if closed and end is not None and start is None:
        start = end  # the loop ends where it starts
    if n == 1 or (closed and n == 2):
        return _trivial(d, closed, start, end, t0)

    from ortools.math_opt.python import mathopt

    a, dummy = _augment(d, closed)
    n_total = a.shape[0]
    iu, iv = np.triu_indices(n_total, 1)
    m = len(iu)
    model = mathopt.Model(name="tsp-dfj")
    x = [model.add_variable(lb=0.0, ub=1.0, name=f"x_{u}_{v}") for u, v in zip(iu, iv)]
    model.minimize(mathopt.fast_sum(float(w) * xv for w, xv in zip(a[iu, iv], x)))  # (1)
    inc = np.concatenate([iu, iv])
    inc_edge = np.concatenate([np.arange(m), np.arange(m)])
    by_node = np.argsort(inc, kind="stable")
    bounds = np.searchsorted(inc[by_node], np.arange(n_total + 1))
    for v in range(n_total):  # (2) degree 2
        edges_v = inc_edge[by_node[bounds[v] : bounds[v + 1]]]
        model.add_linear_constraint(mathopt.fast_sum(x[e] for e in edges_v) == 2)
    if dummy is not None:  # (4) fixed ends of an open path
        for fixed in {s for s in (start, end) if s is not None}:
            e = int(np.flatnonzero((iu == fixed) & (iv == dummy))[0])
            x[e].lower_bound = 1.0

    def add_cut(in_s: NDArray[np.int64], rhs: int) -> None:
        model.add_linear_constraint(mathopt.fast_sum(x[e] for e in in_s) <= rhs)  # (3)

    # Warm start: nearest neighbour + 2-opt/Or-opt (also the answer if SCIP finds nothing).
    heur = nearest_neighbour_tour(d, closed=closed, start=start, end=end)
    fixed = np.zeros((n_total, n_total), dtype=bool)
    if dummy is not None:
        for f in (start, end):
            if f is not None:
                fixed[f, dummy] = fixed[dummy, f] = True
    cyc0 = heur.order if dummy is None else np.concatenate([[dummy], heur.order])
    cyc = improve_tour(a, cyc0, fixed=fixed)
    warm_order = _order_from_tour(
        np.stack([cyc, np.roll(cyc, -1)], axis=1), n_total, dummy, start, end
    )
    ub = tour_length(d, warm_order, closed=closed)
    on_warm = np.zeros((n_total, n_total), dtype=bool)
    on_warm[np.minimum(cyc, np.roll(cyc, -1)), np.maximum(cyc, np.roll(cyc, -1))] = True
    on_warm = on_warm[iu, iv]

    cuts = [0]
    lp_bound = 0.0
    n_fixed = 0
    if root_cuts:  # (3) on the LP relaxation until none is violated (Held-Karp bound)
        lp = mathopt.IncrementalSolver(model, mathopt.SolverType.GLOP)
        lp_res = None
        while time.perf_counter() - t0 < 0.5 * time_limit_s:
            res = lp.solve()
            if res.termination.reason != mathopt.TerminationReason.OPTIMAL:
                break
            lp_res = res
            val = np.array([res.variable_values(xv) for xv in x])
            found = violated_subtours(val, iu, iv, n_total, thresholds=FRACTIONAL_THRESHOLDS)
            if not found:
                found = mincut_subtours(val, iu, iv, n_total)
            if not found:
                break
            for in_s, rhs in found:
                add_cut(in_s, rhs)
            cuts[0] += len(found)
        del lp
        if lp_res is not None:
            # (5) Reduced-cost fixing, exact: see the module docstring.
            lp_bound = float(lp_res.objective_value())
            val = np.array([lp_res.variable_values(xv) for xv in x])
            rc_map = lp_res.reduced_costs()
            rc = np.array([rc_map[xv] for xv in x])
            slack = ub - lp_bound + FIXING_TOL * max(1.0, ub)
            drop = (val <= 1e-9) & (rc > slack) & ~on_warm
            for e in np.flatnonzero(drop):
                x[e].upper_bound = 0.0
            n_fixed = int(drop.sum())
    for xv in x:
        xv.integer = True
    hint = mathopt.SolutionHint(variable_values={xv: float(w) for xv, w in zip(x, on_warm)})

    def callback(data: mathopt.CallbackData) -> mathopt.CallbackResult:
        result = mathopt.CallbackResult()
        if data.event != mathopt.Event.MIP_SOLUTION or data.solution is None:
            return result
        val = np.fromiter((data.solution[xv] for xv in x), dtype=float, count=m)
        for in_s, rhs in violated_subtours(val, iu, iv, n_total, thresholds=INTEGER_THRESHOLDS):
            # (3) subtour elimination for S: sum_{e in E(S)} x_e <= |S| - 1
            result.add_lazy_constraint(mathopt.fast_sum(x[e] for e in in_s) <= rhs)
            cuts[0] += 1
        return result

    remaining = max(time_limit_s - (time.perf_counter() - t0), 0.05)
    params = mathopt.SolveParameters(
        time_limit=timedelta(seconds=float(remaining)),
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
    if res.has_primal_feasible_solution():
        val = np.array([res.variable_values(xv) for xv in x])
        order = _order_from_tour(
            np.stack([iu[val > 0.5], iv[val > 0.5]], axis=1), n_total, dummy, start, end
        )
    else:  # time limit before SCIP accepted any tour: the warm start is the best known
        order = warm_order
    length = tour_length(d, order, closed=closed)
    if ub < length:  # SCIP stopped with a worse tour than the warm start: never return worse
        order, length = warm_order, ub
    if optimal:
        bound = length
    else:
        dual = float(res.termination.objective_bounds.dual_bound)
        bound = max(dual if math.isfinite(dual) else 0.0, lp_bound)
    bound = min(max(bound, 0.0), length)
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
        cuts[0],
        n_fixed,
        m,
    )


# --------------------------------------------------------------------------------------------
# Baselines
# --------------------------------------------------------------------------------------------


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
    d = _validate(dist, start, end, closed)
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
    length = tour_length(d, o, closed=closed)
    return TourResult(
        o,
        closed,
        length,
        "feasible",
        0.0,
        1.0 if length > 0 else 0.0,
        time.perf_counter() - t0,
        "nearest-neighbour",
    )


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
    d = _validate(dist, start, end, closed)
    n = d.shape[0]
    if closed and end is not None and start is None:
        start = end
    if n == 1 or (closed and n == 2):
        r = _trivial(d, closed, start, end, t0)
        return TourResult(r.order, closed, r.length, "feasible", 0.0, 0.0, r.seconds, "ortools-gls")
    a, dummy = _augment(d, closed)
    cost = np.rint(a * ORTOOLS_SCALE).astype(np.int64)
    if closed:
        s = 0 if start is None else start
        manager = pywrapcp.RoutingIndexManager(n, 1, s)
    else:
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
    length = tour_length(d, o, closed=closed)
    return TourResult(
        o,
        closed,
        length,
        "feasible",
        0.0,
        1.0 if length > 0 else 0.0,
        time.perf_counter() - t0,
        "ortools-gls",
    )
