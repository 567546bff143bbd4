"""Exact search: is there a connected cover of at most ``k`` standpoints? (small ``k`` only).

On sites the size of the campus the optimum is 4-6 standpoints while the plain cover's bound
is one less, and SCIP needs seconds of root restarts to prove that no connected cover of the
plain size exists. For such small ``k`` a complete branch-and-bound over the candidates, on
bitsets, decides it faster. :func:`connected_cover_at_most` answers the question for the
reduced problem (:class:`~planner.network.presolve.Presolved`), with a time limit.

Search (a depth-first enumeration, complete unless stopped)
-----------------------------------------------------------
A node of the tree is a chosen set ``P`` (the forced candidates ``F`` at the root), the target
pieces ``U`` that ``P`` does not scan, and the set ``X`` of *excluded* candidates. ``r = k −
|P|`` candidates may still be added. The subtree of a node enumerates every connected cover
``S ⊇ P`` with ``|S| <= k`` and ``S ∩ X = ∅``. ``A`` (the *allowed* candidates) are those
outside ``X ∪ P`` within ``r`` hops of ``P`` through such candidates (all outside ``X ∪ P``
when ``P = ∅``): a connected ``S`` adds only candidates of ``A``.

(B1) ``U ≠ ∅``: every such ``S`` holds a scanner of ``p``, the piece of ``U`` with the fewest
     scanners in ``A``. The children add each of them in turn; after the child of ``v`` is
     done, ``v`` joins ``X`` for its later siblings (every cover holding ``v`` was enumerated
     in that child), and leaves it when the node is done.
(B2) ``G[P]`` disconnected: every such ``S`` holds, for each component ``C`` of ``G[P]``, a
     neighbour of ``C`` outside ``P`` (a path leaves ``C`` towards the rest). Children as in
     (B1) over those neighbours in ``A``, for the component with the fewest; where ``U ≠ ∅``
     too, (B1) or (B2), whichever has fewer children (this is what makes the search fast:
     the campus at 50 m, "no connected cover of 5", took 2.1 M nodes with (B1) alone and
     9 000 with the choice).
(B3) ``U = ∅`` and ``G[P]`` connected: ``P`` is a solution (of at most ``k`` nodes).

Pruning (each rule only discards nodes whose subtree holds no solution):

(R1) ``r = 0`` and ``P`` is not a solution.
(R2) a piece of ``U`` has no scanner in ``A``, or a component of ``G[P]`` (if there are two
     or more) no neighbour in ``A``.
(R3) ``r = 1``: the last candidate must scan all of ``U`` and join every component of
     ``G[P]`` (be adjacent to each); the candidates doing so are found by intersecting the
     scanner bitsets of ``U``'s pieces (rarest first, so the intersection empties early) with
     ``P``'s neighbours, so no child is made.

With (B1)-(B3) the subtree of the root enumerates every connected cover of at most ``k``
nodes, so "none found and not stopped" proves the optimum is above ``k``. The search is
exponential in ``k``; it runs only under a time limit, which turns its answer into
"unknown". Tests: ``tests/test_network_kcover.py`` (exhaustive search on random instances and
relay chains, with and without presolve and pins).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.coverage.registrability import _popcount
from planner.errors import ParameterError
from planner.network.presolve import Presolved

#: How often the watcher thread checks the time limit and ``should_stop``, seconds.
POLL_S = 0.02
#: Search-tree nodes between two looks at the stop flag.
POLL_NODES = 256


@dataclass(frozen=True)
class KCoverResult:
    """Outcome of :func:`connected_cover_at_most`.

    Attributes
    ----------
    status : str
        ``"none"`` (proven: no connected cover of at most ``k`` nodes), ``"found"`` or
        ``"stopped"`` (time limit or stop request: nothing is known).
    chosen : ndarray, shape (j,), int64
        With ``"found"``, a connected cover of ``j <= k`` reduced candidates (indices into
        ``pre.rows``, ascending); else empty.
    nodes : int
        Search-tree nodes visited.
    """

    status: str
    chosen: NDArray[np.int64]
    nodes: int


# Bitsets: a row of uint64 words, bit i of word i >> 6 is element i.


@numba.njit(cache=True)
def _bits(indptr, indices, width):  # type: ignore[no-untyped-def]
    """Rows of a CSR pattern as bitsets, shape (rows, ceil(width / 64))."""
    rows = len(indptr) - 1
    out = np.zeros((rows, (width + 63) // 64), np.uint64)
    for i in range(rows):
        for t in range(indptr[i], indptr[i + 1]):
            j = indices[t]
            out[i, j >> 6] |= np.uint64(1) << np.uint64(j & 63)
    return out


@numba.njit(cache=True)
def _low(x):  # type: ignore[no-untyped-def]
    """Index of the lowest set bit of a non-zero word."""
    return _popcount((x & (~x + np.uint64(1))) - np.uint64(1))


@numba.njit(cache=True)
def _has(bits, i):  # type: ignore[no-untyped-def]
    return (bits[i >> 6] >> np.uint64(i & 63)) & np.uint64(1) != 0


@numba.njit(cache=True)
def _set(bits, i):  # type: ignore[no-untyped-def]
    bits[i >> 6] |= np.uint64(1) << np.uint64(i & 63)


@numba.njit(cache=True)
def _clear(bits, i):  # type: ignore[no-untyped-def]
    bits[i >> 6] &= ~(np.uint64(1) << np.uint64(i & 63))


@numba.njit(cache=True)
def _first(bits):  # type: ignore[no-untyped-def]
    """Lowest element of a bitset, or -1 when it is empty."""
    for w in range(bits.shape[0]):
        if bits[w] != 0:
            return w * 64 + _low(bits[w])
    return -1


@numba.njit(cache=True)
def _count(bits):  # type: ignore[no-untyped-def]
    c = 0
    for w in range(bits.shape[0]):
        c += _popcount(bits[w])
    return c


@numba.njit(cache=True)
def _components(chosen, m, adj, comp):  # type: ignore[no-untyped-def]
    """Label ``comp[:m]`` with the components of ``G[chosen[:m]]``; returns their number."""
    for i in range(m):
        comp[i] = -1
    n_comp = 0
    for s in range(m):
        if comp[s] >= 0:
            continue
        comp[s] = n_comp
        stack = [s]
        while stack:
            i = stack.pop()
            for j in range(m):
                if comp[j] < 0 and _has(adj[chosen[i]], chosen[j]):
                    comp[j] = n_comp
                    stack.append(j)
        n_comp += 1
    return n_comp


@numba.njit(cache=True)
def _allowed(chosen, m, r, adj, free, allow, front, nxt):  # type: ignore[no-untyped-def]
    """``allow`` := ``A``, the candidates of ``free`` (outside ``X ∪ P``) within ``r`` hops of
    ``P`` through candidates of ``free`` (all of ``free`` when ``P`` is empty)."""
    wn = allow.shape[0]
    if m == 0:
        allow[:] = free
        return
    front[:] = 0
    for i in range(m):
        front |= adj[chosen[i]]
    front &= free
    allow[:] = front
    for _level in range(1, r):
        nxt[:] = 0
        for w0 in range(wn):
            x = front[w0]
            while x != 0:
                b = _low(x)
                x &= ~(np.uint64(1) << np.uint64(b))
                nxt |= adj[w0 * 64 + b]
        nxt &= free & ~allow
        if _first(nxt) < 0:
            return
        allow |= nxt
        front[:] = nxt


@numba.njit(cache=True)
def _neighbours(chosen, m, comp, c, adj, allow, out):  # type: ignore[no-untyped-def]
    """``out`` := the neighbours in ``allow`` of component ``c`` of ``G[chosen[:m]]``; their
    number."""
    out[:] = 0
    for i in range(m):
        if comp[i] == c:
            out |= adj[chosen[i]]
    out &= allow
    return _count(out)


@numba.njit(cache=True)
def _join(chosen, m, n_comp, comp, adj, cand):  # type: ignore[no-untyped-def]
    """A candidate of ``cand`` adjacent to every component of ``G[chosen[:m]]``, or -1."""
    for w in range(cand.shape[0]):
        x = cand[w]
        while x != 0:
            b = _low(x)
            x &= ~(np.uint64(1) << np.uint64(b))
            v = w * 64 + b
            ok = True
            for c in range(n_comp):
                touch = False
                for i in range(m):
                    if comp[i] == c and _has(adj[chosen[i]], v):
                        touch = True
                        break
                if not touch:
                    ok = False
                    break
            if ok:
                return v
    return -1


@numba.njit(cache=True)
def _last(chosen, m, adj, free, unc, scan_bits, cand, comp):  # type: ignore[no-untyped-def]
    """(R3): a candidate that completes ``P`` to a solution, or -1 (``cand`` is scratch)."""
    if m == 0:
        cand[:] = free
    else:
        cand[:] = 0
        for i in range(m):
            cand |= adj[chosen[i]]
        cand &= free
    for w0 in range(unc.shape[0]):
        x = unc[w0]
        while x != 0:
            b = _low(x)
            x &= ~(np.uint64(1) << np.uint64(b))
            cand &= scan_bits[w0 * 64 + b]
            if _first(cand) < 0:
                return -1
    return _join(chosen, m, _components(chosen, m, adj, comp), comp, adj, cand)


@numba.njit(cache=True)
def _rarest(unc, scan_bits, allow):  # type: ignore[no-untyped-def]
    """(B1): the piece of ``unc`` with the fewest scanners in ``allow``, and that number."""
    p, best = -1, allow.shape[0] * 64 + 1
    for w0 in range(unc.shape[0]):
        x = unc[w0]
        while x != 0 and best > 0:
            b = _low(x)
            x &= ~(np.uint64(1) << np.uint64(b))
            j = w0 * 64 + b
            c = 0
            for w in range(allow.shape[0]):
                c += _popcount(scan_bits[j, w] & allow[w])
            if c < best:
                p, best = j, c
    return p, best


class _Work(NamedTuple):
    """Scratch of :func:`_expand`: component labels of ``P``; three candidate bitsets."""

    comp: NDArray[np.int64]
    sets: NDArray[np.uint64]


@numba.njit(cache=True)
def _expand(chosen, m, r, adj, free, unc, scan_bits, cand, work):  # type: ignore[no-untyped-def]
    """Fill ``cand`` with the children of the node ``P = chosen[:m]`` (``r`` left, ``U = unc``,
    ``free`` the candidates outside ``X ∪ P``); -1 when ``P`` is a solution, ``v >= 0`` when
    ``P + v`` is one, else -2."""
    comp, allow, front, nxt = work.comp, work.sets[0], work.sets[1], work.sets[2]
    cand[:] = 0
    covered = _first(unc) < 0
    n_comp = _components(chosen, m, adj, comp)
    if covered and n_comp <= 1:  # (B3)
        return -1
    if r == 1 and not covered:  # (R3)
        hit = _last(chosen, m, adj, free, unc, scan_bits, nxt, comp)
        return hit if hit >= 0 else -2
    if r < 1:  # (R1)
        return -2
    _allowed(chosen, m, r, adj, free, allow, front, nxt)
    best = allow.shape[0] * 64 + 1
    if not covered:  # (B1)
        p, best = _rarest(unc, scan_bits, allow)
        if best > 0:
            cand[:] = scan_bits[p] & allow
    if n_comp >= 2 and best > 0:  # (B2)
        for c in range(n_comp):
            size = _neighbours(chosen, m, comp, c, adj, allow, nxt)
            if size < best:
                best = size
                cand[:] = nxt
    if r == 1:  # (R3) for a relay: it must touch every component
        hit = _join(chosen, m, n_comp, comp, adj, cand)
        cand[:] = 0
        return hit if hit >= 0 else -2
    if best == 0:  # (R2)
        cand[:] = 0
    return -2


@numba.njit(cache=True, nogil=True)
def _search(rows_bits, scan_bits, adj, valid, forced, k, stop):  # type: ignore[no-untyped-def]
    """The search of the module docstring: (status, chosen, nodes); status 0 none, 1 found,
    2 stopped. ``valid`` is the bitset of all candidates."""
    wp = rows_bits.shape[1]
    wn = valid.shape[0]
    m0 = len(forced)
    chosen = np.empty(max(k, m0) + 1, np.int64)
    if m0 > k:
        return 0, chosen[:0], 0
    excluded = np.zeros(wn, np.uint64)
    inp = np.zeros(wn, np.uint64)  # P
    free = np.zeros(wn, np.uint64)  # outside X and P
    work = _Work(np.empty(chosen.shape[0], np.int64), np.zeros((3, wn), np.uint64))
    # per depth: pieces P leaves unscanned (U), children, children tried so far
    unc = np.zeros((k - m0 + 2, wp), np.uint64)
    cand = np.zeros((k - m0 + 2, wn), np.uint64)
    tried = np.zeros((k - m0 + 2, wn), np.uint64)
    for j in range(scan_bits.shape[0]):
        _set(unc[0], j)
    for i in range(m0):
        chosen[i] = forced[i]
        _set(inp, forced[i])
        unc[0] &= ~rows_bits[forced[i]]
    nodes = 0
    depth = 0  # P = chosen[: m0 + depth]
    fresh = True
    while True:
        if fresh:  # expand the node: fill cand[depth] with its children
            fresh = False
            nodes += 1
            if nodes % POLL_NODES == 0 and stop[0] != 0:
                return 2, chosen[:0], nodes
            m = m0 + depth
            tried[depth] = 0
            free[:] = valid & ~excluded & ~inp
            hit = _expand(chosen, m, k - m, adj, free, unc[depth], scan_bits, cand[depth], work)
            if hit == -1:  # (B3)
                return 1, chosen[:m].copy(), nodes
            if hit >= 0:  # (R3)
                chosen[m] = hit
                return 1, chosen[: m + 1].copy(), nodes
        v = _first(cand[depth] & ~tried[depth])
        if v < 0:  # node done: its tried children leave X
            excluded &= ~tried[depth]
            if depth == 0:
                return 0, chosen[:0], nodes
            depth -= 1
            _clear(inp, chosen[m0 + depth])
            continue
        excluded |= tried[depth]  # the children before v are done: X for v's subtree
        _set(tried[depth], v)
        chosen[m0 + depth] = v
        _set(inp, v)
        unc[depth + 1] = unc[depth] & ~rows_bits[v]
        depth += 1
        fresh = True


def connected_cover_at_most(
    pre: Presolved,
    k: int,
    *,
    time_limit_s: float,
    should_stop: Callable[[], bool] | None = None,
    stop: NDArray[np.int8] | None = None,
) -> KCoverResult:
    """Decide whether the reduced problem has a connected cover of at most ``k`` candidates.

    Parameters
    ----------
    pre : Presolved
        Reduced problem with connectivity (its overlap graph is used).
    k : int
        Largest size asked for (small: the search is exponential in ``k``).
    time_limit_s : float
        Wall-clock limit, seconds; at it the answer is ``"stopped"``.
    should_stop : callable, optional
        Polled every ``POLL_S`` seconds from a watcher thread; ``True`` stops the search.
    stop : ndarray, shape (1,), int8, optional
        The flag the search polls (every few hundred nodes); set to 1 before the call it stops
        the search at its first poll (for tests).

    Returns
    -------
    KCoverResult

    Raises
    ------
    ParameterError
        ``pre`` was presolved without connectivity, or ``k`` is negative.
    """
    if k < 0:
        raise ParameterError(f"k must be >= 0, got {k}.")
    graph = pre.graph()
    n, q = pre.cover.shape
    flag = np.zeros(1, np.int8) if stop is None else stop
    # pieces renumbered rarest first: bit order is then the order (R3) intersects them in
    order = np.argsort(np.diff(pre.cover.tocsc().indptr), kind="stable")
    cover = sp.csr_matrix(pre.cover[:, order], dtype=bool)
    rows_bits = _bits(cover.indptr, cover.indices, q)
    by_piece = cover.T.tocsr()
    scan_bits = _bits(by_piece.indptr, by_piece.indices, n)
    adj = _bits(graph.indptr, graph.indices, n)
    valid = _bits(np.array([0, n]), np.arange(n), n)[0]
    forced = np.flatnonzero(pre.forced).astype(np.int64)
    done = threading.Event()
    deadline = time.perf_counter() + max(time_limit_s, 0.0)

    def watch() -> None:
        while not done.wait(POLL_S):
            if time.perf_counter() >= deadline or (should_stop is not None and should_stop()):
                flag[0] = 1
                return

    watcher = threading.Thread(target=watch, name="kcover-watch", daemon=True)
    watcher.start()
    try:
        status, chosen, nodes = _search(rows_bits, scan_bits, adj, valid, forced, int(k), flag)
    finally:
        done.set()
        watcher.join()
    name = ("none", "found", "stopped")[int(status)]
    return KCoverResult(status=name, chosen=np.sort(chosen), nodes=int(nodes))
