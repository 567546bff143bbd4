"""Weighted swap search: a fast local search for small connected covers.

The exchange moves of :mod:`planner.network.moves` only ever shrink the incumbent, so they stop
at the first plan no 2-for-1 or 3-for-2 improves, and an LNS step costs a SCIP solve (about
two seconds). :func:`improve_by_swaps` instead walks through sets of one standpoint fewer than
the best plan, swapping one standpoint out and one in at a time (about 10 000-30 000 swaps a
second on the block and Helsinki), guided by piece weights that grow while a piece stays
unscanned: the configuration-checking local search of the minimum connected dominating set
literature (Wang, Cai et al. 2017, *CCDS*; Li et al., *NuCDS*), on the set-cover side.

State: a set ``S`` that induces a connected subgraph of the overlap graph ``G`` and holds every
forced candidate; ``cnt[p]`` = standpoints of ``S`` scanning target piece ``p``; a weight
``w[p] >= 1`` per piece. ``loss(v)`` = weight of the pieces only ``v`` scans in ``S``;
``gain(u)`` = weight of the unscanned pieces ``u`` scans. A candidate is *removable* when it is
in ``S``, not forced, not a cut vertex of ``G[S]`` and not the one added in the last step.

Each step:

(S1) ``S`` scans every piece: it is a connected cover; record it if smaller than the best, then
     remove the removable ``v`` of least loss (ties: the least recently moved). ``|S|`` drops
     by one.
(S2) otherwise swap: remove a removable ``v`` (with probability ``noise`` uniformly at random,
     else of least loss), pick an unscanned piece ``p`` at random and add the scanner ``u`` of
     ``p`` adjacent to ``S ∖ {v}`` of largest gain (ties: least recently moved) among those
     *in configuration* (a removed candidate is in configuration again only once a neighbour
     has moved: no immediate undo); if no scanner of ``p`` is adjacent, ``u`` is the candidate
     adjacent to ``S ∖ {v}`` nearest by hops to ``p``'s scanners, largest gain among the
     nearest (a step towards ``p``); if every candidate adjacent to ``S ∖ {v}`` is out of
     configuration, the least recently moved of them. Then every unscanned piece's weight
     grows by one; when
     the mean weight passes ``WEIGHT_CAP`` all weights are halved (rounded up).

Why every recorded plan is a connected cover: ``S`` stays connected (a removed ``v`` is no cut
vertex, so ``G[S ∖ {v}]`` is connected, and the added ``u`` is adjacent to it), forced
candidates are never removed, and (S1) records ``S`` only when every piece is scanned
(``cnt > 0``). :func:`improve_by_swaps` still re-checks the returned plan independently. The
search proves nothing: it is a heuristic for the incumbent, stopped by its deadline, a step
budget or ``should_stop``.

Measured (README, method notes of session 11): alone, from the warm start, Helsinki 300 m at
30 m reaches 47 standpoints in 25-60 s and then stalls (the LNS alone took 200-280 s to reach
47), the block at 34 m 35 in 17 s. Opening every LNS turn (:mod:`planner.network.lns`), it
took Helsinki 30 m to 46, the best plan known.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, SolverError
from planner.network.greedy import is_connected
from planner.network.moves import MoveArrays, _is_cover

#: Probability that a swap removes a random removable standpoint instead of the least loss.
SWAP_NOISE = 0.3
#: Mean piece weight at which all weights are halved.
WEIGHT_CAP = 300
#: Steps per call of the kernel between checks of the deadline (a few milliseconds).
CHUNK_STEPS = 1000

# Indices into the kernel's scalar state array.
_K, _N_UNC, _BEST_K, _LAST, _TOTAL_W, _STEP = range(6)


@dataclass(frozen=True, slots=True, kw_only=True)
class SwapResult:
    """Outcome of :func:`improve_by_swaps`.

    Attributes
    ----------
    chosen : ndarray, shape (k,), int64
        The smallest connected cover seen (local indices, sorted); never larger than the start.
    steps : int
        Steps (S1 or S2) run.
    improvements : int
        Times a plan smaller than every one before was recorded.
    seconds : float
        Wall-clock time, seconds.
    """

    chosen: NDArray[np.int64]
    steps: int
    improvements: int
    seconds: float


class _State:
    """The walk's arrays (kept across kernel calls so that the walk goes on where it stopped)."""

    def __init__(self, arrays: MoveArrays, start: NDArray[np.int64], seed: int) -> None:
        m, q = arrays.cover.shape
        self.in_s = np.zeros(m, np.bool_)
        self.members = np.empty(m, np.int64)
        self.pos = np.full(m, -1, np.int64)
        self.cnt = np.zeros(q, np.int64)
        self.w = np.ones(q, np.int64)
        self.nb = np.zeros(m, np.int64)
        self.conf = np.ones(m, np.bool_)
        self.stamp = np.zeros(m, np.int64)
        self.unc = np.arange(q, dtype=np.int64)
        self.upos = np.arange(q, dtype=np.int64)
        self.best = np.empty(m, np.int64)
        self.scal = np.zeros(6, np.int64)
        self.scal[_N_UNC] = q
        self.scal[_BEST_K] = m + 1
        self.scal[_LAST] = -1
        self.scal[_TOTAL_W] = q
        # the walk's own random numbers (xorshift64, seeded by splitmix64): no global state
        z = (seed * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) % 2**64
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) % 2**64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) % 2**64
        self.rng = np.array([(z ^ (z >> 31)) or 1], np.uint64)
        # scratch of the kernel
        self.adj_buf = np.empty(max(1, arrays.adjacency.nnz), np.int64)
        self.scratch = np.empty((8, m + 1), np.int64)  # dist, queue; 6 for _cut_vertices
        self.art = np.zeros(m, np.bool_)
        c, a = arrays.cover, arrays.adjacency
        _insert_all(
            c.indptr, c.indices, a.indptr, a.indices, start,
            self.in_s, self.members, self.pos, self.cnt, self.nb, self.unc, self.upos, self.scal,
        )  # fmt: skip


