"""Overlap-graph analysis: can *any* registrable network scan every target wall?

The overlap graph ``G_L`` has one node per candidate of a
:class:`~planner.network.problem.CoverProblem`
and an edge ``{u, v}`` when ``overlap_m[u, v] >= L`` (``L = min_overlap_m``). A *connected
cover* is a set of candidates that scans every target piece and induces a connected subgraph of
``G_L`` (every scan can be chained to every other one by ICP registrations).

Exact feasibility test
    A connected set lies inside one connected component of ``G_L``. Adding nodes of the same
    component never disconnects it, so a connected cover exists **iff** some component ``K``
    scans every target piece and holds every pinned candidate (take ``K`` itself). This costs
    one ``connected_components`` call and one sparse product.

Largest connectable overlap ``L*``
    Feasibility is monotone in ``L``: ``G_L'`` is a subgraph of ``G_L`` for ``L' > L``. Hence
    there is a largest ``L*`` with a feasible ``G_L*``, and it is one of the edge weights (the
    bottleneck edge of a maximum spanning forest of the covering component). It is found by
    bisection over the distinct overlap values of a maximum spanning forest (whose thresholded
    components are those of the thresholded graph) with the exact test above. When one
    candidate alone scans every target (and there is at most one pinned candidate, which is
    that one), no edge is needed and ``L* = inf``.

Unlinked groups
    When no component is feasible, each component ``K_i`` scans a set ``T_i`` of target pieces.
    The *groups* reported are the distinct inclusion-maximal sets ``T_i``, largest first: each
    group can be scanned by one registrable network, and no registrable network scans two
    groups completely (otherwise the union would lie in some ``T_k`` and the groups would not
    be maximal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

from planner.network.problem import CoverProblem

#: Tolerance on ``overlap_m >= min_overlap_m`` (the same as :meth:`CoverProblem.edges`), metres.
EDGE_TOLERANCE_M = 1e-9
#: Groups listed by name in an infeasibility message (the rest are summarised).
MESSAGE_GROUPS = 6


@dataclass(frozen=True, slots=True, eq=False)
class ConnectivityReport:
    """Result of :func:`analyse_connectivity`.

    Attributes
    ----------
    feasible : bool
        A connected cover exists at the problem's ``min_overlap_m``.
    component : ndarray, shape (n,), int64
        Connected component of each candidate in the overlap graph.
    feasible_components : ndarray, shape (k,), int64
        Labels of the components that scan every target and hold every pinned candidate.
    max_connectable_overlap_m : float or None
        Largest ``min_overlap_m`` at which a connected cover exists, metres; ``inf`` when one
        candidate scans everything alone; ``None`` when not even ``min_overlap_m`` just above
        zero links the targets (candidates that share no wall at all).
    unlinked : list of ndarray (int64)
        When infeasible: the inclusion-maximal sets of target pieces (indices into the
        problem's pieces) that one component can scan, largest target length first. Empty
        when feasible.
    message : str
        Human explanation (empty when feasible).
    """

    feasible: bool
    component: NDArray[np.int64]
    feasible_components: NDArray[np.int64]
    max_connectable_overlap_m: float | None
    unlinked: list[NDArray[np.int64]]
    message: str


def overlap_adjacency(
    problem: CoverProblem,
    *,
    min_overlap_m: float | None = None,
    rows: NDArray[np.int64] | None = None,
) -> sp.csr_matrix:
    """Boolean adjacency of the overlap graph.

    Parameters
    ----------
    problem : CoverProblem
    min_overlap_m : float, optional
        Threshold in metres (default: the problem's).
    rows : ndarray, shape (m,), int64, optional
        Restrict to these candidates (the result is indexed ``0..m-1`` in this order).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (m, m), bool
        Symmetric, no diagonal; edges as in :meth:`CoverProblem.edges`.
    """
    threshold = problem.min_overlap_m if min_overlap_m is None else float(min_overlap_m)
    ov = sp.csr_matrix(problem.overlap_m if rows is None else problem.overlap_m[rows][:, rows])
    m = ov.shape[0]
    # The upper triangle's entries over the threshold, straight into CSR (no COO round trip:
    # 4x faster on Helsinki 300 m, 13 M stored overlaps), then symmetrised.
    row = np.repeat(np.arange(m), np.diff(ov.indptr))
    keep = (ov.indices > row) & (ov.data >= threshold - EDGE_TOLERANCE_M)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(row[keep], minlength=m))])
    upper = sp.csr_matrix(
        (np.ones(int(keep.sum()), dtype=bool), ov.indices[keep], indptr), shape=(m, m)
    )
    adj = sp.csr_matrix(upper + upper.T)
    adj.sort_indices()
    return adj


def target_matrix(problem: CoverProblem) -> sp.csr_matrix:
    """``scan[:, targets]`` as a boolean CSR matrix, shape (n, r)."""
    return sp.csr_matrix(problem.scan[:, problem.targets], dtype=bool)


def _component_cover(labels: NDArray[np.int64], n_comp: int, cover: sp.csr_matrix) -> sp.csr_matrix:
    """Which targets each component scans: boolean (n_comp x r)."""
    n = len(labels)
    member = sp.csr_matrix((np.ones(n, bool), (labels, np.arange(n))), shape=(n_comp, n))
    out = sp.csr_matrix(member @ sp.csr_matrix(cover, dtype=bool))  # boolean product: OR
    out.eliminate_zeros()
    return out


def _feasible_components(
    adjacency: sp.csr_matrix, cover: sp.csr_matrix, pinned: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], sp.csr_matrix]:
    """Component labels, labels of the feasible components, component x target cover."""
    n_comp, raw = connected_components(adjacency, directed=False)
    labels: NDArray[np.int64] = np.asarray(raw, dtype=np.int64)
    comp_cover = _component_cover(labels, n_comp, cover)
    counts = np.diff(comp_cover.indptr)
    ok = counts == cover.shape[1]
    if len(pinned):
        pin_labels = np.unique(labels[pinned])
        only = np.zeros(n_comp, bool)
        if len(pin_labels) == 1:
            only[pin_labels[0]] = True
        ok &= only
    return labels, np.flatnonzero(ok).astype(np.int64), comp_cover


def _single_candidate_suffices(problem: CoverProblem, cover: sp.csr_matrix) -> bool:
    """One candidate scans every target and is the only pinned one (if any)."""
    r = cover.shape[1]
    full = np.flatnonzero(np.diff(cover.indptr) == r)
    pinned = np.unique(problem.pinned)
    if len(pinned) > 1:
        return False
    if len(pinned) == 1:
        return bool(np.isin(pinned[0], full))
    return len(full) > 0


def maximum_spanning_forest(problem: CoverProblem) -> tuple[NDArray[np.int64], NDArray]:
    """Edges ``(k, 2)`` and overlaps ``(k,)`` (metres) of a maximum spanning forest of the
    graph of all positive overlaps.

    For every threshold ``L`` the components of ``{e : overlap(e) >= L}`` are those of the forest
    edges with ``overlap >= L`` (cut property), so feasibility questions over all thresholds
    can be answered on ``n - 1`` edges.
    """
    n = problem.n_candidates
    upper = sp.triu(problem.overlap_m, k=1).tocoo()
    pos = upper.data > 0
    r, c, w = upper.row[pos].astype(np.int64), upper.col[pos].astype(np.int64), upper.data[pos]
    if len(w) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    flipped = sp.csr_matrix(((w.max() + 1.0) - w, (r, c)), shape=(n, n))
    tree = minimum_spanning_tree(flipped).tocoo()
    a = np.minimum(tree.row, tree.col).astype(np.int64)
    b = np.maximum(tree.row, tree.col).astype(np.int64)
    # Exact overlaps of the forest edges (look them up instead of un-flipping the weights).
    keys = r * n + c
    order = np.argsort(keys)
    at = order[np.searchsorted(keys[order], a * n + b)]
    return np.stack([a, b], axis=1), w[at]


def max_connectable_overlap(
    problem: CoverProblem, *, cover: sp.csr_matrix | None = None
) -> float | None:
    """Largest ``min_overlap_m`` (metres) at which a connected cover exists.

    See the module docstring for the argument. Returns ``inf`` when a single candidate
    suffices and ``None`` when no positive threshold links the targets. ``cover``: the
    :func:`target_matrix` of ``problem`` when the caller has it already.
    """
    cover = target_matrix(problem) if cover is None else cover
    if _single_candidate_suffices(problem, cover):
        return math.inf
    edges, weight = maximum_spanning_forest(problem)
    values = np.unique(weight)
    if len(values) == 0:
        return None
    n = problem.n_candidates
    pinned = np.unique(problem.pinned)

    def feasible(threshold: float) -> bool:
        e = edges[weight >= threshold - EDGE_TOLERANCE_M]
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        return len(_feasible_components(adj, cover, pinned)[1]) > 0

    # Bisection for the last index i with feasible(values[i]) (monotone: True ... True False).
    if not feasible(float(values[0])):
        return None
    lo, hi = 0, len(values) - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if feasible(float(values[mid])):
            lo = mid
        else:
            hi = mid - 1
    return float(values[lo])


def _maximal_groups(comp_cover: sp.csr_matrix, targets: NDArray[np.int64]) -> list[NDArray]:
    """Distinct inclusion-maximal rows of a boolean (components x targets) matrix."""
    nonempty = np.flatnonzero(np.diff(comp_cover.indptr) > 0)
    rows = comp_cover[nonempty].astype(np.float64).tocsr()
    if rows.shape[0] == 0:
        return []
    size = np.diff(rows.indptr).astype(np.float64)
    inter = (rows @ rows.T).tocoo()
    # i is contained in j when |T_i & T_j| == |T_i|; strict, or equal with j < i (dedupe).
    sub = (inter.row != inter.col) & np.isclose(inter.data, size[inter.row])
    equal = sub & np.isclose(size[inter.row], size[inter.col])
    dominated = sub & (~equal | (inter.col < inter.row))
    drop = np.zeros(rows.shape[0], bool)
    drop[inter.row[dominated]] = True
    keep = np.flatnonzero(~drop)
    return [targets[rows[int(i)].indices].astype(np.int64) for i in keep]


def analyse_connectivity(
    problem: CoverProblem,
    *,
    with_lstar: bool = True,
    cover: sp.csr_matrix | None = None,
    adjacency: sp.csr_matrix | None = None,
) -> ConnectivityReport:
    """Exact test whether a connected cover exists, with an explanation when it does not.

    Parameters
    ----------
    problem : CoverProblem
    with_lstar : bool
        Also compute ``max_connectable_overlap_m`` when feasible.
    cover, adjacency : scipy.sparse.csr_matrix, optional
        :func:`target_matrix` and :func:`overlap_adjacency` of ``problem`` when the caller has
        them already (seconds each on large sites).

    Returns
    -------
    ConnectivityReport
        ``max_connectable_overlap_m`` is computed when infeasible, and when feasible only with
        ``with_lstar`` (a bisection over the overlap values; 9 s on Helsinki 300 m, so the
        solver computes it after its first plan); ``unlinked`` and ``message`` only when
        infeasible.
    """
    cover = target_matrix(problem) if cover is None else cover
    pinned = np.unique(problem.pinned)
    adj = overlap_adjacency(problem) if adjacency is None else adjacency
    labels, feasible, comp_cover = _feasible_components(adj, cover, pinned)
    if len(feasible):
        lstar = max_connectable_overlap(problem, cover=cover) if with_lstar else None
        return ConnectivityReport(True, labels, feasible, lstar, [], "")
    lstar = max_connectable_overlap(problem, cover=cover)
    groups = _maximal_groups(comp_cover, problem.targets)
    length = problem.piece_target_length_m
    groups.sort(key=lambda g: -float(length[g].sum()))
    total = float(length[problem.targets].sum())
    lmin = problem.min_overlap_m
    if lstar is None:
        advice = (
            "No positive min_overlap_m links them: some parts of the site share no scanned "
            "wall at all; plan them separately or add candidates (e.g. relax clearance)."
        )
    else:
        advice = (
            f"The largest min_overlap_m at which one registrable network "
            f"{'holds the pins and ' if len(pinned) else ''}scans all target walls is "
            f"{lstar:.2f} m; lower --min-overlap-m to at most that, or plan without "
            "connectivity (--no-connectivity)."
        )
    head = f"Connectivity is infeasible at min_overlap_m = {lmin:g} m: "
    covers_all = np.diff(comp_cover.indptr) == cover.shape[1]
    if covers_all.any():
        # Only the pins are the problem: the walls alone could be scanned by one network.
        rows = ", ".join(str(int(p)) for p in pinned[:10])
        message = (
            head + f"the pinned standpoints (rows {rows}) cannot all be part of one network "
            f"whose neighbours share at least {lmin:g} m of scanned wall (they lie in different "
            "parts of the overlap graph, or apart from every part that scans all walls). "
            "Remove or move a pin. " + advice
        )
        return ConnectivityReport(False, labels, feasible, lstar, groups, message)
    parts = [
        f"group {i + 1}: {len(g)} wall pieces, {float(length[g].sum()):.1f} m"
        for i, g in enumerate(groups[:MESSAGE_GROUPS])
    ]
    if len(groups) > MESSAGE_GROUPS:
        parts.append(f"and {len(groups) - MESSAGE_GROUPS} smaller groups")
    message = (
        head + f"no set of standpoints linked pairwise by at least {lmin:g} m of shared "
        f"scanned wall can scan all {len(problem.targets)} target wall pieces ({total:.1f} m). "
        f"The target walls fall into {len(groups)} groups that cannot be linked (each can be "
        "scanned by one registrable network, no network scans two of them): "
        + "; ".join(parts)
        + ". "
        + (
            "The pinned standpoints also lie in different parts of the overlap graph. "
            if len(pinned) and len(np.unique(labels[pinned])) > 1
            else ""
        )
        + advice
    )
    return ConnectivityReport(False, labels, feasible, lstar, groups, message)
