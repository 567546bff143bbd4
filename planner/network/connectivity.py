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
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import minimum_spanning_tree

from planner.errors import ParameterError
from planner.network.problem import EDGE_TOLERANCE_M, CoverProblem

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
    # The upper triangle's entries over the threshold, mirrored, straight into CSR by a numba
    # pass (no row-index, mask or transposed copies: 171 MiB of scratch on Helsinki 300 m, 13 M
    # stored overlaps); then summed (duplicates) and sorted as upper + upper.T would be.
    indptr, indices = _mirrored_upper(ov.indptr, ov.indices, ov.data, threshold - EDGE_TOLERANCE_M)
    adj = sp.csr_matrix((np.ones(len(indices), dtype=bool), indices, indptr), shape=(m, m))
    adj.sum_duplicates()  # sorts the rows' indices; duplicates only from duplicate stored pairs
    adj.sort_indices()
    return adj


@numba.njit(cache=True)
def _mirrored_upper(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    data: NDArray[np.float64],
    threshold: float,
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """CSR pattern (unsorted rows) of ``{(i, j), (j, i) : j > i, data >= threshold}``."""
    m = len(indptr) - 1
    deg = np.zeros(m + 1, np.int64)
    for i in range(m):
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if j > i and data[k] >= threshold:
                deg[i + 1] += 1
                deg[j + 1] += 1
    out_ptr = np.cumsum(deg)
    fill = out_ptr[:-1].copy()
    out = np.empty(out_ptr[-1], np.int32)
    for i in range(m):
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if j > i and data[k] >= threshold:
                out[fill[i]] = j
                fill[i] += 1
                out[fill[j]] = i
                fill[j] += 1
    return out_ptr, out


def target_matrix(problem: CoverProblem) -> sp.csr_matrix:
    """``scan[:, targets]`` as a boolean CSR matrix, shape (n, r)."""
    return sp.csr_matrix(problem.scan[:, problem.targets], dtype=bool)


def component_labels(adjacency: sp.csr_matrix) -> tuple[int, NDArray[np.int64]]:
    """Connected components of a graph taken as undirected: ``(count, labels)``.

    The same as ``scipy.sparse.csgraph.connected_components(adjacency, directed=False)``
    (components numbered in the order of their lowest node; every stored entry is an edge,
    explicit zeros too, as scipy's csgraph takes them), by union-find: scipy symmetrises a
    float64 copy of the graph first (139 MiB for the 6 M stored entries of the Helsinki 300 m
    overlap graph at 30 m).

    Parameters
    ----------
    adjacency : scipy.sparse.csr_matrix, shape (n, n)
        Any sparse format is accepted (converted to CSR).

    Returns
    -------
    (int, ndarray of shape (n,), int64)
    """
    g = sp.csr_matrix(adjacency)  # no copy for CSR
    n = int(g.shape[0])
    if g.shape != (n, n):
        raise ParameterError(
            f"component_labels needs a square adjacency matrix, got shape {g.shape}."
        )
    labels = _union_find_labels(g.indptr, g.indices)
    return (int(labels.max()) + 1 if n else 0), labels


@numba.njit(cache=True)
def _union_find_labels(
    indptr: NDArray[np.integer[Any]], indices: NDArray[np.integer[Any]]
) -> NDArray[np.int64]:
    n = len(indptr) - 1
    parent = np.arange(n)
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            a = i
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            b = indices[k]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                if a < b:
                    parent[b] = a
                else:
                    parent[a] = b
    labels = np.empty(n, np.int64)
    root_label = np.full(n, -1, np.int64)
    count = 0
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        if root_label[r] < 0:
            root_label[r] = count
            count += 1
        labels[i] = root_label[r]
    return labels


def component_cover(labels: NDArray[np.int64], n_comp: int, cover: sp.csr_matrix) -> sp.csr_matrix:
    """Which targets each component scans.

    The boolean product ``member @ cover`` without its scratch: scipy sizes that product's
    output by an upper bound, one entry per stored entry of ``cover`` (144 MiB on Helsinki
    300 m); two numba passes over the rows grouped by component need ``O(n + r)``.

    Parameters
    ----------
    labels : ndarray, shape (n,), int64
        Component of each row, ``0 .. n_comp - 1``.
    n_comp : int
        Number of components.
    cover : scipy.sparse.csr_matrix, shape (n, r)
        Rows scan columns (stored nonzero entries; explicit zeros are not scans).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n_comp, r), bool
        Sorted rows: the columns some row of the component scans.
    """
    ptr, idx = _scan_by_component(labels, n_comp, cover, pattern=True)
    return sp.csr_matrix((np.ones(len(idx), dtype=bool), idx, ptr), shape=(n_comp, cover.shape[1]))


def _scan_by_component(
    labels: NDArray[np.int64], n_comp: int, cover: sp.csr_matrix, *, pattern: bool
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """:func:`_components_scan` on ``cover``'s rows grouped by component (see there)."""
    m = sp.csr_matrix(cover)
    nonzero = m.data if m.data.dtype == np.bool_ else m.data != 0  # no copy for bool
    order = np.argsort(labels, kind="stable")
    return _components_scan(
        m.indptr,
        m.indices,
        nonzero,
        np.asarray(labels, np.int64),
        order,
        n_comp,
        m.shape[1],
        pattern,
    )


@numba.njit(cache=True)
def _components_scan(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    nonzero: NDArray[np.bool_],
    labels: NDArray[np.int64],
    order: NDArray[np.int64],
    n_comp: int,
    n_cols: int,
    pattern: bool,
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """CSR pattern of the columns each component's rows hit (rows of ``order``, by label);
    without ``pattern`` only the row pointers (distinct columns per component)."""
    stamp = np.full(n_cols, -1, np.int64)
    count = np.zeros(n_comp + 1, np.int64)
    for i in order:
        c = labels[i]
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if nonzero[k] and stamp[j] != c:
                stamp[j] = c
                count[c + 1] += 1
    ptr = np.cumsum(count)
    if not pattern:
        return ptr, np.empty(0, np.int32)
    out = np.empty(ptr[-1], np.int32)
    fill = ptr[:-1].copy()
    stamp[:] = -1
    for i in order:
        c = labels[i]
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            if nonzero[k] and stamp[j] != c:
                stamp[j] = c
                out[fill[c]] = j
                fill[c] += 1
    for c in range(n_comp):
        out[ptr[c] : ptr[c + 1]].sort()
    return ptr, out


def _feasible_components(
    adjacency: sp.csr_matrix, cover: sp.csr_matrix, pinned: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], sp.csr_matrix]:
    """Component labels, labels of the feasible components, component x target cover."""
    n_comp, labels = component_labels(adjacency)
    comp_cover = component_cover(labels, n_comp, cover)
    ok = _feasible_mask(labels, n_comp, np.diff(comp_cover.indptr), cover.shape[1], pinned)
    return labels, np.flatnonzero(ok).astype(np.int64), comp_cover


def _any_feasible(
    adjacency: sp.csr_matrix, cover: sp.csr_matrix, pinned: NDArray[np.int64]
) -> bool:
    """Whether a component is feasible (as :func:`_feasible_components`, counts only)."""
    n_comp, labels = component_labels(adjacency)
    counts = _scan_by_component(labels, n_comp, cover, pattern=False)[0]
    return bool(_feasible_mask(labels, n_comp, np.diff(counts), cover.shape[1], pinned).any())


def _feasible_mask(
    labels: NDArray[np.int64],
    n_comp: int,
    counts: NDArray[np.int64],
    r: int,
    pinned: NDArray[np.int64],
) -> NDArray[np.bool_]:
    """Components that scan all ``r`` targets (``counts`` distinct each) and hold every pin."""
    ok = counts == r
    if len(pinned):
        pin_labels = np.unique(labels[pinned])
        only = np.zeros(n_comp, bool)
        if len(pin_labels) == 1:
            only[pin_labels[0]] = True
        ok &= only
    return ok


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


def maximum_spanning_forest(
    problem: CoverProblem, *, at_least_m: float = 0.0
) -> tuple[NDArray[np.int64], NDArray]:
    """Edges ``(k, 2)`` and overlaps ``(k,)`` (metres) of a maximum spanning forest of the
    graph of all positive overlaps (of at least ``at_least_m`` metres, when given).

    For every threshold ``L`` (``>= at_least_m``) the components of ``{e : overlap(e) >= L}``
    are those of the forest edges with ``overlap >= L`` (cut property), so feasibility
    questions over all thresholds can be answered on ``n - 1`` edges.
    """
    n = problem.n_candidates
    ov = sp.csr_matrix(problem.overlap_m)
    floor = max(float(at_least_m), 0.0)  # > 0 is required as well
    # The positive upper-triangle entries, flipped to (max + 1) - overlap, straight into CSR
    # by numba passes: the same matrix as through sp.triu and COO (row-major, each row in its
    # stored order), without their copies (485 MiB of scratch on Helsinki 300 m).
    count, top = _upper_positive_stats(ov.indptr, ov.indices, ov.data, floor)
    if count == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    indptr, indices, data = _flipped_upper(ov.indptr, ov.indices, ov.data, count, top + 1.0, floor)
    flipped = sp.csr_matrix((data, indices, indptr), shape=(n, n))
    flipped.sum_duplicates()  # as the COO -> CSR conversion did (no-op on canonical rows)
    tree = minimum_spanning_tree(flipped, overwrite=True).tocoo()
    del flipped, data, indices
    a = np.minimum(tree.row, tree.col).astype(np.int64)
    b = np.maximum(tree.row, tree.col).astype(np.int64)
    # Exact overlaps of the forest edges (look them up instead of un-flipping the weights).
    return np.stack([a, b], axis=1), _stored_positive(ov.indptr, ov.indices, ov.data, a, b)


@numba.njit(cache=True)
def _upper_positive_stats(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    data: NDArray[np.float64],
    floor: float,
) -> tuple[int, float]:
    """Number and largest value of the stored entries ``(i, j)``, ``j > i``, ``data > 0``,
    ``data >= floor``."""
    count = 0
    top = -np.inf
    for i in range(len(indptr) - 1):
        for k in range(indptr[i], indptr[i + 1]):
            if indices[k] > i and data[k] > 0 and data[k] >= floor:
                count += 1
                top = max(top, data[k])
    return count, top


@numba.njit(cache=True)
def _flipped_upper(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    data: NDArray[np.float64],
    count: int,
    base: float,
    floor: float,
) -> tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.float64]]:
    """CSR of ``base - data`` over the entries counted by :func:`_upper_positive_stats`."""
    n = len(indptr) - 1
    out_ptr = np.zeros(n + 1, np.int64)
    out_idx = np.empty(count, np.int32)
    out_val = np.empty(count, np.float64)
    p = 0
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            if indices[k] > i and data[k] > 0 and data[k] >= floor:
                out_idx[p] = indices[k]
                out_val[p] = base - data[k]
                p += 1
        out_ptr[i + 1] = p
    return out_ptr, out_idx, out_val