@numba.njit(cache=True)
def _next(rng: NDArray[np.uint64]) -> np.uint64:
    """The next xorshift64 number (``rng[0]`` is the state, never 0)."""
    x = rng[0]
    x ^= x << np.uint64(13)
    x ^= x >> np.uint64(7)
    x ^= x << np.uint64(17)
    rng[0] = x
    return x


@numba.njit(cache=True)
def _below(rng: NDArray[np.uint64], n: int) -> int:
    """A random integer in ``[0, n)`` (``n >= 1``)."""
    return int(_next(rng) % np.uint64(n))


@numba.njit(cache=True)
def _uniform(rng: NDArray[np.uint64]) -> float:
    """A random float in ``[0, 1)``."""
    return float(_next(rng) >> np.uint64(11)) / 9007199254740992.0


@numba.njit(cache=True)
def _add(
    u: int,
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    pos: NDArray[np.int64],
    cnt: NDArray[np.int64],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    unc: NDArray[np.int64],
    upos: NDArray[np.int64],
    scal: NDArray[np.int64],
) -> None:
    k = scal[_K]
    in_s[u] = True
    members[k] = u
    pos[u] = k
    scal[_K] = k + 1
    n_unc = scal[_N_UNC]
    for e in range(c_indptr[u], c_indptr[u + 1]):
        p = c_indices[e]
        cnt[p] += 1
        if cnt[p] == 1:  # p leaves the unscanned list
            j = upos[p]
            last = unc[n_unc - 1]
            unc[j] = last
            upos[last] = j
            upos[p] = -1
            n_unc -= 1
    scal[_N_UNC] = n_unc
    for e in range(a_indptr[u], a_indptr[u + 1]):
        x = a_indices[e]
        nb[x] += 1
        conf[x] = True


