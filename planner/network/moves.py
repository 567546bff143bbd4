"""Cheap exchange moves on a connected cover: remove two standpoints and add one, or three and two.

A *connected cover* ``S`` of a reduced problem (:class:`~planner.network.presolve.Presolved`)
scans every remaining target piece, holds every forced candidate and induces a connected
subgraph of the overlap graph ``G``. The moves shrink ``S`` by one standpoint:

M1. *2-for-1*: drop non-forced ``a, b ∈ S`` and add one candidate ``c`` (``c ∉ S ∖ {a, b}``)
    such that ``c`` scans every target piece that only ``a`` or ``b`` scanned in ``S`` (the
    *lost* pieces ``L``) and ``c`` is adjacent in ``G`` to every component of
    ``G[S ∖ {a, b}]``. Then ``S' = S ∖ {a, b} ∪ {c}`` is a connected cover with ``|S'| = |S| − 1``:
    every piece outside ``L`` keeps a scanner in ``S ∖ {a, b}``, the pieces of ``L`` are scanned
    by ``c``, and ``c`` joins all components. (``c = a`` or ``c = b`` is a plain removal.)
    If ``L = ∅`` and ``G[S ∖ {a, b}]`` is connected, both are dropped (2-for-0); if ``L = ∅``
    and it is not, ``c`` is any candidate adjacent to every component (searched among the
    neighbours of one component). M1 is searched completely: when no move is returned (and the
    work budget was not spent) no ``S ∖ {a, b} ∪ {c}`` and no ``S ∖ {a, b}`` is a smaller
    connected cover.
M2. *3-for-2*: drop non-forced ``a, b, e ∈ S`` that induce a connected subgraph of
    ``G[S]`` (a local region, which keeps the enumeration to ``O(|S| Δ²)`` triples for
    induced degree ``Δ``) and add ``c, d ∉ S ∖ {a, b, e}`` with ``c`` scanning a lost piece of
    fewest scanners, ``L ⊆ T_c ∪ T_d``, and ``{c, d}`` plus the components of
    ``G[S ∖ {a, b, e}]`` connected through the edges of ``G`` (union-find over the components,
    ``c`` and ``d``). ``|S'| = |S| − 1`` by the same argument.

Both are searched exhaustively for the incumbent (first improving move, in a fixed order),
applied and repeated until no move applies, the work budget is spent or the deadline passes.
:func:`improve_by_exchanges` re-checks every result's cover and connectivity independently
(:func:`planner.network.greedy.is_connected` and the cover counts) before returning it; a
move that failed the check would be an internal error.

Arrays passed to the numba kernels: the target matrix in CSR (``cover``) and CSC
(``scanners``) and the overlap graph in CSR, all with sorted indices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.errors import SolverError
from planner.network.greedy import is_connected
from planner.network.presolve import Presolved

#: Work budget of one search for a move (inner-loop operations; ~0.05-0.2 s in numba).
MOVE_WORK = 50_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class ExchangeResult:
    """Outcome of :func:`improve_by_exchanges`.

    Attributes
    ----------
    chosen : ndarray, shape (k,), int64
        The connected cover after the moves (local indices, sorted).
    two_for_one : int
        Moves M1 applied (2-for-0 counted here too).
    three_for_two : int
        Moves M2 applied.
    seconds : float
        Wall-clock time of the search, seconds.
    """

    chosen: NDArray[np.int64]
    two_for_one: int
    three_for_two: int
    seconds: float


@dataclass(frozen=True, slots=True, eq=False)
class MoveArrays:
    """The CSR/CSC index arrays the kernels read (built once per reduced problem).

    Attributes
    ----------
    cover : scipy.sparse.csr_matrix, shape (m, q), bool
    scanners : scipy.sparse.csc_matrix, shape (m, q), bool
    adjacency : scipy.sparse.csr_matrix, shape (m, m), bool
    forced : ndarray, shape (m,), bool
    """

    cover: sp.csr_matrix
    scanners: sp.csc_matrix
    adjacency: sp.csr_matrix
    forced: NDArray[np.bool_]

    @classmethod
    def of(cls, pre: Presolved) -> MoveArrays:
        cover = sp.csr_matrix(pre.cover, dtype=bool)
        cover.sort_indices()
        scanners = cover.tocsc()
        scanners.sort_indices()
        adj = sp.csr_matrix(pre.graph(), dtype=bool)
        adj.sort_indices()
        return cls(cover, scanners, adj, np.asarray(pre.forced, bool))


# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _induced(
    a_indptr: NDArray[Any], a_indices: NDArray[Any], chosen: NDArray[np.int64], pos: NDArray[Any]
) -> NDArray[np.bool_]:
    k = len(chosen)
    out = np.zeros((k, k), np.bool_)
    for i in range(k):
        u = chosen[i]
        for p in range(a_indptr[u], a_indptr[u + 1]):
            j = pos[a_indices[p]]
            if j >= 0:
                out[i, j] = True
    return out


@numba.njit(cache=True)
def _components(
    induced: NDArray[np.bool_], dropped: NDArray[np.bool_], label: NDArray[np.int64]
) -> int:
    """Label the components of the induced graph without ``dropped`` (``-1`` for dropped)."""
    k = len(dropped)
    label[:] = -1
    stack = np.empty(k, np.int64)
    n = 0
    for s in range(k):
        if dropped[s] or label[s] >= 0:
            continue
        label[s] = n
        top = 0
        stack[top] = s
        top += 1
        while top:
            top -= 1
            u = stack[top]
            for v in range(k):
                if induced[u, v] and not dropped[v] and label[v] < 0:
                    label[v] = n
                    stack[top] = v
                    top += 1
        n += 1
    return n


@numba.njit(cache=True)
def _lost(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    counts: NDArray[np.int64],
    drop: NDArray[np.int64],
    out: NDArray[np.int64],
) -> int:
    """Pieces whose every scanner in the cover is in ``drop`` (written to ``out``); count."""
    for u in drop:
        for p in range(c_indptr[u], c_indptr[u + 1]):
            counts[c_indices[p]] -= 1
    n = 0
    for u in drop:
        for p in range(c_indptr[u], c_indptr[u + 1]):
            t = c_indices[p]
            if counts[t] == 0:
                out[n] = t
                n += 1
                counts[t] = -1_000_000  # mark: listed once
    for i in range(n):
        counts[out[i]] = 0
    for u in drop:
        for p in range(c_indptr[u], c_indptr[u + 1]):
            counts[c_indices[p]] += 1
    return n


@numba.njit(cache=True)
def _joins_all(
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    c: int,
    pos: NDArray[Any],
    label: NDArray[np.int64],
    n_comp: int,
    touched: NDArray[np.bool_],
) -> bool:
    """Whether ``c`` is adjacent to (or in) every labelled component."""
    if n_comp == 0:
        return True
    touched[:n_comp] = False
    got = 0
    j = pos[c]
    if j >= 0 and label[j] >= 0:
        touched[label[j]] = True
        got = 1
    for p in range(a_indptr[c], a_indptr[c + 1]):
        i = pos[a_indices[p]]
        if i >= 0 and label[i] >= 0 and not touched[label[i]]:
            touched[label[i]] = True
            got += 1
            if got == n_comp:
                return True
    return got == n_comp


@numba.njit(cache=True)
def _covers_lost(
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    lost: NDArray[np.int64],
    n_lost: int,
    hits: NDArray[np.int64],
    cand: NDArray[np.int64],
) -> int:
    """Candidates scanning every lost piece (written to ``cand``), by counting hits."""
    n = 0
    for i in range(n_lost):
        t = lost[i]
        for p in range(s_indptr[t], s_indptr[t + 1]):
            hits[s_indices[p]] += 1
    t0 = lost[0]
    for p in range(s_indptr[t0], s_indptr[t0 + 1]):
        c = s_indices[p]
        if hits[c] == n_lost:
            cand[n] = c
            n += 1
    for i in range(n_lost):
        t = lost[i]
        for p in range(s_indptr[t], s_indptr[t + 1]):
            hits[s_indices[p]] = 0
    return n


@numba.njit(cache=True)
def _state(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    chosen: NDArray[np.int64],
    q: int,
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
    """Position of each candidate in ``chosen`` (-1: not chosen), the induced adjacency
    matrix of ``G[chosen]`` and the scanners in ``chosen`` of each piece."""
    m = len(c_indptr) - 1
    pos = np.full(m, -1, np.int64)
    for i in range(len(chosen)):
        pos[chosen[i]] = i
    counts = np.zeros(q, np.int64)
    for u in chosen:
        for p in range(c_indptr[u], c_indptr[u + 1]):
            counts[c_indices[p]] += 1
    return pos, _induced(a_indptr, a_indices, chosen, pos), counts


@numba.njit(cache=True)
def _neighbours_of_component(
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    chosen: NDArray[np.int64],
    label: NDArray[np.int64],
    hits: NDArray[np.int64],
    cand: NDArray[np.int64],
) -> int:
    """Distinct neighbours in ``G`` of component 0 (written to ``cand``); count."""
    n = 0
    for r in range(len(chosen)):
        if label[r] != 0:
            continue
        u = chosen[r]
        for p in range(a_indptr[u], a_indptr[u + 1]):
            w = a_indices[p]
            if hits[w] == 0:
                hits[w] = 1
                cand[n] = w
                n += 1
    for z in range(n):
        hits[cand[z]] = 0
    return n


@numba.njit(cache=True)
def _pair_move(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    chosen: NDArray[np.int64],
    pos: NDArray[np.int64],
    induced: NDArray[np.bool_],
    counts: NDArray[np.int64],
    i: int,
    j: int,
    buf: tuple[
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.int64],
        NDArray[np.int64],
    ],
) -> tuple[int, int]:
    """Move M1 dropping ``chosen[i], chosen[j]``: (the added ``c``, ``-1`` for none added,
    ``-3`` for no move; work spent)."""
    dropped, label, touched, lost, hits, cand = buf
    k = len(chosen)
    drop = np.array([chosen[i], chosen[j]], np.int64)
    n_lost = _lost(c_indptr, c_indices, counts, drop, lost)
    dropped[i] = dropped[j] = True
    n_comp = _components(induced, dropped, label)
    dropped[i] = dropped[j] = False
    spent = k * k
    if n_lost == 0:
        if k == 2:
            return -3, spent  # nothing to scan and nothing forced: not a plan worth making
        if n_comp <= 1:
            return -1, spent
        n_cand = _neighbours_of_component(a_indptr, a_indices, chosen, label, hits, cand)
    else:
        n_cand = _covers_lost(s_indptr, s_indices, lost, n_lost, hits, cand)
    spent += n_cand
    for z in range(n_cand):
        c = cand[z]
        if pos[c] >= 0 and c != drop[0] and c != drop[1]:
            continue
        spent += a_indptr[c + 1] - a_indptr[c]
        if _joins_all(a_indptr, a_indices, c, pos, label, n_comp, touched):
            return c, spent
    return -3, spent


@numba.njit(cache=True)
def _find_two_for_one(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    forced: NDArray[np.bool_],
    chosen: NDArray[np.int64],
    order: NDArray[np.int64],
    work: int,
) -> NDArray[np.int64]:
    """First move M1 in ``order`` of the pairs: ``[a, b, c]`` (``c = -1``: 2-for-0), empty when
    there is none, ``[-2]`` when the work budget ran out first."""
    m = len(c_indptr) - 1
    q = len(s_indptr) - 1
    k = len(chosen)
    pos, induced, counts = _state(c_indptr, c_indices, a_indptr, a_indices, chosen, q)
    buf = (
        np.zeros(k, np.bool_),
        np.empty(k, np.int64),
        np.zeros(k + 1, np.bool_),
        np.empty(q, np.int64),
        np.zeros(m, np.int64),
        np.empty(m, np.int64),
    )
    spent = 0
    for x in range(k):
        i = order[x]
        for y in range(x + 1, k):
            j = order[y]
            if forced[chosen[i]] or forced[chosen[j]]:
                continue
            c, w = _pair_move(
                c_indptr, c_indices, s_indptr, s_indices, a_indptr, a_indices,
                chosen, pos, induced, counts, i, j, buf,
            )  # fmt: skip
            if c != -3:
                return np.array([chosen[i], chosen[j], c], np.int64)
            spent += w
            if spent > work:
                return np.full(1, -2, np.int64)  # budget spent
    return np.zeros(0, np.int64)


@numba.njit(cache=True)
def _find(parent: NDArray[np.int64], x: int) -> int:
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True)
def _pair_connects(
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    c: int,
    d: int,
    pos: NDArray[Any],
    label: NDArray[np.int64],
    n_comp: int,
    parent: NDArray[np.int64],
) -> bool:
    """Whether components ``0..n_comp-1`` plus nodes ``c`` (id n_comp), ``d`` (n_comp + 1) are
    connected by the edges of ``G`` at ``c`` and ``d`` (components are internally connected)."""
    for i in range(n_comp + 2):
        parent[i] = i
    for which in range(2):
        node = c if which == 0 else d
        me = n_comp + which
        for p in range(a_indptr[node], a_indptr[node + 1]):
            w = a_indices[p]
            i = pos[w]
            if i >= 0 and label[i] >= 0:
                ra, rb = _find(parent, me), _find(parent, label[i])
                if ra != rb:
                    parent[ra] = rb
            elif which == 0 and w == d:
                ra, rb = _find(parent, me), _find(parent, n_comp + 1)
                if ra != rb:
                    parent[ra] = rb
    roots = 0
    for i in range(n_comp + 2):
        roots += _find(parent, i) == i
    return roots == 1


@numba.njit(cache=True)
def _second_candidates(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    c: int,
    lost: NDArray[np.int64],
    n_lost: int,
    buf: tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]],
) -> int:
    """Candidates ``d`` for move M2 once ``c`` is chosen (written to ``cand``): those scanning
    every lost piece ``c`` does not scan, or (``c`` scans them all) the neighbours of ``c``;
    ``-1``: ``c`` alone scans them all (the caller tests ``c`` alone first)."""
    inrow, rest, hits, cand = buf
    for p in range(c_indptr[c], c_indptr[c + 1]):
        inrow[c_indices[p]] = True
    n_rest = 0
    for z in range(n_lost):
        if not inrow[lost[z]]:
            rest[n_rest] = lost[z]
            n_rest += 1
    for p in range(c_indptr[c], c_indptr[c + 1]):
        inrow[c_indices[p]] = False
    if n_rest:
        return _covers_lost(s_indptr, s_indices, rest, n_rest, hits, cand)
    n = a_indptr[c + 1] - a_indptr[c]
    cand[:n] = a_indices[a_indptr[c] : a_indptr[c + 1]]
    return -1 - n  # encodes "c alone scans them" and the neighbour count


@numba.njit(cache=True)
def _rarest(s_indptr: NDArray[Any], lost: NDArray[np.int64], n_lost: int) -> int:
    t0 = lost[0]
    for z in range(1, n_lost):
        t = lost[z]
        if s_indptr[t + 1] - s_indptr[t] < s_indptr[t0 + 1] - s_indptr[t0]:
            t0 = t
    return t0


@numba.njit(cache=True)
def _triple_move(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    chosen: NDArray[np.int64],
    pos: NDArray[np.int64],
    induced: NDArray[np.bool_],
    counts: NDArray[np.int64],
    drop_at: NDArray[np.int64],
    buf: tuple[
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.int64],
        NDArray[np.int64],
        NDArray[np.bool_],
        NDArray[np.int64],
        NDArray[np.int64],
    ],
) -> tuple[int, int, int]:
    """Move M2 dropping ``chosen[drop_at]``: (``c``, ``d`` or -1, work); ``c = -3``: none."""
    dropped, label, touched, lost, hits, cand, inrow, rest, parent = buf
    k = len(chosen)
    drop = chosen[drop_at]
    n_lost = _lost(c_indptr, c_indices, counts, drop, lost)
    dropped[drop_at] = True
    n_comp = _components(induced, dropped, label)
    dropped[drop_at] = False
    spent = k * k
    if n_lost == 0:
        return -3, -1, spent  # a 3-for-0 or 3-for-1 would have shown as a 2-for-1 already
    t0 = _rarest(s_indptr, lost, n_lost)
    for pc in range(s_indptr[t0], s_indptr[t0 + 1]):
        c = s_indices[pc]
        if pos[c] >= 0 and c != drop[0] and c != drop[1] and c != drop[2]:
            continue
        n_d = _second_candidates(
            c_indptr, c_indices, s_indptr, s_indices, a_indptr, a_indices,
            c, lost, n_lost, (inrow, rest, hits, cand),
        )  # fmt: skip
        if n_d < 0:
            if _joins_all(a_indptr, a_indices, c, pos, label, n_comp, touched):
                return c, -1, spent
            n_d = -1 - n_d
        spent += c_indptr[c + 1] - c_indptr[c] + n_lost + n_d
        for z in range(n_d):
            d = cand[z]
            if d == c or (pos[d] >= 0 and d != drop[0] and d != drop[1] and d != drop[2]):
                continue
            spent += a_indptr[c + 1] - a_indptr[c] + a_indptr[d + 1] - a_indptr[d]
            if _pair_connects(a_indptr, a_indices, c, d, pos, label, n_comp, parent):
                return c, d, spent
    return -3, -1, spent


@numba.njit(cache=True)
def _find_three_for_two(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    forced: NDArray[np.bool_],
    chosen: NDArray[np.int64],
    order: NDArray[np.int64],
    work: int,
) -> NDArray[np.int64]:
    """First move M2: ``[a, b, e, c, d]`` (``d = -1``: 3-for-1), empty, or ``[-2]`` (budget).

    Triples: ``i`` (any), ``j`` adjacent to ``i`` in ``G[S]``, ``e`` after ``j`` in ``order``
    and adjacent to ``i`` or ``j``: every connected triple appears (for a path ``u–v–w``
    with centre ``v`` as ``i = v``)."""
    m = len(c_indptr) - 1
    q = len(s_indptr) - 1
    k = len(chosen)
    pos, induced, counts = _state(c_indptr, c_indices, a_indptr, a_indices, chosen, q)
    buf = (
        np.zeros(k, np.bool_),
        np.empty(k, np.int64),
        np.zeros(k + 2, np.bool_),
        np.empty(q, np.int64),
        np.zeros(m, np.int64),
        np.empty(m, np.int64),
        np.zeros(q, np.bool_),
        np.empty(q, np.int64),
        np.empty(k + 2, np.int64),
    )
    drop_at = np.empty(3, np.int64)
    spent = 0
    for x in range(k):
        for y in range(k):
            for zz in range(y + 1, k):
                i, j, e = order[x], order[y], order[zz]
                if j == i or e == i or not induced[i, j]:
                    continue
                if not (induced[i, e] or induced[j, e]):
                    continue
                if forced[chosen[i]] or forced[chosen[j]] or forced[chosen[e]]:
                    continue
                drop_at[0], drop_at[1], drop_at[2] = i, j, e
                c, d, w = _triple_move(
                    c_indptr, c_indices, s_indptr, s_indices, a_indptr, a_indices,
                    chosen, pos, induced, counts, drop_at, buf,
                )  # fmt: skip
                if c != -3:
                    return np.array([chosen[i], chosen[j], chosen[e], c, d], np.int64)
                spent += w
                if spent > work:
                    return np.full(1, -2, np.int64)  # budget spent
    return np.zeros(0, np.int64)


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def _is_cover(arrays: MoveArrays, chosen: NDArray[np.int64]) -> bool:
    q = arrays.cover.shape[1]
    hit = np.zeros(q, bool)
    if len(chosen):
        hit[arrays.cover[chosen].indices] = True
    return bool(hit.all()) and bool(np.all(np.isin(np.flatnonzero(arrays.forced), chosen)))


def improve_by_exchanges(
    arrays: MoveArrays,
    chosen: NDArray[np.int64],
    *,
    deadline: float,
    seed: int = 0,
    three_for_two: bool = True,
    work: int = MOVE_WORK,
) -> ExchangeResult:
    """Apply moves M1 (and M2) to the connected cover ``chosen`` until none applies.

    Parameters
    ----------
    arrays : MoveArrays
        The reduced problem's matrices (:meth:`MoveArrays.of`).
    chosen : ndarray, shape (k,), int64
        A connected cover (local indices).
    deadline : float
        :func:`time.perf_counter` value after which no new search starts.
    seed : int
        Order in which the standpoints are tried (a permutation; 0 is a fixed shuffle too).
    three_for_two : bool
        Also search M2 when M1 finds nothing.
    work : int
        Work budget of each search (inner-loop operations).

    Returns
    -------
    ExchangeResult
        ``chosen`` is never larger than the input and is a connected cover.

    Raises
    ------
    SolverError
        A move produced a set that fails the independent re-check (an internal error).
    """
    t = time.perf_counter()
    rng = np.random.default_rng(seed)
    best = np.unique(np.asarray(chosen, np.int64))
    n21 = n32 = 0
    c = arrays.cover
    s = arrays.scanners
    a = arrays.adjacency
    while len(best) > 1 and time.perf_counter() < deadline:
        order = rng.permutation(len(best)).astype(np.int64)
        move = _find_two_for_one(
            c.indptr, c.indices, s.indptr, s.indices, a.indptr, a.indices,
            arrays.forced, best, order, work,
        )  # fmt: skip
        if len(move) == 3:
            new = np.setdiff1d(best, move[:2])
            if move[2] >= 0:
                new = np.union1d(new, move[2:3])
            n21 += 1
        elif three_for_two and len(best) > 2 and time.perf_counter() < deadline:
            move = _find_three_for_two(
                c.indptr, c.indices, s.indptr, s.indices, a.indptr, a.indices,
                arrays.forced, best, order, work,
            )  # fmt: skip
            if len(move) != 5:
                break
            new = np.union1d(np.setdiff1d(best, move[:3]), move[3:][move[3:] >= 0])
            n32 += 1
        else:
            break
        if len(new) >= len(best) or not _is_cover(arrays, new) or not is_connected(a, new):
            raise SolverError(
                "internal error: an exchange move gave an invalid or larger plan "
                f"(move {move.tolist()}); please report it with the site."
            )
        best = new
    return ExchangeResult(
        chosen=best, two_for_one=n21, three_for_two=n32, seconds=time.perf_counter() - t
    )
