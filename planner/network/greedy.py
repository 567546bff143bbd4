"""Greedy standpoint networks: the baseline of the benchmark and the MILP's warm start.

:func:`greedy_cover` is the classic baseline (Soudarissanane & Lindenbergh 2012, as the issue
defines it): repeatedly take the candidate that scans the most still-uncovered target length;
with connectivity, then *repair*: join the components of the chosen set in the overlap graph by
shortest (fewest intermediate standpoints) paths, and finally *prune* standpoints whose removal
keeps the cover (and connectivity).

:func:`grow_connected` is a second heuristic used only as a warm start: it grows one connected
set from a seed, taking the neighbour (in the overlap graph) with the largest uncovered gain,
and walks to the nearest useful candidate when no neighbour helps.

Both work on plain arrays (``cover`` rows = candidates, columns = target pieces), so they run on
the original :class:`~planner.network.problem.CoverProblem` as well as on a presolved one.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from planner.errors import InfeasibleError, ParameterError
from planner.network.connectivity import (
    ConnectivityReport,
    analyse_connectivity,
    overlap_adjacency,
    target_matrix,
)
from planner.network.problem import CoverProblem

#: Largest number of feasible overlap-graph components the baseline tries (largest first).
MAX_COMPONENTS = 8
#: Seeds tried by :func:`grow_connected` when nothing is forced.
MAX_SEEDS = 8


def row_sums(matrix: sp.csr_matrix, values: NDArray[np.int64]) -> NDArray[np.int64]:
    """``matrix @ values`` for a boolean CSR matrix and an int64 vector, exact, shape (m,).

    scipy's product first copies the matrix's data to int64 (230 MiB for the 28.7 M entries of
    the Helsinki 300 m target matrix); this sums ``values`` over each row's stored nonzero
    entries instead.
    """
    vals = np.asarray(values, np.int64)
    if vals.shape != (matrix.shape[1],):
        raise ParameterError(
            f"row_sums: values must have shape ({matrix.shape[1]},), got {vals.shape}."
        )
    nonzero = matrix.data if matrix.data.dtype == np.bool_ else matrix.data != 0
    return _row_sums(matrix.indptr, matrix.indices, nonzero, vals)


@numba.njit(cache=True)
def _row_sums(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    nonzero: NDArray[np.bool_],
    values: NDArray[np.int64],
) -> NDArray[np.int64]:
    m = len(indptr) - 1
    out = np.zeros(m, np.int64)
    for i in range(m):
        total = 0
        for k in range(indptr[i], indptr[i + 1]):
            if nonzero[k]:
                total += values[indices[k]]
        out[i] = total
    return out


@numba.njit(cache=True)
def _drop_gains(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    cols: NDArray[np.integer[Any]],
    key: NDArray[np.int64],
    gain: NDArray[np.int64],
) -> None:
    """``gain[r] -= key[c]`` for every stored entry ``(r, c)`` of the CSC columns ``cols``."""
    for c in cols:
        k = key[c]
        for p in range(indptr[c], indptr[c + 1]):
            gain[indices[p]] -= k


def _covered_counts(cover: sp.csr_matrix, chosen: NDArray[np.int64]) -> NDArray[np.int64]:
    counts = np.zeros(cover.shape[1], np.int64)
    if len(chosen):
        np.add.at(counts, cover[chosen].indices, 1)
    return counts


def is_connected(adjacency: sp.csr_matrix, chosen: NDArray[np.int64]) -> bool:
    """Whether ``chosen`` (local indices) induces a connected subgraph (empty: yes)."""
    if len(chosen) <= 1:
        return True
    adj = sp.csr_matrix(adjacency)  # no copy for CSR
    return bool(_induced_connected(adj.indptr, adj.indices, np.asarray(chosen, np.int64)))


@numba.njit(cache=True)
def _induced_connected(
    indptr: NDArray[np.integer[Any]], indices: NDArray[np.integer[Any]], chosen: NDArray[np.int64]
) -> bool:
    """Depth-first search of ``G[chosen]`` from its first node; repeats in ``chosen`` allowed.

    (It replaced a scipy ``connected_components`` of the sliced subgraph: 0.8 ms of slicing a
    call, 6277 calls in Helsinki 300 m's warm start.)"""
    m = len(indptr) - 1
    member = np.zeros(m, np.bool_)
    n = 0
    for c in chosen:
        if not member[c]:
            member[c] = True
            n += 1
    seen = np.zeros(m, np.bool_)
    stack = np.empty(n, np.int64)
    stack[0] = chosen[0]
    seen[chosen[0]] = True
    top, reached = 1, 1
    while top:
        top -= 1
        u = stack[top]
        for k in range(indptr[u], indptr[u + 1]):
            v = indices[k]
            if member[v] and not seen[v]:
                seen[v] = True
                stack[top] = v
                top += 1
                reached += 1
    return reached == n


def shortest_link(
    adjacency: sp.csr_matrix, source: NDArray[np.bool_], goal: NDArray[np.bool_]
) -> NDArray[np.int64] | None:
    """Fewest-hop path from any ``source`` node to any ``goal`` node (breadth-first search).

    Returns the path's nodes after the source up to and including the goal, or ``None`` when
    no goal is reachable.
    """
    adj = sp.csr_matrix(adjacency)  # no copy for CSR
    path = _bfs_link(adj.indptr, adj.indices, np.asarray(source, bool), np.asarray(goal, bool))
    return None if path[0] < 0 else path


@numba.njit(cache=True)
def _bfs_link(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    source: NDArray[np.bool_],
    goal: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """:func:`shortest_link` level by level without the per-level row copies (46 MiB of
    scratch per call on Helsinki 300 m): a node's parent is its first discoverer in
    (frontier order, row order), each level is visited in ascending order, and the lowest goal
    of the first level holding one ends the path. ``[-1]`` when no goal is reachable."""
    m = len(indptr) - 1
    pred = np.full(m, -1, np.int64)
    visited = source.copy()
    seen = np.zeros(m, np.bool_)
    found = np.empty(m, np.int64)
    frontier = np.flatnonzero(source).astype(np.int64)
    while len(frontier):
        n_new = 0
        for u in frontier:
            for k in range(indptr[u], indptr[u + 1]):
                v = indices[k]
                if not visited[v] and not seen[v]:
                    seen[v] = True
                    pred[v] = u
                    found[n_new] = v
                    n_new += 1
        level = np.sort(found[:n_new])
        for v in level:
            visited[v] = True
            seen[v] = False
        for v in level:
            if goal[v]:
                path = [v]
                while not source[path[-1]]:
                    path.append(pred[path[-1]])
                out = np.empty(len(path) - 1, np.int64)
                for i in range(len(path) - 1):
                    out[i] = path[len(path) - 2 - i]
                return out
        frontier = level
    return np.full(1, -1, np.int64)


def repair_connectivity(
    adjacency: sp.csr_matrix, chosen: NDArray[np.int64], forced: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Join the components of ``chosen`` by shortest paths in the overlap graph.

    Starts from the component holding a forced node (else the largest) and repeatedly adds the
    interior of the shortest path to the nearest other chosen node.

    Raises
    ------
    InfeasibleError
        The chosen nodes lie in different components of the overlap graph.
    """
    m = adjacency.shape[0]
    chosen = np.unique(chosen)
    while len(chosen) > 1:
        sub = adjacency[chosen][:, chosen]
        n_comp, labels = connected_components(sub, directed=False)
        if n_comp == 1:
            break
        if forced[chosen].any():
            main = labels[np.flatnonzero(forced[chosen])[0]]
        else:
            main = np.argmax(np.bincount(labels))
        source = np.zeros(m, bool)
        source[chosen[labels == main]] = True
        goal = np.zeros(m, bool)
        goal[chosen[labels != main]] = True
        path = shortest_link(adjacency, source, goal)
        if path is None:
            raise InfeasibleError(
                "The chosen standpoints lie in different parts of the overlap graph and cannot "
                "be linked at this min_overlap_m."
            )
        chosen = np.union1d(chosen, path)
    return chosen


def prune(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix | None,
    chosen: NDArray[np.int64],
    forced: NDArray[np.bool_],
) -> NDArray[np.int64]:
    """Drop redundant standpoints (smallest scanned length first) while the plan stays valid."""
    chosen = np.unique(chosen)
    counts = _covered_counts(cover, chosen)
    own = cover[chosen] @ weight
    for u in chosen[np.argsort(own, kind="stable")]:
        if forced[u]:
            continue
        cols = cover.indices[cover.indptr[u] : cover.indptr[u + 1]]
        if np.any(counts[cols] <= 1):
            continue
        rest = chosen[chosen != u]
        if adjacency is not None and not is_connected(adjacency, rest):
            continue
        chosen = rest
        counts[cols] -= 1
    return chosen


def cover_then_repair(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix | None,
    forced: NDArray[np.bool_],
    *,
    allowed: NDArray[np.bool_] | None = None,
    scanners: sp.csc_matrix | None = None,
) -> NDArray[np.int64]:
    """The baseline on arrays: greedy cover, then (with ``adjacency``) repair, then prune.

    Parameters
    ----------
    cover : scipy.sparse.csr_matrix, shape (m, q), bool
        Candidate scans target piece.
    weight : ndarray, shape (q,)
        Target length of each piece, metres.
    adjacency : scipy.sparse.csr_matrix, shape (m, m), bool, or None
        Overlap graph; ``None`` for the plain cover. Must be connected on the candidates given
        (the caller passes one feasible component).
    forced : ndarray, shape (m,), bool
        Candidates that must be chosen.
    allowed : ndarray, shape (m,), bool, optional
        Only these candidates may be chosen (one feasible component of the overlap graph, which
        must hold the forced ones; the others are never picked and paths cannot leave it).
        Saves slicing large matrices to the component.
    scanners : scipy.sparse.csc_matrix, shape (m, q), bool, optional
        ``cover`` in CSC form, when the caller has it already.

    Returns
    -------
    ndarray, shape (k,), int64
        Chosen local row indices, sorted.
    """
    chosen = np.flatnonzero(forced).astype(np.int64)
    uncovered = _covered_counts(cover, chosen) == 0
    # Gains kept exactly and updated incrementally (each piece leaves them once, so the whole
    # loop costs one pass over the matrix): uncovered length in micrometres, ties broken by the
    # number of uncovered pieces, then by the lower index.
    w_um = np.rint(np.asarray(weight, float) * 1e6).astype(np.int64)
    # One exact int64 row sum (no int64 copy of the matrix): length·(q + 1) + count per piece.
    key = w_um * (cover.shape[1] + 1) + 1
    gain = row_sums(cover, np.where(uncovered, key, 0))
    if allowed is not None:
        gain[~np.asarray(allowed, bool)] = np.iinfo(np.int64).min // 2  # never picked
    scanners = cover.tocsc() if scanners is None else scanners
    while uncovered.any():
        best = int(np.argmax(gain))
        if gain[best] <= 0:
            raise ParameterError("A target piece has no candidate that scans it.")
        chosen = np.append(chosen, best)
        cols = cover.indices[cover.indptr[best] : cover.indptr[best + 1]]
        new = cols[uncovered[cols]]
        uncovered[new] = False
        if len(new):  # in place, exact, no scratch (the first pick alone has 12.7 M scanners)
            _drop_gains(scanners.indptr, scanners.indices, new, key, gain)
    if adjacency is not None:
        chosen = repair_connectivity(adjacency, chosen, forced)
    return prune(cover, weight, adjacency, chosen, forced)


def _grow(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix,
    start: NDArray[np.int64],
    forced: NDArray[np.bool_],
    scanners: sp.csc_matrix | None = None,
) -> NDArray[np.int64] | None:
    """Connect ``start`` (and the forced nodes), grow it into a cover, then prune.

    Each step adds the neighbour of the set with the largest uncovered target length (ties:
    more uncovered pieces, then the lower index), or, when no neighbour scans an uncovered
    piece, the shortest path to the nearest candidate that does. Gains are exact integers kept
    up to date as pieces are covered (as in :func:`cover_then_repair`); ``scanners`` is
    ``cover`` in CSC form, when the caller has it.
    """
    chosen = np.union1d(np.flatnonzero(forced), start).astype(np.int64)
    try:
        chosen = repair_connectivity(adjacency, chosen, forced)
    except InfeasibleError:
        return None
    m = cover.shape[0]
    scanners = cover.tocsc() if scanners is None else scanners
    uncovered = _covered_counts(cover, chosen) == 0
    key = np.rint(np.asarray(weight, float) * 1e6).astype(np.int64) * (cover.shape[1] + 1) + 1
    gain = row_sums(cover, np.where(uncovered, key, 0))
    inset = np.zeros(m, bool)
    near = np.zeros(m, bool)  # adjacent to the set (updated as nodes join)
    graph = sp.csr_matrix(adjacency)  # no copy for CSR
    g_ptr, g_idx = graph.indptr, graph.indices

    def join(nodes: NDArray[np.int64]) -> None:
        for a in nodes:
            inset[a] = True
            near[g_idx[g_ptr[a] : g_ptr[a + 1]]] = True
            cols = cover.indices[cover.indptr[a] : cover.indptr[a + 1]]
            new = cols[uncovered[cols]]
            uncovered[new] = False
            if len(new):
                _drop_gains(scanners.indptr, scanners.indices, new, key, gain)

    join(chosen)
    while uncovered.any():
        useful = gain > 0
        if not useful.any():
            return None
        cand = np.flatnonzero(near & ~inset & useful)
        if len(cand):
            add = cand[[int(np.argmax(gain[cand]))]]
        else:
            path = shortest_link(adjacency, inset, useful & ~inset)
            if path is None:
                return None
            add = path
        join(add)
    return prune(cover, weight, adjacency, np.flatnonzero(inset), forced)


def grow_connected(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix,
    forced: NDArray[np.bool_],
    seed: int | None = None,
    *,
    scanners: sp.csc_matrix | None = None,
) -> NDArray[np.int64] | None:
    """Grow one connected cover from ``seed`` (or from the forced nodes).

    ``scanners`` is ``cover`` in CSC form, when the caller has it. Returns the chosen local
    rows (sorted), or ``None`` when the seed's component cannot cover every target.
    """
    start = np.zeros(0, np.int64) if seed is None else np.array([seed], np.int64)
    if len(start) == 0 and not forced.any():
        raise ParameterError("grow_connected needs a seed or a forced candidate.")
    return _grow(cover, weight, adjacency, start, forced, scanners)


def improve_connected(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix,
    forced: NDArray[np.bool_],
    chosen: NDArray[np.int64],
    *,
    max_tries: int,
) -> NDArray[np.int64]:
    """Local search on a connected cover: drop one standpoint, repair, keep it if smaller.

    Tries the standpoints that scan the least target length alone first; stops after
    ``max_tries`` repairs or when no single drop helps. Returns a connected cover no larger
    than ``chosen``.
    """
    best = np.asarray(chosen, np.int64)
    scanners = cover.tocsc()
    tries = 0
    improved = True
    while improved and tries < max_tries:
        improved = False
        counts = _covered_counts(cover, best)
        sole = cover[best].multiply(counts == 1).tocsr()  # targets only this one scans
        own = sole @ weight
        for i in np.argsort(own, kind="stable"):
            u = best[i]
            if forced[u]:
                continue
            tries += 1
            got = _grow(cover, weight, adjacency, best[best != u], forced, scanners)
            if got is not None and len(got) < len(best):
                best = got
                improved = True
                break
            if tries >= max_tries:
                break
    return best


def best_connected_heuristic(
    cover: sp.csr_matrix,
    weight: NDArray[np.float64],
    adjacency: sp.csr_matrix,
    forced: NDArray[np.bool_],
) -> NDArray[np.int64] | None:
    """Smallest of :func:`grow_connected` from a few seeds and :func:`cover_then_repair`.

    ``adjacency`` may have several components; seeds are the scanners of the rarest target (or
    the forced nodes). Returns ``None`` when no connected cover was found.
    """
    results: list[NDArray[np.int64]] = []
    if forced.any():
        got = grow_connected(cover, weight, adjacency, forced, scanners=cover.tocsc())
        if got is not None:
            results.append(got)
    elif cover.shape[1]:
        csc = cover.tocsc()
        sizes = np.diff(csc.indptr)
        rare = int(np.argmin(sizes))
        seeds = csc.indices[csc.indptr[rare] : csc.indptr[rare + 1]]
        own = cover[seeds] @ weight
        for s in seeds[np.argsort(-own, kind="stable")][:MAX_SEEDS]:
            got = grow_connected(cover, weight, adjacency, forced, seed=int(s), scanners=csc)
            if got is not None:
                results.append(got)
    else:
        return np.zeros(0, np.int64)
    # The baseline inside one component (the first seed's, or the forced nodes').
    labels = connected_components(adjacency, directed=False)[1]
    for res in results[:1]:
        comp = np.flatnonzero(labels == labels[res[0]])
        local = cover_then_repair(
            cover[comp], weight, adjacency[comp][:, comp].tocsr(), forced[comp]
        )
        results.append(comp[local])
    if not results:
        return None
    return min(results, key=len)


def greedy_cover(
    problem: CoverProblem,
    *,
    connectivity: bool,
    report: ConnectivityReport | None = None,
    cover: sp.csr_matrix | None = None,
    adjacency: sp.csr_matrix | None = None,
    scanners: sp.csc_matrix | None = None,
) -> NDArray[np.int64]:
    """The greedy baseline on a :class:`CoverProblem` (see the module docstring).

    Parameters
    ----------
    problem : CoverProblem
    connectivity : bool
        Repair connectivity in the overlap graph after the greedy cover.
    report : ConnectivityReport, optional
        A precomputed :func:`~planner.network.connectivity.analyse_connectivity` of ``problem``.
    cover, adjacency, scanners : sparse matrices, optional
        Precomputed :func:`~planner.network.connectivity.target_matrix` (CSR),
        :func:`~planner.network.connectivity.overlap_adjacency` and the target matrix in CSC
        form (on large sites each costs seconds; :func:`planner.network.milp.solve_network`
        builds them once).

    Returns
    -------
    ndarray, shape (k,), int64
        Chosen rows of the problem, sorted; includes every pinned row.

    Raises
    ------
    ParameterError
        A target piece has no scanner (the problem was built wrongly).
    InfeasibleError
        With connectivity, no connected cover exists (message as from
        :func:`planner.network.connectivity.analyse_connectivity`).
    """
    cover = target_matrix(problem) if cover is None else cover
    scanners = cover.tocsc() if scanners is None else scanners
    if np.any(np.diff(scanners.indptr) == 0):
        raise ParameterError(
            "A target wall piece has no candidate that scans it; the CoverProblem lists as "
            "targets only pieces some candidate scans (rebuild it with planner.coverage.pieces)."
        )
    n = problem.n_candidates
    weight = problem.piece_target_length_m[problem.targets].astype(np.float64)
    forced = np.zeros(n, bool)
    forced[problem.pinned] = True
    if not connectivity:
        return cover_then_repair(cover, weight, None, forced, scanners=scanners).astype(np.int64)
    if adjacency is None:
        adjacency = overlap_adjacency(problem)
    if report is None:
        report = analyse_connectivity(problem, cover=cover, adjacency=adjacency)
    if not report.feasible:
        raise InfeasibleError(report.message)
    labels = report.component
    comps = report.feasible_components
    sizes = np.bincount(labels)[comps]
    results = []
    for c in comps[np.argsort(-sizes, kind="stable")][:MAX_COMPONENTS]:
        # The whole matrices with the other components masked: a component is closed under
        # the paths of the repair, and slicing the matrices costs more than the greedy.
        chosen = cover_then_repair(
            cover, weight, adjacency, forced, allowed=labels == c, scanners=scanners
        )
        results.append(chosen)
    return np.sort(min(results, key=len)).astype(np.int64)