@numba.njit(cache=True)
def _remove(
    v: int,
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    pos: NDArray[np.int64],
    cnt: NDArray[np.int64],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    unc: NDArray[np.int64],
    upos: NDArray[np.int64],
    scal: NDArray[np.int64],
) -> None:
    k = scal[_K] - 1
    in_s[v] = False
    i = pos[v]
    last = members[k]
    members[i] = last
    pos[last] = i
    pos[v] = -1
    scal[_K] = k
    n_unc = scal[_N_UNC]
    for e in range(c_indptr[v], c_indptr[v + 1]):
        p = c_indices[e]
        cnt[p] -= 1
        if cnt[p] == 0:  # p joins the unscanned list
            unc[n_unc] = p
            upos[p] = n_unc
            n_unc += 1
    scal[_N_UNC] = n_unc
    for e in range(a_indptr[v], a_indptr[v + 1]):
        x = a_indices[e]
        nb[x] -= 1
        conf[x] = True
    conf[v] = False  # (S2): no immediate undo


@numba.njit(cache=True)
def _insert_all(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    start: NDArray[np.int64],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    pos: NDArray[np.int64],
    cnt: NDArray[np.int64],
    nb: NDArray[np.int64],
    unc: NDArray[np.int64],
    upos: NDArray[np.int64],
    scal: NDArray[np.int64],
) -> None:
    conf = np.ones(len(in_s), np.bool_)
    for u in start:
        _add(u, c_indptr, c_indices, a_indptr, a_indices, in_s, members, pos, cnt, nb, conf,
             unc, upos, scal)  # fmt: skip


@numba.njit(cache=True)
def _induced_csr(
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    k: int,
    pos: NDArray[np.int64],
    ptr: NDArray[np.int64],
    adj_buf: NDArray[np.int64],
) -> None:
    """``G[S]`` in CSR (``ptr``, ``adj_buf``) over the positions of ``members``."""
    n = 0
    ptr[0] = 0
    for i in range(k):
        u = members[i]
        for e in range(a_indptr[u], a_indptr[u + 1]):
            x = a_indices[e]
            if in_s[x]:
                adj_buf[n] = pos[x]
                n += 1
        ptr[i + 1] = n


@numba.njit(cache=True)
def _cut_vertices(
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    k: int,
    pos: NDArray[np.int64],
    art: NDArray[np.bool_],
    adj_buf: NDArray[np.int64],
    scratch: NDArray[np.int64],
) -> None:
    """``art[i]``: ``members[i]`` is a cut vertex of ``G[S]`` (iterative Tarjan)."""
    ptr = scratch[0]
    disc = scratch[1]
    low = scratch[2]
    parent = scratch[3]
    it = scratch[4]
    stack = scratch[5]
    _induced_csr(a_indptr, a_indices, in_s, members, k, pos, ptr, adj_buf)
    for i in range(k):
        disc[i] = -1
        art[i] = False
    t = 0
    for root in range(k):
        if disc[root] >= 0:
            continue
        children = 0
        top = 0
        stack[0] = root
        parent[root] = -1
        disc[root] = low[root] = t
        t += 1
        it[root] = ptr[root]
        while top >= 0:
            u = stack[top]
            if it[u] < ptr[u + 1]:
                v = adj_buf[it[u]]
                it[u] += 1
                if disc[v] < 0:
                    parent[v] = u
                    disc[v] = low[v] = t
                    t += 1
                    it[v] = ptr[v]
                    top += 1
                    stack[top] = v
                    if u == root:
                        children += 1
                elif v != parent[u] and disc[v] < low[u]:
                    low[u] = disc[v]
            else:
                top -= 1
                p = parent[u]
                if p >= 0:
                    if low[u] < low[p]:
                        low[p] = low[u]
                    if p != root and low[u] >= disc[p]:
                        art[p] = True
        if children > 1:
            art[root] = True


