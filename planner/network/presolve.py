"""Optimality-preserving reductions of the standpoint-network problem.

Notation: ``V`` candidates, ``R`` target pieces, ``Scan(t) ⊆ V`` the candidates that scan
piece ``t``, ``T_u ⊆ R`` the targets candidate ``u`` scans, ``F ⊆ V`` the *forced* candidates
(pinned by the user, or fixed below), ``G`` the overlap graph with neighbourhoods ``N(u)`` and
``N[u] = N(u) ∪ {u}``. "Solution" means a cover (every target scanned, ``F`` chosen) that, with
connectivity, induces a connected subgraph of ``G``. Every rule keeps at least one optimal
solution, so the optimum of the reduced problem equals the original one.

Rules, applied in rounds until nothing changes:

P1. *Covered pieces*: a target scanned by a forced candidate is dropped (it is covered in every
    solution).
P2. *Identical pieces* (``Scan(t) = Scan(t')``): keep one (the lower index).
P3. *Dominated pieces*: if ``Scan(t') ⊊ Scan(t)``, covering ``t'`` covers ``t``: drop ``t``.
    P2/P3 use the strict order "``Scan(t') ⊊ Scan(t)``, or equal and ``t'`` first", so every
    dropped piece is implied by a kept one. They are found in two stages: comparisons of
    neighbouring pieces in index order (pieces along a wall differ by one critical point, so
    this removes most of them in a few linear passes), then batches of the remaining pieces in
    increasing ``|Scan|`` against the already-kept ones (:func:`containment_pairs`).
P4. *Sole scanners*: if ``Scan(t) = {u}`` then ``u`` is in every solution: force ``u``.
P5. *Dominated candidates without connectivity*: if ``T_u ⊆ T_v`` (``u ≠ v``, ``u`` not forced;
    ties broken by index), replacing ``u`` by ``v`` in any solution keeps it a cover of no
    larger size, so drop ``u``. Candidates scanning no remaining target are dropped too.
P6. *Dominated candidates with connectivity, by scans*: ``u`` with ``scan[u] ⊆ scan[v]`` over
    **every** piece (targets or not) is dominated. Proof: ``T_u ⊆ T_v``, and ``overlap(u, w) <=
    overlap(v, w)`` for every ``w`` (``overlap = scan · diag(length) · scanᵀ``), so every edge
    ``{u, w}`` of ``G`` gives an edge ``{v, w}``: ``N(u) ⊆ N[v]`` and P7 applies. P7 tests that
    weaker condition on the graph itself, so it drops everything P6 drops (and more); it is
    implemented through P7. (:func:`planner.coverage.pieces.cover_problem` already removes these
    candidates from exact intervals before the problem reaches us.)
P7. *Dominated candidates with connectivity, by neighbourhoods*: drop ``u`` (not forced) when
    some ``v`` that is not dropped in the same round has ``T_u ⊆ T_v`` and ``N(u) ⊆ N[v]``.
    Proof: let ``S`` be an optimal solution with ``u ∈ S``. If ``v ∈ S`` put ``S' = S \\ {u}``,
    else ``S' = S \\ {u} ∪ {v}``; ``|S'| <= |S|``. ``S'`` covers every target (``T_u ⊆ T_v``)
    and keeps ``F``. Every component of ``G[S \\ {u}]`` contains a neighbour ``w`` of ``u``
    (``S`` is connected), and ``w ∈ N(u) ⊆ N[v]``, so ``w = v`` or ``w`` is adjacent to ``v``:
    ``S'`` is connected. (If ``S = {u}`` then ``S' = {v}``.) Repeating the swap for every
    dropped node of ``S`` gives an optimal solution avoiding them, as long as every witness
    ``v`` survives the round; we only use witnesses that are themselves undominated (or
    forced). The relation is not transitive, so later rounds recompute it on the smaller graph.
    A candidate that is isolated in ``G`` and scans no remaining target is useless (it could only
    be a one-node solution covering nothing) and is dropped as well.

    P5 and P7 are found in two stages too: candidates next to each other in index order (grid
    neighbours along a grid row, whose scans differ little) in cheap linear passes, with the
    same witness rule applied sequentially; then all pairs (:func:`containment_pairs`).
P8. *Components* (connectivity): a connected solution lies inside one component of the graph on
    the remaining candidates; components that miss a remaining target or a forced candidate
    are dropped.

Each rule may be applied partially (large instances skip the most expensive comparisons when
their estimated work exceeds a budget, and the rounds stop when the all-pairs candidate step
removes less than 1 % of the candidates; budgets are deterministic work counts, not times),
which never affects exactness, only the size of the reduced model.

Mapping back is trivial: the reduced problem's candidates are a subset of the original ones
(``rows``) and ``forced`` ones stay in the model with ``x = 1``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, cast

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.errors import InfeasibleError, ParameterError
from planner.network.connectivity import (
    component_cover,
    component_labels,
    overlap_adjacency,
    target_matrix,
)
from planner.network.problem import CoverProblem

#: Use dense float32 products when ``rows_a * rows_b * columns`` is at most this (flops).
DENSE_FLOPS = 4e9
#: ... and the dense operands have at most this many entries each.
DENSE_ENTRIES = 3e7
#: Skip a sparse containment search that would test more than this many pairs of rows (about
#: 0.2 µs a pair on the 2-core reference machine: Helsinki 300 m tests at most 2 M).
SPARSE_WORK = 1e8
#: Passes of the neighbouring-pieces stage of P2/P3.
MAX_NEIGHBOUR_PASSES = 1000
#: Run the batched stage of P2/P3 only on at most this many pieces (a later round, after
#: candidates were dropped, usually gets below it).
MAX_STAGE2_PIECES = 6000
#: Stop after a round whose all-pairs candidate dominance removed fewer than this fraction of
#: the candidates (the remaining rounds cost about as much and gain little).
MIN_ROUND_GAIN = 0.01
#: Upper bound on presolve rounds (each round removes something, so this is only a guard).
MAX_ROUNDS = 100

_NO_SCANNER = (
    "A target wall piece has no candidate that scans it; the CoverProblem lists as targets only "
    "pieces some candidate scans (rebuild it with planner.coverage.pieces)."
)


@dataclass(frozen=True, slots=True, eq=False)
class ExcessRow:
    """The excess-length inequality (12) of :mod:`planner.network.milp` on a reduced problem.

    ``Σ_i coef_m[i] · x_i >= rhs_m`` over the reduced problem's candidates; built by
    :func:`planner.network.bounds.excess_row` (proof there).

    Attributes
    ----------
    coef_m : ndarray, shape (m,)
        ``s_i − L'``: wall length candidate ``i`` scans (every wall) minus the guaranteed
        overlap ``L'`` of an edge, metres (may be negative).
    rhs_m : float
        ``W − L'``: wall length every solution scans minus ``L'``, metres.
    overlap_m : float
        ``L'``, metres: the smallest shared scanned length of an edge (never above
        ``min_overlap_m``).
    """

    coef_m: NDArray[np.float64]
    rhs_m: float
    overlap_m: float

    def restrict(self, rows: NDArray[np.int64]) -> ExcessRow:
        """The row on the candidates ``rows`` (local indices) of a sub-problem.

        Valid for every sub-problem whose solutions are solutions of this one (LNS steps).
        """
        return ExcessRow(coef_m=self.coef_m[rows], rhs_m=self.rhs_m, overlap_m=self.overlap_m)


@dataclass(frozen=True, slots=True, eq=False)
class Presolved:
    """The reduced problem.

    Attributes
    ----------
    rows : ndarray, shape (m,), int64
        Candidates (rows of the original :class:`CoverProblem`) kept, ascending.
    forced : ndarray, shape (m,), bool
        Kept candidate must be chosen (pinned, or the only scanner of a piece).
    targets : ndarray, shape (q,), int64
        Pieces (indices into the problem's pieces) still to be covered.
    cover : scipy.sparse.csr_matrix, shape (m, q), bool
        ``cover[i, j]``: candidate ``rows[i]`` scans piece ``targets[j]``.
    weight_m : ndarray, shape (q,)
        Target length of each remaining piece, metres.
    adjacency : scipy.sparse.csr_matrix, shape (m, m), bool, or None
        Overlap graph on the kept candidates (``None`` without connectivity).
    connectivity : bool
        Whether the reductions were the connectivity-safe ones.
    stats : dict
        ``candidates_before/after``, ``pieces_before/after``, ``edges_before/after``,
        ``fixed`` (forced candidates after presolve), ``rounds``, ``seconds``.
    excess : ExcessRow or None
        The excess-length row (12) when the connected models should carry it
        (:func:`planner.network.bounds.excess_row`); ``None``: not used.
    """

    rows: NDArray[np.int64]
    forced: NDArray[np.bool_]
    targets: NDArray[np.int64]
    cover: sp.csr_matrix
    weight_m: NDArray[np.float64]
    adjacency: sp.csr_matrix | None
    connectivity: bool
    stats: dict[str, float | int]
    excess: ExcessRow | None = None

    @property
    def n_candidates(self) -> int:
        return int(len(self.rows))

    def graph(self) -> sp.csr_matrix:
        """The overlap graph on the kept candidates (presolved with connectivity only)."""
        if self.adjacency is None:
            raise ParameterError(
                "This reduced problem has no overlap graph: presolve it with connectivity=True."
            )
        return self.adjacency


def _bool_csr(m: sp.spmatrix) -> sp.csr_matrix:
    out = sp.csr_matrix(cast(Any, m), dtype=bool)
    out.eliminate_zeros()
    out.sort_indices()
    return out


def _restrict(
    tmat: sp.csr_matrix, rows: NDArray[np.int64], cols: NDArray[np.int64]
) -> sp.csr_matrix:
    """``tmat[rows][:, cols]`` as a sorted boolean CSR matrix; ``tmat`` itself (no copy, 144 MiB
    on Helsinki 300 m) when ``rows`` and ``cols`` (ascending) are all of them. Callers never
    modify the result in place. ``tmat`` must be a :func:`_bool_csr` (sorted, no stored
    zeros); the copy is one numba pass (scipy's two fancy-index steps held an intermediate
    row copy as large as the result)."""
    if len(rows) == tmat.shape[0] and len(cols) == tmat.shape[1]:
        return tmat
    keep = np.zeros(tmat.shape[0], bool)
    keep[rows] = True
    slot = np.full(tmat.shape[1], -1, np.int64)
    slot[cols] = np.arange(len(cols))
    indptr, indices = _restricted_pattern(tmat.indptr, tmat.indices, keep, slot)
    out = sp.csr_matrix(
        (np.ones(len(indices), dtype=bool), indices, indptr), shape=(len(rows), len(cols))
    )
    # tmat's index dtype, as fancy indexing keeps it (the numba kernels downstream then see
    # the signatures the warm-up compiled; no copy when it is int32 already)
    out.indices = out.indices.astype(tmat.indices.dtype, copy=False)
    out.indptr = out.indptr.astype(tmat.indptr.dtype, copy=False)
    return out


@numba.njit(cache=True)
def _restricted_pattern(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    keep: NDArray[np.bool_],
    slot: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """CSR pattern of the kept rows (in order) and the slotted columns (renumbered)."""
    total = 0
    n_rows = 0
    for i in range(len(indptr) - 1):
        if keep[i]:
            n_rows += 1
            for k in range(indptr[i], indptr[i + 1]):
                if slot[indices[k]] >= 0:
                    total += 1
    out_ptr = np.zeros(n_rows + 1, np.int64)
    out = np.empty(total, np.int32)
    p = 0
    r = 0
    for i in range(len(indptr) - 1):
        if keep[i]:
            for k in range(indptr[i], indptr[i + 1]):
                c = slot[indices[k]]
                if c >= 0:
                    out[p] = c
                    p += 1
            r += 1
            out_ptr[r] = p
    return out_ptr, out


class _Targets:
    """The target matrix on the candidates and pieces still alive, shrunk as presolve drops.

    Rounds only ever drop candidates and pieces, so once a round restricts the matrix the
    larger one is not needed again: holding only the latest restriction keeps one copy (144
    MiB on Helsinki 300 m) instead of the full matrix and a restricted copy side by side.

    Attributes
    ----------
    matrix : scipy.sparse.csr_matrix, shape (len(rows), len(cols)), bool
        ``tmat[rows][:, cols]`` (a :func:`_bool_csr`).
    rows, cols : ndarray, int64
        The candidates and pieces (indices into the full matrix) it holds, ascending.
    """

    __slots__ = ("cols", "matrix", "rows")

    def __init__(self, tmat: sp.csr_matrix) -> None:
        self.matrix = tmat
        self.rows = np.arange(tmat.shape[0], dtype=np.int64)
        self.cols = np.arange(tmat.shape[1], dtype=np.int64)

    def restrict(self, rows: NDArray[np.int64], cols: NDArray[np.int64]) -> sp.csr_matrix:
        """``tmat[rows][:, cols]``; ``rows``/``cols`` ascending subsets of the held ones.

        The result becomes the held matrix (the previous one is released)."""
        local_rows = np.searchsorted(self.rows, rows)
        local_cols = np.searchsorted(self.cols, cols)
        held = self.rows[np.minimum(local_rows, len(self.rows) - 1)] if len(rows) else rows
        held_c = self.cols[np.minimum(local_cols, len(self.cols) - 1)] if len(cols) else cols
        if not (np.array_equal(held, rows) and np.array_equal(held_c, cols)):
            raise ValueError("internal error: presolve restored a dropped candidate or piece.")
        self.matrix = _restrict(self.matrix, local_rows, local_cols)
        self.rows = np.asarray(rows, np.int64)
        self.cols = np.asarray(cols, np.int64)
        return self.matrix

    def scanned(self, rows: NDArray[np.int64]) -> NDArray[np.int64]:
        """Pieces (full indices, with repeats) scanned by the held candidates ``rows``."""
        local = np.searchsorted(self.rows, rows)
        return self.cols[self.matrix[local].indices]


def _column_counts(m: sp.csr_matrix) -> NDArray[np.int64]:
    """Stored entries per column of a CSR matrix (no CSC copy, and no int64 copy of the int32
    indices as ``np.bincount`` makes: 230 MiB on Helsinki 300 m)."""
    return _count_columns(m.indices, int(m.shape[1]))


def _sole_rows(m: sp.csr_matrix, cols: NDArray[np.int64]) -> NDArray[np.int64]:
    """Row of the single stored entry of each column in ``cols`` (as ``m.tocsc()[:, cols]
    .indices``, in the order of ``cols``), without a CSC copy of ``m``."""
    slot = np.full(m.shape[1], -1, np.int64)
    slot[cols] = np.arange(len(cols))
    out = np.full(len(cols), -1, np.int64)
    _rows_of_slots(m.indptr, m.indices, slot, out)
    return out


@numba.njit(cache=True)
def _count_columns(indices: NDArray[np.integer[Any]], n_cols: int) -> NDArray[np.int64]:
    out = np.zeros(n_cols, np.int64)
    for c in indices:
        out[c] += 1
    return out


@numba.njit(cache=True)
def _rows_of_slots(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    slot: NDArray[np.int64],
    out: NDArray[np.int64],
) -> None:
    """``out[slot[c]] = r`` for every stored entry ``(r, c)`` whose column has a slot."""
    for r in range(len(indptr) - 1):
        for k in range(indptr[r], indptr[r + 1]):
            s = slot[indices[k]]
            if s >= 0:
                out[s] = r


def containment_pairs(
    a: sp.csr_matrix, b: sp.csr_matrix, *, same: bool, dense: bool = True
) -> tuple[NDArray[np.int64], NDArray[np.int64]] | None:
    """All pairs ``(i, j)`` with ``∅ ≠ row_i(a) ⊆ row_j(b)`` (and ``i ≠ j`` when ``same``).

    Parameters
    ----------
    a : csr_matrix, shape (m, k), bool
    b : csr_matrix, shape (p, k), bool
    same : bool
        ``a`` and ``b`` are the same matrix (skip the diagonal).
    dense : bool
        Allow the dense product for small operands (``False``: always the sparse search).

    Returns
    -------
    (i, j) : two int64 arrays, or ``None`` when the search would exceed the work budget.

    Small operands go through one dense float32 product; larger ones through
    :func:`_containment_kernel`, which tests only the rows of ``b`` that hold the rarest
    column of each row of ``a``.
    """
    m, k = a.shape
    p = b.shape[0]
    size = np.diff(a.indptr)
    if m == 0 or p == 0 or k == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    small = m * p * k <= DENSE_FLOPS and max(m, p) * k <= DENSE_ENTRIES and m * p <= DENSE_ENTRIES
    if dense and small:
        ad = a.astype(np.float32).toarray()
        bd = ad if same else b.astype(np.float32).toarray()
        inter = ad @ bd.T
        hit = (inter == size[:, None].astype(np.float32)) & (size[:, None] > 0)
        if same:
            np.fill_diagonal(hit, False)
        i, j = np.nonzero(hit)
        return i.astype(np.int64), j.astype(np.int64)
    a, b = (x if x.has_sorted_indices else x.sorted_indices() for x in (a, b))
    bc = sp.csc_matrix(b, dtype=bool)
    bc.sort_indices()
    ok, i, j = _containment_kernel(
        a.indptr.astype(np.int64), a.indices, b.indptr.astype(np.int64), b.indices,
        bc.indptr.astype(np.int64), bc.indices, same, SPARSE_WORK,
    )  # fmt: skip
    return (i, j) if ok else None


@numba.njit(cache=True, nogil=True)
def _containment_kernel(
    a_ptr: NDArray[np.int64],
    a_idx: NDArray[np.integer[Any]],
    b_ptr: NDArray[np.int64],
    b_idx: NDArray[np.integer[Any]],
    bc_ptr: NDArray[np.int64],
    bc_idx: NDArray[np.integer[Any]],
    same: bool,
    budget: float,
) -> tuple[bool, NDArray[np.int64], NDArray[np.int64]]:
    """Sparse path of :func:`containment_pairs` on sorted CSR patterns (``bc``: ``b`` as CSC).

    A row ``j`` of ``b`` can contain row ``i`` of ``a`` only if it holds the column of row ``i``
    that the fewest rows of ``b`` hold, so only those rows are tested (:func:`_subset_sorted`).
    ``budget`` bounds the number of rows tested (``False`` and nothing when it is exceeded).
    """
    m = a_ptr.shape[0] - 1
    rarest = np.full(m, -1, np.int64)
    work = 0.0
    for i in range(m):
        best = -1
        for q in range(a_ptr[i], a_ptr[i + 1]):
            c = a_idx[q]
            if best < 0 or bc_ptr[c + 1] - bc_ptr[c] < bc_ptr[best + 1] - bc_ptr[best]:
                best = c
        if best >= 0:
            rarest[i] = best
            work += bc_ptr[best + 1] - bc_ptr[best]
    if work > budget:
        return False, np.zeros(0, np.int64), np.zeros(0, np.int64)
    out = np.empty((1024, 2), np.int64)
    n = 0
    for i in range(m):
        c = rarest[i]
        if c < 0:
            continue
        for q in range(bc_ptr[c], bc_ptr[c + 1]):
            j = bc_idx[q]
            if same and j == i:
                continue
            if _subset_sorted(a_idx, a_ptr[i], a_ptr[i + 1], b_idx, b_ptr[j], b_ptr[j + 1], -1):
                if n == out.shape[0]:
                    grown = np.empty((2 * n, 2), np.int64)
                    grown[:n] = out
                    out = grown
                out[n, 0] = i
                out[n, 1] = j
                n += 1
    return True, out[:n, 0].copy(), out[:n, 1].copy()


@numba.njit(cache=True)
def _neighbour_passes(
    indptr: NDArray[np.int64],
    indices: NDArray[np.int32],
    alive: NDArray[np.int64],
    max_passes: int,
) -> NDArray[np.int64]:
    """P2/P3 stage 1: repeatedly compare each kept piece with the next kept one.

    ``indptr``/``indices`` are a CSC pattern with sorted row indices (piece = column).
    Returns the kept pieces, in their original order.
    """
    alive = alive.copy()
    n_alive = alive.shape[0]
    drop = np.zeros(n_alive, np.bool_)
    for _ in range(max_passes):
        any_drop = False
        drop[:n_alive] = False
        for i in range(n_alive - 1):
            a = alive[i]
            b = alive[i + 1]
            pa, ea = indptr[a], indptr[a + 1]
            pb, eb = indptr[b], indptr[b + 1]
            sa, sb = ea - pa, eb - pb
            c = 0
            while pa < ea and pb < eb:
                va, vb = indices[pa], indices[pb]
                if va == vb:
                    c += 1
                    pa += 1
                    pb += 1
                elif va < vb:
                    pa += 1
                    if sa <= sb:
                        break  # an element of the smaller set is missing from the other
                else:
                    pb += 1
                    if sb <= sa:
                        break
            if c == sa and sa <= sb:
                drop[i + 1] = True  # the later piece contains the earlier one (or equals it)
                any_drop = True
            elif c == sb and sb < sa:
                drop[i] = True  # the earlier piece strictly contains the later one
                any_drop = True
        if not any_drop:
            break
        k = 0
        for i in range(n_alive):
            if not drop[i]:
                alive[k] = alive[i]
                k += 1
        n_alive = k
    return alive[:n_alive].copy()


@numba.njit(cache=True, nogil=True)
def _subset_sorted(
    a_idx: NDArray[np.integer[Any]],
    a0: int,
    a1: int,
    b_idx: NDArray[np.integer[Any]],
    b0: int,
    b1: int,
    skip: int,
) -> bool:
    """Whether sorted ``a_idx[a0:a1]`` (ignoring the value ``skip``; ``-1``: none) lies in
    sorted ``b_idx[b0:b1]``: binary searches, each starting where the last one ended, stopping
    at the first miss."""
    if skip < 0 and b1 - b0 < a1 - a0:
        return False
    lo = b0
    for pa in range(a0, a1):
        v = a_idx[pa]
        if v == skip:
            continue
        h = b1
        while lo < h:
            mid = (lo + h) >> 1
            if b_idx[mid] < v:
                lo = mid + 1
            else:
                h = mid
        if lo == b1 or b_idx[lo] != v:
            return False
        lo += 1
    return True


@numba.njit(cache=True)
def _dominates(
    t_ptr: NDArray[np.int64],
    t_idx: NDArray[np.int32],
    g_ptr: NDArray[np.int64],
    g_idx: NDArray[np.int32],
    use_graph: bool,
    u: int,
    v: int,
) -> bool:
    """``T_u ⊆ T_v`` and, with the graph, ``N(u) ⊆ N[v]``."""
    if t_ptr[u + 1] - t_ptr[u] > t_ptr[v + 1] - t_ptr[v]:
        return False
    if not _subset_sorted(t_idx, t_ptr[u], t_ptr[u + 1], t_idx, t_ptr[v], t_ptr[v + 1], -1):
        return False
    if use_graph:
        return _subset_sorted(g_idx, g_ptr[u], g_ptr[u + 1], g_idx, g_ptr[v], g_ptr[v + 1], v)
    return True


@numba.njit(cache=True)
def _candidate_neighbour_passes(
    t_ptr: NDArray[np.int64],
    t_idx: NDArray[np.int32],
    g_ptr: NDArray[np.int64],
    g_idx: NDArray[np.int32],
    use_graph: bool,
    forced: NDArray[np.bool_],
    max_passes: int,
) -> NDArray[np.bool_]:
    """P5/P7 on neighbouring candidates in index order (grid neighbours along a grid row).

    Sequential rule: a candidate is dropped only in favour of a witness that is not dropped
    and is then protected from being dropped in the same pass. Returns the drop mask.
    """
    n = forced.shape[0]
    dropped = np.zeros(n, np.bool_)
    alive = np.arange(n)
    n_alive = n
    for _ in range(max_passes):
        protected = np.zeros(n, np.bool_)
        any_drop = False
        for i in range(n_alive - 1):
            a = alive[i]
            b = alive[i + 1]
            if dropped[a] or dropped[b]:
                continue
            a_in_b = _dominates(t_ptr, t_idx, g_ptr, g_idx, use_graph, a, b)
            b_in_a = _dominates(t_ptr, t_idx, g_ptr, g_idx, use_graph, b, a)
            # Prefer dropping the later one on ties (as the global rule does).
            if b_in_a and not forced[b] and not protected[b]:
                dropped[b] = True
                protected[a] = True
                any_drop = True
            elif a_in_b and not forced[a] and not protected[a]:
                dropped[a] = True
                protected[b] = True
                any_drop = True
        if not any_drop:
            break
        k = 0
        for i in range(n_alive):
            if not dropped[alive[i]]:
                alive[k] = alive[i]
                k += 1
        n_alive = k
    return dropped


def minimal_pieces(sub: sp.csr_matrix) -> NDArray[np.bool_]:
    """P2/P3: which columns (pieces) of ``sub`` (candidates x pieces) to keep.

    Returns
    -------
    ndarray, shape (q,), bool
        Kept pieces; every dropped piece's scanner set contains a kept piece's.
    """
    q = sub.shape[1]
    cols = sp.csc_matrix(sub, dtype=bool)
    cols.sort_indices()
    size = np.diff(cols.indptr)
    alive = _neighbour_passes(
        cols.indptr.astype(np.int64), cols.indices, np.arange(q, dtype=np.int64),
        MAX_NEIGHBOUR_PASSES,
    )  # fmt: skip
    if len(alive) > MAX_STAGE2_PIECES:
        keep = np.zeros(q, bool)
        keep[alive] = True
        return keep
    # Stage 2: increasing |Scan|, each batch against the kept ones and within itself.
    order = alive[np.lexsort((alive, size[alive]))]
    rows = _bool_csr(cols[:, order].T)  # pieces x candidates, in processing order
    n_alive = len(order)
    if n_alive < 2:
        keep = np.zeros(q, bool)
        keep[order] = True
        return keep
    dominated = np.zeros(n_alive, bool)
    batch = 1024
    kept_idx: list[NDArray[np.int64]] = []
    for s in range(0, n_alive, batch):
        blk = rows[s : s + batch]
        d = np.zeros(blk.shape[0], bool)
        if kept_idx:
            kept = rows[np.concatenate(kept_idx)]
            pairs = containment_pairs(kept, blk, same=False)
            if pairs is None:  # over budget: keep the rest as they are
                break
            d[pairs[1]] = True
        pairs = containment_pairs(blk, blk, same=True)
        if pairs is None:
            break
        i, j = pairs
        # Within the batch only earlier (smaller or equal and lower index) implies later.
        d[j[i < j]] = True
        dominated[s : s + batch] = d
        kept_idx.append(s + np.flatnonzero(~d))
    keep = np.zeros(q, bool)
    keep[order[~dominated]] = True
    return keep


def _witness_drop(
    n: int, u: NDArray[np.int64], v: NDArray[np.int64], forced: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Rows to drop given dominance pairs ``u`` dominated by ``v`` (P5, P7).

    ``u ≺ v`` when ``v`` dominates ``u`` and not vice versa, or both dominate each other and
    ``v < u``. A row is dropped when it is not forced and some witness ``v`` with ``u ≺ v`` has
    no ``≺``-dominator itself (or is forced); witnesses are therefore never dropped.
    """
    if len(u) == 0:
        return np.zeros(n, bool)
    key = u * n + v
    rev = v * n + u
    mutual = np.isin(rev, key)
    strict = ~mutual | (v < u)
    u, v = u[strict], v[strict]
    has_dominator = np.zeros(n, bool)
    has_dominator[u] = True
    witness_ok = ~has_dominator | forced
    ok = witness_ok[v] & ~forced[u]
    drop = np.zeros(n, bool)
    drop[u[ok]] = True
    return drop


def _neighbour_dominance(
    sub: sp.csr_matrix, adj: sp.csr_matrix | None, forced: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Cheap first stage of P5/P7: compare candidates with their index neighbours."""
    g = adj if adj is not None else sp.csr_matrix((sub.shape[0], 1)).astype(bool)
    return _candidate_neighbour_passes(
        sub.indptr.astype(np.int64), sub.indices, g.indptr.astype(np.int64), g.indices,
        adj is not None, forced, MAX_NEIGHBOUR_PASSES,
    )  # fmt: skip


def _plain_dominance(sub: sp.csr_matrix, forced: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """P5 on the current rows (``sub``: rows x remaining targets)."""
    m = sub.shape[0]
    size = np.diff(sub.indptr)
    drop = (size == 0) & ~forced
    pairs = containment_pairs(sub, sub, same=True)
    if pairs is not None:
        drop |= _witness_drop(m, pairs[0], pairs[1], forced)
    return drop


def _graph_dominance(
    sub: sp.csr_matrix, adj: sp.csr_matrix, forced: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """P7 on the current rows (``sub``: rows x remaining targets, ``adj``: their graph)."""
    m = sub.shape[0]
    deg = np.diff(adj.indptr)
    size = np.diff(sub.indptr)
    drop = (deg == 0) & (size == 0) & ~forced
    t_pairs = containment_pairs(sub, sub, same=True)  # T_u ⊆ T_v, T_u non-empty
    if t_pairs is None:
        return drop
    tu, tv = t_pairs
    # Rows with T_u empty: T-containment holds for every v; only their neighbourhoods matter.
    empty = np.flatnonzero((size == 0) & (deg > 0) & ~forced)
    if len(empty):
        closed = _bool_csr(adj + sp.identity(m, dtype=bool, format="csr"))
        got = containment_pairs(_bool_csr(adj[empty]), closed, same=False)
        if got is not None:
            eu, ev = empty[got[0]], got[1]
            keep = eu != ev
            tu = np.concatenate([tu, eu[keep]])
            tv = np.concatenate([tv, ev[keep]])
    # N(u) ⊆ N[v] for the candidate pairs (isolated u: always true).
    check = deg[tu] > 0
    ok = ~check
    if check.any():
        # A merge of the sorted rows per pair (``adj`` is a _bool_csr: sorted, no duplicates),
        # not the row copies and their elementwise product (395 MiB on Helsinki 300 m).
        ok[check] = _neighbourhoods_within(adj.indptr, adj.indices, tu[check], tv[check])
    return drop | _witness_drop(m, tu[ok], tv[ok], forced)


@numba.njit(cache=True)
def _neighbourhoods_within(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.int32],
    u: NDArray[np.int64],
    v: NDArray[np.int64],
) -> NDArray[np.bool_]:
    """``N(u[e]) ⊆ N[v[e]]`` for each pair, on a CSR graph with sorted rows."""
    out = np.empty(len(u), np.bool_)
    for e in range(len(u)):
        a, b = u[e], v[e]
        out[e] = _subset_sorted(
            indices, indptr[a], indptr[a + 1], indices, indptr[b], indptr[b + 1], b
        )
    return out


def presolve(
    problem: CoverProblem,
    *,
    connectivity: bool,
    enabled: bool = True,
    allowed: NDArray[np.bool_] | None = None,
    deadline: float | None = None,
) -> Presolved:
    """Reduce the problem without losing optimality (rules P1-P8 of the module docstring).

    Parameters
    ----------
    problem : CoverProblem
    connectivity : bool
        Use only the reductions that are exact for connected covers.
    enabled : bool
        ``False`` returns the unreduced problem in the same form (for comparisons).
    allowed : ndarray, shape (n,), bool, optional
        Candidates that may be used at all (e.g. the feasible components of the overlap graph).
    deadline : float, optional
        A :func:`time.perf_counter` value: no new round starts after it (every round is exact,
        so stopping early only leaves a larger reduced problem).

    Returns
    -------
    Presolved

    Raises
    ------
    ParameterError
        A target piece has no (allowed) scanner: the problem was built wrongly.
    InfeasibleError
        With connectivity, no component of the reduced graph can hold a solution (only when
        the caller did not restrict ``allowed`` to feasible components).
    """
    t0 = time.perf_counter()
    n = problem.n_candidates
    # sorted, no stored zeros: _restrict may share it; only the latest restriction is held
    tmat = _Targets(_bool_csr(target_matrix(problem)))
    full_adj = overlap_adjacency(problem) if connectivity else None
    alive = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool).copy()
    if alive.shape != (n,):
        raise ParameterError(f"presolve: allowed must have shape ({n},), got {alive.shape}.")
    forced = np.zeros(n, bool)
    forced[problem.pinned] = True
    if np.any(forced & ~alive):
        raise ParameterError("presolve: a pinned candidate is not among the allowed ones.")
    r = tmat.matrix.shape[1]
    tgt_alive = np.ones(r, bool)
    stats: dict[str, float | int] = {
        "candidates_before": int(n),
        "pieces_before": int(r),
        "edges_before": int(full_adj.nnz // 2) if full_adj is not None else 0,
    }
    rounds = 0
    if enabled:
        state = {"pieces_minimal": False, "last_round": False}
        while rounds < MAX_ROUNDS:
            rounds += 1
            changed = _round(tmat, full_adj, alive, forced, tgt_alive, connectivity, state)
            if not changed or state["last_round"]:
                break
            if deadline is not None and time.perf_counter() >= deadline:
                break
    rows = np.flatnonzero(alive).astype(np.int64)
    cols = np.flatnonzero(tgt_alive)
    cover = tmat.restrict(rows, cols)
    del tmat
    if np.any(_column_counts(cover) == 0):
        raise ParameterError(_NO_SCANNER)
    adj = _bool_csr(full_adj[rows][:, rows]) if full_adj is not None else None
    stats.update(
        candidates_after=int(len(rows)),
        pieces_after=int(len(cols)),
        edges_after=int(adj.nnz // 2) if adj is not None else 0,
        fixed=int(forced[rows].sum()),
        rounds=int(rounds),
        seconds=float(time.perf_counter() - t0),
    )
    return Presolved(
        rows=rows,
        forced=forced[rows],
        targets=problem.targets[cols].astype(np.int64),
        cover=cover,
        weight_m=problem.piece_target_length_m[problem.targets[cols]].astype(np.float64),
        adjacency=adj,
        connectivity=connectivity,
        stats=stats,
    )


def _round(
    tmat: _Targets,
    full_adj: sp.csr_matrix | None,
    alive: NDArray[np.bool_],
    forced: NDArray[np.bool_],
    tgt_alive: NDArray[np.bool_],
    connectivity: bool,
    state: dict[str, bool],
) -> bool:
    """One presolve round; updates the masks in place and says whether anything changed.

    ``state["pieces_minimal"]`` records that P2/P3 found nothing to drop since candidates last
    changed (dropping pieces or forcing candidates creates no new piece dominance).
    """
    changed = False
    rows = np.flatnonzero(alive)
    # P1: pieces covered by forced candidates.
    frows = np.flatnonzero(alive & forced)
    if len(frows):
        covered = np.zeros(len(tgt_alive), bool)
        covered[tmat.scanned(frows)] = True
        hit = covered & tgt_alive
        if hit.any():
            tgt_alive &= ~hit
            changed = True
    cols = np.flatnonzero(tgt_alive)
    sub = tmat.restrict(rows, cols)
    col_size = _column_counts(sub)
    if np.any(col_size == 0):
        raise ParameterError(_NO_SCANNER)
    # P2/P3: identical and dominated pieces.
    if not state["pieces_minimal"]:
        keep = minimal_pieces(sub)
        state["pieces_minimal"] = True
        if not keep.all():
            tgt_alive[cols[~keep]] = False
            cols = cols[keep]
            sub = _bool_csr(sub[:, np.flatnonzero(keep)])
            col_size = col_size[keep]
            changed = True
    # P4: sole scanners.
    sole = np.flatnonzero(col_size == 1)
    if len(sole):
        who = rows[_sole_rows(sub, sole)]
        new = ~forced[who]
        if new.any():
            forced[who[new]] = True
            changed = True
    if changed:
        return True  # re-run P1 before judging candidates
    # P5 / P7: candidate dominance, first among index neighbours (cheap), then all pairs.
    fr = forced[rows]
    adj = _bool_csr(full_adj[rows][:, rows]) if full_adj is not None else None
    drop = _neighbour_dominance(sub, adj, fr)
    if drop.any():
        alive[rows[drop]] = False
        state["pieces_minimal"] = False
        return True
    drop = _graph_dominance(sub, adj, fr) if adj is not None else _plain_dominance(sub, fr)
    if drop.any():
        alive[rows[drop]] = False
        state["pieces_minimal"] = False
        changed = True
        # Diminishing returns: the all-pairs step found little; stop after this round.
        state["last_round"] = drop.sum() < MIN_ROUND_GAIN * len(rows)
    if full_adj is not None and _component_filter(tmat, full_adj, alive, forced, tgt_alive):
        state["pieces_minimal"] = False
        changed = True
    return changed


def _component_filter(
    tmat: _Targets,
    full_adj: sp.csr_matrix,
    alive: NDArray[np.bool_],
    forced: NDArray[np.bool_],
    tgt_alive: NDArray[np.bool_],
) -> bool:
    """P8: keep only components that hold every forced node and scan every remaining target."""
    rows = np.flatnonzero(alive)
    cols = np.flatnonzero(tgt_alive)
    adj = full_adj[rows][:, rows]
    n_comp, labels = component_labels(adj)
    if n_comp <= 1:
        return False
    # Pieces each component scans, without a float64 copy of the matrix for a product.
    scanned = component_cover(labels, n_comp, tmat.restrict(rows, cols))
    ok = np.diff(scanned.indptr) == len(cols)
    f = forced[rows]
    if f.any():
        lab = np.unique(labels[f])
        only = np.zeros(n_comp, bool)
        if len(lab) == 1:
            only[lab[0]] = True
        ok &= only
    if not ok.any():
        raise InfeasibleError(
            "No component of the overlap graph can hold a connected cover; run "
            "planner.network.connectivity.analyse_connectivity for the explanation."
        )
    keep = ok[labels]
    if keep.all():
        return False
    alive[rows[~keep]] = False
    return True
