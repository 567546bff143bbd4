"""Lower bounds on the number of standpoints that need no connectivity model.

Both are valid for the connected problem too: a connected cover is a cover.

- :func:`packing_bound`: target pieces whose scanner sets are pairwise disjoint each need their
  own standpoint (a greedy packing, rarest pieces first; instant, no LP).
- :func:`cover_bound`: the plain set cover (1)-(4) of the (connectivity-presolved) problem,
  solved by SCIP within a time limit: its optimum, or its dual bound (at least the LP bound of
  the cover once the root LP is solved). Presolve keeps the connected optimum, so the plain cover
  of the reduced problem is a relaxation of the original connected problem. When the reduced
  problem carries the excess-length row (12) (``Presolved.excess``) it is kept: the cover
  (1)-(4) plus (12) is still a relaxation of the connected problem.
- :func:`cover_upper`: the size of one feasible solution of that relaxation (greedy plain cover,
  then the candidates that most help (12) until it holds): the relaxation's optimum, and so
  :func:`cover_bound`, can be no larger, so where it is at most a bound already proven the
  SCIP solve of :func:`cover_bound` cannot raise it and is skipped.
- :func:`cover_lp_dual`: a feasible dual of the plain cover's LP relaxation (HiGHS): any
  ``y >= 0`` with ``Σ_{t scanned by p} y_t <= 1`` for every candidate ``p`` proves
  ``ceil(Σ y_t)`` (weak duality, see its docstring); :func:`presolved_cover_dual` gets one from
  the much smaller LP of the presolved problem; :mod:`planner.district.bound` sums such duals
  over tiles.
- :func:`excess_row`: the excess-length inequality (12) for connected covers, and
  :func:`excess_bound`, the fewest candidates that can satisfy (12) alone (instant).

The excess-length inequality (12)
---------------------------------
Let ``V_i`` be the wall candidate ``i`` scans (every wall, targets or not), ``s_i = |V_i|``,
and for a chosen set ``S`` (``|S| = k``) let ``c(p)`` be the number of chosen candidates that
scan wall point ``p``. The problem's merged pieces partition the scanned walls and a candidate
scans a piece wholly or not at all (:mod:`planner.coverage.pieces`), so with ``S`` the
candidates x pieces incidence and ``len`` the piece lengths, ``s_i = (S len)_i`` and
``|V_i ∩ V_j| = (S diag(len) Sᵀ)_ij`` exactly. Then

``Σ_{i∈S} s_i − |∪_{i∈S} V_i| = ∫ (c(p) − 1)_+ dp``.

If ``S`` is connected in the overlap graph, take a spanning tree ``T`` of ``G[S]``. At a point
``p`` the tree edges whose both ends scan ``p`` form a forest on the ``c(p)`` candidates that
scan it, so there are at most ``c(p) − 1`` of them; integrating,
``Σ_{(i,j)∈T} |V_i ∩ V_j| <= ∫ (c(p) − 1)_+ dp``. Every edge shares at least
``L' = min(min_overlap_m, min over edges of |V_i ∩ V_j|)``, and ``T`` has ``k − 1`` edges.
(``L' = min_overlap_m`` when ``overlap_m`` is the exact shared length, as
:class:`~planner.network.problem.CoverProblem` documents and :mod:`planner.coverage.pieces`
builds it; an edge set thinned by ``registrability="geometry"`` only raises the minimum. The
minimum guards hand-written problems: it is taken over every edge when that costs at most
``EXCESS_EDGE_WORK`` merge steps, else over ``EXCESS_SAMPLE`` random edges, so on a large
problem a hand-written ``overlap_m`` above the shared piece length is caught only if it shows
in that sample.) Every solution scans every target piece wholly,
so ``|∪ V_i| >= W``, the total length of the target pieces (all of their length, not only
the part on target walls) plus that of every other piece that is scanned by each scanner of
some remaining target (every solution holds one of them: the piece is scanned whatever the
solution; found for the rarest targets first within a work budget, and any subset of these
pieces keeps the bound valid). Hence ``Σ_{i∈S} s_i − W >= (k − 1) L'``, i.e.

(12) ``Σ_i (s_i − L') x_i >= W − L'``

(for ``k = 1`` it reads ``s_i >= W``, true for a single-candidate cover). On a reduced problem
(:mod:`planner.network.presolve`) ``W`` is taken over the *original* targets: every solution of
the reduced problem (forced candidates included, pieces dropped by P1-P3 still covered, graph
restricted to the kept candidates) is a connected cover of the original problem, and the kept
candidates' ``s_i`` are their own, unchanged scans.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, cast

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.optimize import linprog

from planner.network.greedy import cover_then_repair
from planner.network.lp import build_cuts_model
from planner.network.presolve import ExcessRow, Presolved
from planner.network.problem import CoverProblem
from planner.network.scip import MilpSettings, solve_milp


def packing_bound(cover: sp.csr_matrix | sp.csc_matrix, forced: NDArray[np.bool_]) -> int:
    """Forced candidates plus a packing of pieces with disjoint scanners (none forced).

    Parameters
    ----------
    cover : scipy.sparse.csr_matrix or csc_matrix, shape (m, q), bool
        Candidate scans target piece (CSC is used as it is: no conversion).
    forced : ndarray, shape (m,), bool
        Candidates every solution contains.

    Returns
    -------
    int
        A lower bound on the size of every cover that contains the forced candidates.
    """
    scanners = (cover if sp.isspmatrix_csc(cover) else sp.csc_matrix(cover)).T.tocsr()
    sizes = np.diff(scanners.indptr)
    used = np.asarray(forced, bool).copy()
    count = int(used.sum())
    for t in np.argsort(sizes, kind="stable"):
        who = scanners.indices[scanners.indptr[t] : scanners.indptr[t + 1]]
        if len(who) and not used[who].any():
            used[who] = True
            count += 1
    return count


def cover_bound(
    pre: Presolved,
    ub: int,
    hint: NDArray[np.int64],
    *,
    time_limit_s: float,
    seed: int,
    should_stop: Callable[[], bool] | None = None,
    stall_s: float | None = None,
) -> tuple[float, NDArray[np.int64] | None]:
    """Lower bound from the plain cover of ``pre`` (see the module docstring).

    Parameters
    ----------
    pre : Presolved
        The reduced problem (its ``excess`` row (12) is kept).
    ub : int
        Upper bound on the optimum (row (4)).
    hint : ndarray (int64)
        A solution to start from (local indices), may be empty.
    time_limit_s : float
        SCIP's time limit, seconds.
    seed : int
        SCIP's seed.
    should_stop : callable, optional
        Polled inside SCIP's callbacks: ``True`` ends the solve with what it has.
    stall_s : float, optional
        Also end the solve once the rounded-up dual bound has not risen for this many seconds
        (the bound is all this stage is for; on Helsinki 300 m at 35 m it reaches its final
        35 after 7 s and then spends the rest of any limit proving the plain optimum).

    Returns
    -------
    bound : float
        ``ceil`` of SCIP's dual bound (the optimum when proven), or ``-inf``.
    chosen : ndarray (int64) or None
        An optimal plain cover (local indices) when proven, else ``None``.
    """
    plain = Presolved(
        rows=pre.rows,
        forced=pre.forced,
        targets=pre.targets,
        cover=pre.cover,
        weight_m=pre.weight_m,
        adjacency=None,
        connectivity=False,
        stats={},
        excess=pre.excess,  # (12) holds for every connected cover: still a relaxation
    )
    built = build_cuts_model(plain, ub, hint)
    best = [-math.inf, time.perf_counter()]  # rounded-up dual, when it last rose

    def event(_chosen: NDArray[np.int64] | None, _primal: float, dual: float) -> None:
        if math.isfinite(dual) and math.ceil(dual - 1e-6) > best[0]:
            best[0], best[1] = math.ceil(dual - 1e-6), time.perf_counter()

    def stop() -> bool:
        if should_stop is not None and should_stop():
            return True
        stalled = time.perf_counter() - best[1] > stall_s if stall_s is not None else False
        return math.isfinite(best[0]) and stalled

    out = solve_milp(
        plain,
        built,
        MilpSettings(time_limit_s=time_limit_s, seed=seed, should_stop=stop, on_event=event),
    )
    if out.optimal and out.chosen is not None:
        return float(len(out.chosen)), out.chosen
    if math.isfinite(out.dual_bound):
        return float(math.ceil(out.dual_bound - 1e-6)), None
    return -math.inf, None


def cover_upper(pre: Presolved) -> int:
    """Size of a feasible solution of the relaxation :func:`cover_bound` solves.

    The greedy plain cover of ``pre`` (forced candidates included), then, while the
    excess-length row (12) of ``pre.excess`` (if any) is violated, the unchosen candidate with
    the largest coefficient ``s_i − L'``; if no candidate is left the relaxation has no
    solution under this construction and ``len(pre.rows)`` (every candidate) is returned, still
    an upper bound on the size of any of its solutions.

    Parameters
    ----------
    pre : Presolved
        The reduced problem.

    Returns
    -------
    int
        Upper bound on the optimum of the plain cover (1)-(4) of ``pre`` plus (12): a bound
        proven at least this large cannot be raised by :func:`cover_bound`.
    """
    m = pre.n_candidates
    picked = np.asarray(pre.forced, bool).copy()
    if pre.cover.shape[1]:
        picked[cover_then_repair(pre.cover, pre.weight_m, None, pre.forced)] = True
    if pre.excess is not None:
        coef = pre.excess.coef_m
        have = float(coef[picked].sum())
        for i in np.argsort(-coef, kind="stable"):
            if have >= pre.excess.rhs_m - 1e-9:
                break
            if not picked[i]:
                picked[i] = True
                have += float(coef[i])
        if have < pre.excess.rhs_m - 1e-9:
            return m
    return int(picked.sum())


def cover_lp_dual(
    cover: sp.csr_matrix | sp.csc_matrix, *, time_limit_s: float = 10.0
) -> NDArray[np.float64]:
    """A feasible dual ``y`` of the plain cover LP ``min Σ x_p, Σ_{p scans t} x_p >= 1, x >= 0``.

    Parameters
    ----------
    cover : scipy.sparse matrix, shape (m, r), bool
        ``cover[p, t]``: candidate ``p`` scans target piece ``t``.
    time_limit_s : float
        HiGHS time limit, seconds.

    Returns
    -------
    ndarray, shape (r,), float64
        ``y >= 0`` with ``cover @ y <= 1`` row by row up to float rounding (HiGHS's duals,
        clipped at 0 and divided by their largest row sum when it exceeds 1, so this holds
        whatever the solver's tolerances); all zeros (still feasible) when HiGHS returns no
        dual (time limit, failure). Weak duality: every cover ``S`` has
        ``|S| >= Σ_{p∈S} Σ_t cover[p, t] y_t = Σ_t y_t |{p ∈ S : p scans t}| >= Σ_t y_t``.
    """
    a = sp.csr_matrix(cover, dtype=float)
    m, r = a.shape
    if m == 0 or r == 0:
        return np.zeros(r)
    res = linprog(
        np.ones(m), A_ub=cast(Any, -a.T.tocsr()), b_ub=-np.ones(r), bounds=(0, None),
        method="highs", options={"time_limit": float(time_limit_s)},
    )  # fmt: skip
    if res.status != 0 or res.ineqlin is None:
        return np.zeros(r)
    y = np.clip(-np.asarray(res.ineqlin.marginals, float), 0.0, None)
    load = a @ y
    top = float(load.max()) if len(load) else 0.0
    return y / top if top > 1.0 else y


#: Targets per forced candidate (its rarest) offered to :func:`presolved_cover_dual`'s LP.
WITNESSES_PER_FORCED = 300


def presolved_cover_dual(
    cover: sp.csr_matrix, targets: NDArray[np.int64], pre: Presolved, *, time_limit_s: float
) -> NDArray[np.float64]:
    """A feasible dual of the plain cover LP of ``cover``, from a small LP the presolve picks.

    Parameters
    ----------
    cover : scipy.sparse.csr_matrix, shape (n, r), bool
        The original problem's candidates x target pieces (``problem.scan[:, targets]``).
    targets : ndarray, shape (r,), int64
        The problem's target pieces (``problem.targets``; ``pre.targets`` is a subset).
    pre : Presolved
        The plain presolve of that problem (rules P1-P5 of :mod:`planner.network.presolve`).
    time_limit_s : float
        HiGHS time limit, seconds.

    Returns
    -------
    ndarray, shape (r,), float64
        ``y >= 0`` with ``cover @ y <= 1`` up to float rounding for *every* original candidate:
        the dual LP restricted to a column subset ``C`` (the other ``y`` are 0) keeps every
        row of ``cover`` (:func:`cover_lp_dual` on ``cover[:, C]``), so feasibility never
        depends on the presolve. ``C``: the reduced problem's targets that no forced candidate
        scans, plus the :data:`WITNESSES_PER_FORCED` targets with the fewest scanners of each
        forced candidate. Why this is (nearly) the full LP's optimum: P1-P5 keep the LP
        optimum (a sole scanner has ``x = 1`` in the LP too, P2/P3 drop implied primal rows,
        P5 moves a dominated ``x_u`` onto its dominator), so the LP optimum is
        ``|forced| + LP(reduced)``; the reduced targets give the second term, and a forced
        candidate's rarest targets (one only it scans when P4 forced it in the first round)
        let the LP pay the first. On the Helsinki tiles the LP shrinks from up to 23 863
        columns (13 M non-zeros) to a few hundred (README, district bound).
    """
    cover = sp.csr_matrix(cover, dtype=bool)
    n, r = cover.shape
    y = np.zeros(r)
    if r == 0 or n == 0:
        return y
    col = np.full(int(max(targets.max(), pre.targets.max(initial=0))) + 1, -1, np.int64)
    col[targets] = np.arange(r)
    red = sp.csr_matrix(pre.cover, dtype=bool)
    free = np.asarray(red[pre.forced].sum(axis=0)).ravel() == 0  # no forced candidate scans it
    keep = [col[pre.targets[free]]]
    forced = pre.rows[pre.forced]
    if len(forced):
        scanners = np.diff(sp.csc_matrix(cover).indptr)
        sub = cover[forced].tocoo()  # (forced candidate, target) pairs, rarest first per row
        order = np.lexsort((scanners[sub.col], sub.row))
        row, c = sub.row[order], sub.col[order]
        start = np.searchsorted(row, row, side="left")
        keep.append(c[np.arange(len(row)) - start < WITNESSES_PER_FORCED])
    cols = np.unique(np.concatenate(keep))
    cols = cols[cols >= 0]
    if len(cols) == 0:
        return y
    sub_cover = cover[:, cols]
    used = np.flatnonzero(np.diff(sub_cover.indptr) > 0)  # rows scanning none add nothing
    y[cols] = cover_lp_dual(sub_cover[used], time_limit_s=time_limit_s)
    return y


#: Slack subtracted from the right-hand side of (12), metres (rounding of float sums).
EXCESS_SLACK_M = 1e-6
#: Steps (binary searches) spent on the pieces every solution scans besides the targets,
#: rarest targets first; what is found by then is used (any subset keeps (12) valid).
EXCESS_MUST_WORK = 1e7
#: ``L'`` of (12) is checked on every edge when the merges cost at most this many steps ...
EXCESS_EDGE_WORK = 3e7
#: ... else on this many random edges.
EXCESS_SAMPLE = 5000


@numba.njit(cache=True)
def _row_length(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    length: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``Σ len`` over each CSR row's pieces: the length each candidate scans."""
    n = indptr.shape[0] - 1
    out = np.zeros(n)
    for i in range(n):
        for k in range(indptr[i], indptr[i + 1]):
            out[i] += length[indices[k]]
    return out


@numba.njit(cache=True)
def _always_scanned(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    t_ptr: NDArray[np.integer[Any]],
    t_who: NDArray[np.integer[Any]],
    known: NDArray[np.bool_],
    order: NDArray[np.int64],
    work: float,
) -> NDArray[np.bool_]:
    """Pieces in the scan of every scanner of some target (CSR scan rows and target scanners,
    both with sorted indices), other than ``known`` ones: the rarest row's pieces not known
    yet, filtered by binary search (pieces found are known for the later targets). Targets in
    ``order``; stops after about ``work`` steps (a subset of the answer: still valid)."""
    out = known.copy()
    steps = 0.0
    for t in order:
        if steps > work:
            break
        who = t_who[t_ptr[t] : t_ptr[t + 1]]
        if who.shape[0] == 0:
            continue
        first = who[0]
        for u in who:
            if indptr[u + 1] - indptr[u] < indptr[first + 1] - indptr[first]:
                first = u
        cand = indices[indptr[first] : indptr[first + 1]].copy()
        k = 0
        for c in range(cand.shape[0]):
            if not out[cand[c]]:
                cand[k] = cand[c]
                k += 1
        for u in who:
            if u == first or k == 0:
                continue
            row = indices[indptr[u] : indptr[u + 1]]
            steps += k
            kept = 0
            for c in range(k):
                j = np.searchsorted(row, cand[c])
                if j < row.shape[0] and row[j] == cand[c]:
                    cand[kept] = cand[c]
                    kept += 1
            k = kept
        for c in range(k):
            out[cand[c]] = True
    return out & ~known


@numba.njit(cache=True)
def _edge_shared(
    indptr: NDArray[np.integer[Any]],
    indices: NDArray[np.integer[Any]],
    length: NDArray[np.float64],
    eu: NDArray[np.int64],
    ev: NDArray[np.int64],
) -> float:
    """Smallest ``Σ len`` over the pieces both ends of an edge scan (sorted CSR rows)."""
    best = np.inf
    for e in range(eu.shape[0]):
        a, a_end = indptr[eu[e]], indptr[eu[e] + 1]
        b, b_end = indptr[ev[e]], indptr[ev[e] + 1]
        shared = 0.0
        while a < a_end and b < b_end:
            ia, ib = indices[a], indices[b]
            if ia == ib:
                shared += length[ia]
                a += 1
                b += 1
            elif ia < ib:
                a += 1
            else:
                b += 1
        best = min(best, shared)
    return best


def excess_row(problem: CoverProblem, pre: Presolved) -> ExcessRow:
    """The excess-length row (12) (module docstring) for the reduced problem ``pre``.

    Parameters
    ----------
    problem : CoverProblem
        The original problem ``pre`` was reduced from (its pieces give ``s_i`` and ``W``).
    pre : Presolved
        Presolved with connectivity (its overlap graph gives ``L'``).

    Returns
    -------
    ExcessRow
        Coefficients over ``pre``'s candidates and the right-hand side, metres.
    """
    scan = sp.csr_matrix(problem.scan[pre.rows], dtype=bool)
    scan.sort_indices()
    length = np.asarray(problem.piece_length_m, np.float64)
    # int64 row pointers (n + 1) but the column indices as int32 (no copy when they are: their
    # int64 copies took 134 MiB on Helsinki 300 m); fixed dtypes, one compiled signature.
    ptr, idx = scan.indptr.astype(np.int64), scan.indices.astype(np.int32, copy=False)
    s = _row_length(ptr, idx, length)
    w = float(length[problem.targets].sum())
    if pre.cover.shape[1]:  # pieces scanned by every scanner of some remaining target
        scanners = sp.csc_matrix(pre.cover)
        scanners.sort_indices()
        in_w = np.zeros(scan.shape[1], bool)
        in_w[problem.targets] = True  # already in W
        rare = np.argsort(np.diff(scanners.indptr), kind="stable").astype(np.int64)
        must = _always_scanned(
            ptr,
            idx,
            scanners.indptr.astype(np.int64),
            scanners.indices.astype(np.int64),
            in_w,
            rare,
            EXCESS_MUST_WORK,
        )
        w += float(length[must].sum())
    eu, ev = _checked_edges(pre, np.diff(scan.indptr))
    shared = _edge_shared(ptr, idx, length, eu, ev)
    lp = float(min(problem.min_overlap_m, shared))  # L' (inf without edges: k = 1 only)
    if not math.isfinite(lp):
        lp = 0.0  # no edge: only one-candidate solutions, s_i >= W
    # 1 um of slack on the right-hand side: s and W are sums of float lengths
    return ExcessRow(coef_m=s - lp, rhs_m=w - lp - EXCESS_SLACK_M, overlap_m=lp)


def _checked_edges(
    pre: Presolved, nnz: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Edges ``(u, v)`` (local indices) on which ``L'`` is measured (module docstring)."""
    edges = sp.triu(pre.graph(), k=1).tocoo()
    eu, ev = edges.row.astype(np.int64), edges.col.astype(np.int64)
    if float((nnz[eu] + nnz[ev]).sum()) <= EXCESS_EDGE_WORK:
        return eu, ev
    pick = np.sort(np.random.default_rng(0).choice(len(eu), EXCESS_SAMPLE, replace=False))
    return eu[pick], ev[pick]


def excess_bound(row: ExcessRow, forced: NDArray[np.bool_]) -> int:
    """Fewest candidates (the forced ones included) whose coefficients in (12) reach its side.

    The forced candidates count with their coefficients, then the largest others are added
    one by one: a relaxation of (12) alone, so a lower bound on every connected cover.

    Returns
    -------
    int
        The bound (the number of candidates when even all of them do not reach it: then no
        connected cover exists, and the caller's other checks say so).
    """
    forced = np.asarray(forced, bool)
    need = row.rhs_m - float(row.coef_m[forced].sum())
    count = int(forced.sum())
    if need <= 1e-9:
        return count
    rest = np.sort(row.coef_m[~forced])[::-1]
    reach = np.cumsum(rest)
    j = int(np.searchsorted(reach, need - 1e-9))  # first prefix with sum >= need
    return count + min(j + 1, len(rest))