@numba.njit(cache=True)
def _gain(
    u: int, c_indptr: NDArray[Any], c_indices: NDArray[Any], cnt: NDArray[np.int64],
    w: NDArray[np.int64],
) -> int:  # fmt: skip
    g = 0
    for f in range(c_indptr[u], c_indptr[u + 1]):
        p = c_indices[f]
        if cnt[p] == 0:
            g += w[p]
    return g


@numba.njit(cache=True)
def _choose_removal(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    forced: NDArray[np.bool_],
    members: NDArray[np.int64],
    k: int,
    art: NDArray[np.bool_],
    last: int,
    cnt: NDArray[np.int64],
    w: NDArray[np.int64],
    stamp: NDArray[np.int64],
    at_random: bool,
    rng: NDArray[np.uint64],
) -> int:
    best = -1
    if at_random:  # uniform among the removable (reservoir sampling)
        seen = 0
        for i in range(k):
            v = members[i]
            if not (forced[v] or art[i] or v == last):
                seen += 1
                if _below(rng, seen) == 0:
                    best = v
        return best
    best_loss = 1 << 62
    best_stamp = 0
    for i in range(k):
        v = members[i]
        if forced[v] or art[i] or v == last:
            continue
        loss = 0
        for e in range(c_indptr[v], c_indptr[v + 1]):
            p = c_indices[e]
            if cnt[p] == 1:
                loss += w[p]
        if loss < best_loss or (loss == best_loss and stamp[v] < best_stamp):
            best, best_loss, best_stamp = v, loss, stamp[v]
    return best


@numba.njit(cache=True)
def _largest_gain(
    cands: NDArray[Any],
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    cnt: NDArray[np.int64],
    w: NDArray[np.int64],
    stamp: NDArray[np.int64],
) -> int:
    """Of ``cands`` outside ``S``, adjacent to it and in configuration, the one of largest gain
    (ties: least recently moved, then the first); -1 if none."""
    best, best_gain, best_stamp = -1, -1, 0
    for u in cands:
        if in_s[u] or nb[u] == 0 or not conf[u]:
            continue
        g = _gain(u, c_indptr, c_indices, cnt, w)
        if g > best_gain or (g == best_gain and stamp[u] < best_stamp):
            best, best_gain, best_stamp = u, g, stamp[u]
    return best


@numba.njit(cache=True)
def _choose_addition(
    p: int,
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    cnt: NDArray[np.int64],
    w: NDArray[np.int64],
    stamp: NDArray[np.int64],
    dist: NDArray[np.int64],
    queue: NDArray[np.int64],
) -> int:
    best = _largest_gain(
        s_indices[s_indptr[p] : s_indptr[p + 1]], c_indptr, c_indices, in_s, nb, conf, cnt, w, stamp
    )
    if best >= 0:
        return best
    return _towards(p, c_indptr, c_indices, s_indptr, s_indices, a_indptr, a_indices, in_s, nb,
                    conf, cnt, w, stamp, dist, queue)  # fmt: skip


@numba.njit(cache=True)
def _towards(
    p: int,
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    in_s: NDArray[np.bool_],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    cnt: NDArray[np.int64],
    w: NDArray[np.int64],
    stamp: NDArray[np.int64],
    dist: NDArray[np.int64],
    queue: NDArray[np.int64],
) -> int:
    """No scanner of ``p`` touches ``S``: the candidate adjacent to ``S`` nearest to them.

    Breadth-first from ``p``'s scanners through candidates outside ``S`` to the nearest level
    that touches ``S`` (all of that level is queued when its first node is dequeued), then the
    largest gain on that level (ties: least recently moved).
    """
    dist[:] = -1
    head = tail = 0
    for e in range(s_indptr[p], s_indptr[p + 1]):
        u = s_indices[e]
        dist[u] = 0
        queue[tail] = u
        tail += 1
    level = -1
    while head < tail:
        x = queue[head]
        head += 1
        if nb[x] > 0 and conf[x]:
            level = dist[x]
            break
        for f in range(a_indptr[x], a_indptr[x + 1]):
            y = a_indices[f]
            if dist[y] < 0 and not in_s[y]:
                dist[y] = dist[x] + 1
                queue[tail] = y
                tail += 1
    seen = queue[:tail]  # none of them is in S
    best = _largest_gain(
        seen[dist[seen] == level], c_indptr, c_indices, in_s, nb, conf, cnt, w, stamp
    )
    best_stamp = 0
    if best < 0:  # every neighbour of S is out of configuration: take the oldest
        for u in range(len(in_s)):
            if not in_s[u] and nb[u] > 0 and (best < 0 or stamp[u] < best_stamp):
                best, best_stamp = u, stamp[u]
    return best