@numba.njit(cache=True)
def _stored_positive(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    data: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
) -> NDArray[np.float64]:
    """The first stored positive value at ``(a[e], b[e])`` for each ``e``."""
    out = np.full(len(a), np.nan)
    for e in range(len(a)):
        for k in range(indptr[a[e]], indptr[a[e] + 1]):
            if indices[k] == b[e] and data[k] > 0:
                out[e] = data[k]
                break
    return out


def max_connectable_overlap(
    problem: CoverProblem,
    *,
    cover: sp.csr_matrix | None = None,
    feasible_at_m: float | None = None,
) -> float | None:
    """Largest ``min_overlap_m`` (metres) at which a connected cover exists.

    See the module docstring for the argument. Returns ``inf`` when a single candidate
    suffices and ``None`` when no positive threshold links the targets. ``cover``: the
    :func:`target_matrix` of ``problem`` when the caller has it already. ``feasible_at_m``: a
    ``min_overlap_m`` at which a connected cover is known to exist (e.g. the problem's own,
    after :func:`analyse_connectivity` said so); the answer is then at least that, and only
    the pairs overlapping at least that much enter the spanning forest (same answer, less
    work; a wrong claim is detected and answered from every positive overlap).
    """
    cover = target_matrix(problem) if cover is None else cover
    if _single_candidate_suffices(problem, cover):
        return math.inf
    floor = 0.0 if feasible_at_m is None else max(0.0, float(feasible_at_m) - EDGE_TOLERANCE_M)
    edges, weight = maximum_spanning_forest(problem, at_least_m=floor)
    n = problem.n_candidates
    pinned = np.unique(problem.pinned)

    def feasible(threshold: float) -> bool:
        e = edges[weight >= threshold - EDGE_TOLERANCE_M]
        adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        return _any_feasible(adj, cover, pinned)

    values = np.unique(weight)
    if len(values) == 0 or not feasible(float(values[0])):
        if floor > 0:  # the caller's "feasible at" was wrong: answer from every positive overlap
            return max_connectable_overlap(problem, cover=cover)
        return None
    # Bisection for the last index i with feasible(values[i]) (monotone: True ... True False).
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