@numba.njit(cache=True, nogil=True)
def _walk(
    c_indptr: NDArray[Any],
    c_indices: NDArray[Any],
    s_indptr: NDArray[Any],
    s_indices: NDArray[Any],
    a_indptr: NDArray[Any],
    a_indices: NDArray[Any],
    forced: NDArray[np.bool_],
    in_s: NDArray[np.bool_],
    members: NDArray[np.int64],
    pos: NDArray[np.int64],
    cnt: NDArray[np.int64],
    w: NDArray[np.int64],
    nb: NDArray[np.int64],
    conf: NDArray[np.bool_],
    stamp: NDArray[np.int64],
    unc: NDArray[np.int64],
    upos: NDArray[np.int64],
    best: NDArray[np.int64],
    scal: NDArray[np.int64],
    rng: NDArray[np.uint64],
    adj_buf: NDArray[np.int64],
    scratch: NDArray[np.int64],
    art: NDArray[np.bool_],
    n_steps: int,
    noise: float,
    cap: int,
) -> int:
    """Run ``n_steps`` steps (S1)/(S2) from the state; returns the improvements recorded."""
    q = len(cnt)
    dist = scratch[0]
    queue = scratch[1]
    gains = 0
    for _ in range(n_steps):
        scal[_STEP] += 1
        step = scal[_STEP]
        k = scal[_K]
        feasible = scal[_N_UNC] == 0
        if feasible and k < scal[_BEST_K]:  # (S1): record
            scal[_BEST_K] = k
            best[:k] = members[:k]
            gains += 1
        if k <= 1:
            break  # a single standpoint covers everything (or nothing is left to swap)
        _cut_vertices(a_indptr, a_indices, in_s, members, k, pos, art, adj_buf, scratch[2:])
        at_random = (not feasible) and noise > 0 and _uniform(rng) < noise
        v = _choose_removal(c_indptr, c_indices, forced, members, k, art, scal[_LAST], cnt, w,
                            stamp, at_random, rng)  # fmt: skip
        if v < 0:
            break  # every standpoint is forced or a cut vertex
        _remove(v, c_indptr, c_indices, a_indptr, a_indices, in_s, members, pos, cnt, nb, conf,
                unc, upos, scal)  # fmt: skip
        stamp[v] = step
        scal[_LAST] = -1
        if feasible:
            continue  # (S1): one standpoint fewer
        # (S2): the addition
        p = unc[_below(rng, scal[_N_UNC])]
        u = _choose_addition(p, c_indptr, c_indices, s_indptr, s_indices, a_indptr, a_indices,
                             in_s, nb, conf, cnt, w, stamp, dist, queue)  # fmt: skip
        if u < 0:
            break
        _add(u, c_indptr, c_indices, a_indptr, a_indices, in_s, members, pos, cnt, nb, conf,
             unc, upos, scal)  # fmt: skip
        stamp[u] = step
        scal[_LAST] = u
        n_unc = scal[_N_UNC]
        for j in range(n_unc):
            w[unc[j]] += 1
        scal[_TOTAL_W] += n_unc
        if scal[_TOTAL_W] > cap * q:
            total = 0
            for pp in range(q):
                w[pp] = (w[pp] + 1) // 2
                total += w[pp]
            scal[_TOTAL_W] = total
    if scal[_N_UNC] == 0 and scal[_K] < scal[_BEST_K]:
        scal[_BEST_K] = scal[_K]
        best[: scal[_K]] = members[: scal[_K]]
        gains += 1
    return gains


def improve_by_swaps(
    arrays: MoveArrays,
    chosen: NDArray[np.int64],
    *,
    deadline: float,
    seed: int = 0,
    max_steps: int | None = None,
    noise: float = SWAP_NOISE,
    should_stop: Callable[[], bool] | None = None,
    on_improve: Callable[[NDArray[np.int64]], None] | None = None,
) -> SwapResult:
    """Weighted swap search from the connected cover ``chosen`` (see the module docstring).

    Parameters
    ----------
    arrays : MoveArrays
        The reduced problem's matrices (:meth:`planner.network.moves.MoveArrays.of`).
    chosen : ndarray, shape (k,), int64
        A connected cover (local indices) holding every forced candidate.
    deadline : float
        :func:`time.perf_counter` value at which to stop (checked every ``CHUNK_STEPS`` steps).
    seed : int
        Seed of the walk; with ``max_steps`` the result depends on nothing else.
    max_steps : int, optional
        Stop after this many steps (rounded up to ``CHUNK_STEPS``).
    noise : float
        Probability in [0, 1] of a random removal in a swap (:data:`SWAP_NOISE`).
    should_stop : callable, optional
        Polled between chunks; ``True`` stops the search.
    on_improve : callable, optional
        ``on_improve(chosen_local)`` with each plan smaller than every one before (sorted).

    Returns
    -------
    SwapResult
        ``chosen`` is a connected cover never larger than the input.

    Raises
    ------
    ParameterError
        ``chosen`` is not a connected cover holding the forced candidates, or ``noise`` is
        outside [0, 1].
    SolverError
        The walk recorded a set that fails the independent re-check (an internal error).
    """
    t = time.perf_counter()
    if not 0.0 <= noise <= 1.0:
        raise ParameterError(f"noise must be in [0, 1], got {noise!r}.")
    start = np.unique(np.asarray(chosen, np.int64))
    m = arrays.cover.shape[0]
    inside = len(start) > 0 and start[0] >= 0 and start[-1] < m
    # _is_cover: every target scanned and every forced candidate held
    if not inside or not _is_cover(arrays, start) or not is_connected(arrays.adjacency, start):
        raise ParameterError(
            "improve_by_swaps needs a connected cover of the reduced problem that holds every "
            "forced candidate (local indices); start from planner.network.lns.warm_start."
        )
    state = _State(arrays, start, seed)
    best = start
    steps = gains = 0
    c, s, a = arrays.cover, arrays.scanners, arrays.adjacency
    while time.perf_counter() < deadline and not (should_stop and should_stop()):
        if max_steps is not None and steps >= max_steps:
            break
        before = int(state.scal[_STEP])
        got = _walk(
            c.indptr, c.indices, s.indptr, s.indices, a.indptr, a.indices, arrays.forced,
            state.in_s, state.members, state.pos, state.cnt, state.w, state.nb, state.conf,
            state.stamp, state.unc, state.upos, state.best, state.scal, state.rng, state.adj_buf,
            state.scratch, state.art, CHUNK_STEPS, float(noise), WEIGHT_CAP,
        )  # fmt: skip
        ran = int(state.scal[_STEP]) - before
        steps += ran
        if got:
            new = np.sort(state.best[: state.scal[_BEST_K]])
            if len(new) < len(best):
                if not (_is_cover(arrays, new) and is_connected(a, new)):
                    raise SolverError(
                        "internal error: the swap search recorded an invalid plan; please "
                        "report it with the site."
                    )
                best, gains = new, gains + 1
                if on_improve is not None:
                    on_improve(best)
        if ran < CHUNK_STEPS:
            break  # the walk cannot go on (every standpoint forced or a cut vertex)
    return SwapResult(chosen=best, steps=steps, improvements=gains, seconds=time.perf_counter() - t)
