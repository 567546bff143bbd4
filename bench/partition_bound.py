"""Partition lower bound for connected covers (a decomposition bound, issue 10).

Measured and NOT adopted (README method note "Partition bound (measured, not adopted)"): on the
block and Helsinki it stays at or below the bound the 120/300 s stage already proves, so it lives
here for :mod:`bench_partition` and ``tests/test_network_partition.py``, not in ``planner/``.

Notation as in :mod:`planner.network.milp`, on the presolved problem ``pre`` (presolve is exact,
so its connected optimum ``OPT`` is the original one): candidates ``V``, target pieces ``R``,
``Scan(t)``, forced ``F``, overlap graph ``G = (V, E)``.

The bound
---------
Partition ``V`` into parts ``V_1 .. V_m`` (labels ``part[v]``). For part ``r`` let
``T_r = {t ∈ R : Scan(t) ⊆ V_r}`` (targets owned by the part; a target whose scanners lie in
several parts is dropped), ``F_r = F ∩ V_r`` and ``∂V_r`` the nodes of ``V_r`` with a
neighbour in ``G`` outside ``V_r``. A part is an *anchor* when ``T_r ≠ ∅`` or ``F_r ≠ ∅``.

``LB_r`` := min ``|Y|`` over ``Y ⊆ V_r`` with (a) ``Y`` covers ``T_r``, (b) ``F_r ⊆ Y``,
(c) every connected component of ``G[Y]`` contains a node of ``∂V_r``.

Claim: if at least two parts are anchors, ``Σ_r LB_r <= OPT``, and any lower bound ``β_r`` of
each ``LB_r`` may replace it.

Proof.

1. Let ``X`` be an optimal connected cover and ``X_r = X ∩ V_r``; the ``X_r`` are disjoint
   with union ``X``, so ``Σ_r |X_r| = |X| = OPT``.
2. Every anchor part meets ``X``: a target of ``T_r`` is covered by a node of ``Scan(t) ⊆ V_r``,
   a forced node of ``F_r`` lies in ``X``. With two anchor parts, ``X`` meets two parts, so for
   every ``r``, ``X ⊄ V_r``.
3. ``X_r`` satisfies (a) (``X`` covers ``t ∈ T_r`` and only nodes of ``V_r`` scan it) and (b).
4. ``X_r`` satisfies (c): let ``C`` be a component of ``G[X_r]``. By 2 there is a node
   ``w ∈ X ∖ V_r``; ``G[X]`` is connected, so a path in ``G[X]`` runs from ``C`` to ``w``. Its
   first node outside ``V_r`` has a predecessor ``u ∈ X_r`` adjacent to it, so ``u ∈ ∂V_r``,
   and the path's part before ``u`` stays in ``X_r``, so ``u ∈ C`` (``C`` is a component).
5. By 3-4 ``X_r`` is feasible for ``LB_r``: ``LB_r <= |X_r|``; summing with 1,
   ``Σ_r β_r <= Σ_r LB_r <= OPT``. ∎

If fewer than two parts are anchors, step 2 fails (``X`` may lie inside one part) and no bound
is claimed (:func:`partition_bound` returns ``None`` for the partition).

The sub-problem of a part
-------------------------
6. ``LB_r`` is a connected cover problem: add a virtual node ``ρ`` to ``G[V_r]``, adjacent to
   every node of ``∂V_r``, forced, scanning nothing; targets ``T_r``, forced ``F_r ∪ {ρ}``. A
   ``Y`` feasible for (a)-(c) gives the connected cover ``Y ∪ {ρ}`` (each component of ``G[Y]``
   touches ``ρ``'s neighbourhood), and a connected cover ``Z ∋ ρ`` gives ``Y = Z ∖ {ρ}`` whose
   components each hold a neighbour of ``ρ``, i.e. a node of ``∂V_r``. So
   ``LB_r = OPT(sub_r) − 1``, and ``⌈dual bound⌉ − 1`` of any valid model of ``sub_r`` is a
   valid ``β_r`` (a part cut short by its time limit still contributes it).
7. ``sub_r`` is solved with the cut model of :mod:`planner.network.milp` (rows (1)-(5), (9)-(11)):
   rows (2)-(4) are a plain cover with ``UB``; (4) uses ``UB_r = |X* ∩ V_r| + 1`` for the
   incumbent ``X*`` (step 3-4 for ``X*``: it is feasible, so the model is never empty, and it
   is the hint) and is valid as any upper bound of the optimum; (5) needs no one-node
   solution: with ``T_r ≠ ∅`` a solution holds ``ρ`` and a scanner, two nodes; (9)-(11) are
   exact connectivity of the chosen set in the sub-problem's graph, whatever its nodes are. The
   packing and plain-cover bounds of :mod:`planner.network.bounds` are bounds of any cover
   problem, ``ρ`` included (it is forced and counted once). SCIP's dual bound is a bound of the
   model solved. All hold with ``ρ``.
8. NOT valid on ``sub_r``: the excess-length row (12) and anything else reading an edge's
   overlap as shared wall. ``ρ`` scans no wall, yet its edges count as edges of ``G``; a spanning
   tree through ``ρ`` shares no length on them, so (12)'s ``(k − 1) L'`` is not available.
   ``sub_r`` is therefore built with ``excess=None`` and must never be given one. The tests
   check that copying the reduced problem's row onto the parts (as :mod:`planner.network.lns`
   rightly does for its sub-problems, whose solutions solve the whole problem) breaks the
   bound. A part-local row (``W_r`` = length of ``T_r``, ``s_ρ = 0``, ``L' = min_overlap_m``)
   did not push the bound above the exhaustive optimum on the up to 1200 instance/partition
   pairs tried (seeds 0-299 of the tests' two generators, 2 and 3 parts: each boundary node's
   outside edge shares ``L'`` of wall outside ``T_r``), but it is not proven and not used.
9. A part that is not an anchor has ``LB_r = 0`` (``Y = ∅``); it is not solved.

The coupled variant
-------------------
10. Targets straddling parts are lost to ``Σ_r LB_r``. Keeping them: let ``G'`` be ``G``
    without the edges between parts, plus one forced node ``ρ`` adjacent to every node of
    ``∪_r ∂V_r``, scanning nothing; targets ``R`` and forced ``F`` unchanged. For ``X`` as in 1,
    ``X ∪ {ρ}`` is a connected cover of ``G'``: it covers ``R`` and holds ``F``; each component of
    ``G'[X]`` lies in one part (no edges between parts), is a component of ``G[X_r]``, and holds
    a node of ``∂V_r`` (step 4), a neighbour of ``ρ``. So ``OPT(G') − 1 <= OPT``, and
    ``⌈dual⌉ − 1`` of a model of it is a bound (same models and caveats as steps 7-8).
11. It is at least ``Σ_r LB_r`` (a solution of ``G'`` restricted to part ``r``, ``ρ`` removed,
    satisfies (a)-(c)), but it is one problem as large as ``pre``, not ``m`` small ones.

Partitions
----------
:func:`kmeans_parts` (k-means on the candidates' ``xy``), :func:`bisection_parts` (recursive
median bisection of ``xy`` along the longer side) and :func:`spectral_parts` (recursive
bisection of ``G`` at the median of the Fiedler vector of its normalised Laplacian, which cuts
few edges, so ``∂V_r`` is small). Every partition gives a valid bound (step 5); they differ in
strength: measured in the README's method note "Partition bound".
:func:`coscan_parts` bisects the co-scan graph instead, so that few targets straddle parts.

:func:`check_partition` re-checks a part's sub-problem from ``pre`` alone (preconditions of
steps 2 and 6), and :func:`restriction_ok` checks steps 3-4 on a known connected cover.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.cluster.vq import kmeans2
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh

from planner.errors import ParameterError
from planner.network.lp import build_cuts_model
from planner.network.presolve import Presolved
from planner.network.scip import MilpSettings, deadline_left, solve_milp

#: Below this many seconds left, a part is not started (it contributes 0, which is valid).
MIN_PART_S = 0.05
#: Spectral bisection with a dense eigensolver up to this many nodes (sparse ``eigsh`` above).
FIEDLER_DENSE = 1500


# --------------------------------------------------------------------------------------------
# Partitions
# --------------------------------------------------------------------------------------------


def kmeans_parts(xy: NDArray[np.float64], m: int, *, seed: int = 0) -> NDArray[np.int64]:
    """Labels ``0 .. m-1`` of a k-means clustering of the points ``xy`` (metres)."""
    if m < 1:
        raise ParameterError(f"the number of parts must be >= 1, got {m}.")
    if m == 1 or len(xy) <= m:
        return (
            np.minimum(np.arange(len(xy)), m - 1).astype(np.int64)
            if m > 1
            else np.zeros(len(xy), np.int64)
        )
    _, labels = kmeans2(np.asarray(xy, float), m, minit="++", seed=seed)
    return _compact(labels)


def _split_largest(
    n: int, m: int, split: Callable[[NDArray[np.int64]], NDArray[np.bool_]]
) -> NDArray[np.int64]:
    """Labels of ``n`` nodes after splitting the largest part in two until there are ``m``
    parts; ``split(idx)`` says which of the part's nodes ``idx`` form the new part."""
    if m < 1:
        raise ParameterError(f"the number of parts must be >= 1, got {m}.")
    labels = np.zeros(n, np.int64)
    for new in range(1, m):
        big = int(np.argmax(np.bincount(labels, minlength=new)))
        idx = np.flatnonzero(labels == big)
        if len(idx) < 2:
            break
        labels[idx[split(idx)]] = new
    return _compact(labels)


def bisection_parts(xy: NDArray[np.float64], m: int) -> NDArray[np.int64]:
    """Labels of a recursive median bisection of ``xy`` (the largest part is split, across its
    longer side, until there are ``m`` parts)."""
    xy = np.asarray(xy, float)

    def halve(idx: NDArray[np.int64]) -> NDArray[np.bool_]:
        axis = int(np.argmax(xy[idx].max(axis=0) - xy[idx].min(axis=0)))
        upper = np.zeros(len(idx), bool)
        upper[np.argsort(xy[idx, axis], kind="stable")[len(idx) // 2 :]] = True
        return upper

    return _split_largest(len(xy), m, halve)


def spectral_parts(adjacency: sp.csr_matrix, m: int) -> NDArray[np.int64]:
    """Labels of a recursive spectral bisection of the graph ``adjacency`` (largest part split
    by the sign of the Fiedler vector of its normalised Laplacian, median threshold)."""

    def fiedler(idx: NDArray[np.int64]) -> NDArray[np.bool_]:
        side = _fiedler_side(sp.csr_matrix(adjacency[idx][:, idx], dtype=float))
        if side.all() or not side.any():  # a degenerate split: halve by index instead
            side = np.arange(len(idx)) >= len(idx) // 2
        return side

    return _split_largest(adjacency.shape[0], m, fiedler)


def coscan_parts(cover: sp.csr_matrix, m: int) -> NDArray[np.int64]:
    """Labels of a recursive spectral bisection of the *co-scan* graph (weight of ``{u, v}``:
    ``Σ 1/|Scan(t)|`` over the targets both scan), which cuts few targets' scanner sets, so
    few targets straddle parts (a straddling target is lost to the bound)."""
    c = sp.csr_matrix(cover, dtype=float)
    size = np.asarray(c.sum(axis=0)).ravel()
    w = (c @ sp.diags(1.0 / np.maximum(size, 1.0)) @ c.T).tocsr()
    w.setdiag(0.0)
    w.eliminate_zeros()
    return spectral_parts(w, m)


def _fiedler_side(a: sp.csr_matrix) -> NDArray[np.bool_]:
    """One half of a bisection of the graph ``a`` (a component split off if disconnected)."""
    n = a.shape[0]
    k, comp = connected_components(a, directed=False)
    if k > 1:  # a whole component (the smaller ones first until about half)
        sizes = np.bincount(comp)
        take = np.zeros(k, bool)
        total = 0
        for c in np.argsort(sizes):
            if total + sizes[c] > n // 2 and total:
                break
            take[c] = True
            total += sizes[c]
        return take[comp]
    deg = np.asarray(a.sum(axis=1)).ravel()
    d = 1.0 / np.sqrt(np.maximum(deg, 1e-12))
    norm = sp.csr_matrix(sp.diags(d) @ a @ sp.diags(d))
    if n <= FIEDLER_DENSE:
        _, vec = np.linalg.eigh(norm.toarray())
        f = vec[:, -2] * d  # second largest of D^-1/2 A D^-1/2: the Fiedler vector
    else:
        v0 = np.random.default_rng(0).random(n)
        _, vec = eigsh(norm, k=2, which="LA", v0=v0, tol=1e-6)
        f = vec[:, 0] * d  # eigsh sorts ascending: column 0 is the second largest
    return f > np.median(f)


def _compact(labels: NDArray[np.integer]) -> NDArray[np.int64]:
    _, out = np.unique(np.asarray(labels), return_inverse=True)
    return out.astype(np.int64)


# --------------------------------------------------------------------------------------------
# Sub-problems
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class PartProblem:
    """The sub-problem ``sub_r`` of one part (module docstring, step 6).

    Attributes
    ----------
    nodes : ndarray, shape (k,), int64
        The part's candidates (local indices of ``pre``), ascending; ``sub`` has these as its
        first ``k`` candidates and ``ρ`` as candidate ``k``.
    targets : ndarray, shape (q,), int64
        ``T_r``: columns of ``pre.cover`` owned by the part.
    boundary : ndarray, int64
        ``∂V_r`` (local indices of ``pre``).
    sub : Presolved
        The connected cover problem with ``ρ`` (``excess=None``: step 8).
    """

    nodes: NDArray[np.int64]
    targets: NDArray[np.int64]
    boundary: NDArray[np.int64]
    sub: Presolved

    @property
    def anchor(self) -> bool:
        return bool(len(self.targets) or self.sub.forced[:-1].any())


def owned_targets(pre: Presolved, part: NDArray[np.int64]) -> NDArray[np.int64]:
    """Owning part of every target of ``pre`` (``-1``: its scanners lie in several parts)."""
    csc = sp.csc_matrix(pre.cover)
    lab = part[csc.indices]
    col = np.repeat(np.arange(csc.shape[1]), np.diff(csc.indptr))
    lo = np.full(csc.shape[1], np.iinfo(np.int64).max)
    hi = np.full(csc.shape[1], -1)
    np.minimum.at(lo, col, lab)
    np.maximum.at(hi, col, lab)
    return np.where(lo == hi, hi, -1).astype(np.int64)


def part_problem(
    pre: Presolved, part: NDArray[np.int64], r: int, owner: NDArray[np.int64] | None = None
) -> PartProblem:
    """Build ``sub_r`` for part ``r`` of the labels ``part`` (module docstring, step 6)."""
    g = pre.graph()
    owner = owned_targets(pre, part) if owner is None else owner
    nodes = np.flatnonzero(part == r).astype(np.int64)
    coo = g[nodes].tocoo()
    boundary_local = np.unique(coo.row[part[coo.col] != r]).astype(np.int64)
    targets = np.flatnonzero(owner == r).astype(np.int64)
    cover = pre.cover[nodes][:, targets]
    forced = np.append(pre.forced[nodes], True)  # (b) and ρ
    covered = np.zeros(len(targets), bool)  # P1: targets scanned by a forced node
    covered[sp.csr_matrix(cover[np.flatnonzero(forced[:-1])]).indices] = True
    keep = np.flatnonzero(~covered)
    cover = _with_empty_row(cover[:, keep])
    adj = _with_rho(sp.csr_matrix(g[nodes][:, nodes], dtype=bool), boundary_local)
    sub = Presolved(
        rows=np.append(nodes, pre.n_candidates),  # ρ gets the index after pre's candidates
        forced=forced,
        targets=pre.targets[targets[keep]],
        cover=sp.csr_matrix(cover, dtype=bool),
        weight_m=pre.weight_m[targets[keep]],
        adjacency=adj,
        connectivity=True,
        stats={},
        excess=None,  # step 8: (12) is NOT valid with ρ
    )
    return PartProblem(nodes=nodes, targets=targets, boundary=nodes[boundary_local], sub=sub)


def _with_rho(inner: sp.csr_matrix, neighbours: NDArray[np.int64]) -> sp.csr_matrix:
    """The graph ``inner`` (k nodes) plus node ``k`` (ρ) adjacent to ``neighbours``."""
    k = inner.shape[0]
    rho = sp.coo_matrix(
        (np.ones(len(neighbours)), (np.zeros(len(neighbours), np.int64), neighbours)),
        shape=(1, k),
    )
    blocks: Any = [[inner, rho.T], [rho, None]]
    adj = sp.csr_matrix(cast(Any, sp.bmat(blocks)), dtype=bool)
    adj.sort_indices()
    return adj


def _with_empty_row(cover: sp.spmatrix) -> sp.csr_matrix:
    """``cover`` with one more row (ρ) that scans nothing, boolean CSR."""
    c = sp.coo_matrix(cast(Any, cover))
    return sp.csr_matrix(
        cast(Any, sp.coo_matrix((c.data, (c.row, c.col)), shape=(c.shape[0] + 1, c.shape[1]))),
        dtype=bool,
    )


def check_partition(pre: Presolved, part: NDArray[np.int64], pp: PartProblem, r: int) -> list[str]:
    """Independent re-check of ``pp`` (part ``r`` of ``part``) from ``pre``: the preconditions
    of steps 2 and 6. Returns the problems found (empty: all hold)."""
    errs: list[str] = []
    g = sp.csr_matrix(pre.graph(), dtype=bool)
    nodes = np.flatnonzero(part == r)
    if not np.array_equal(nodes, pp.nodes):
        errs.append("the part's nodes are not those labelled r")
    dense = pre.cover.toarray()
    owned = [t for t in range(dense.shape[1]) if np.all(part[np.flatnonzero(dense[:, t])] == r)]
    if not set(pp.targets.tolist()) <= set(owned):
        errs.append("a target of the part has a scanner outside it")
    sub = pp.sub
    k = len(nodes)
    if sub.n_candidates != k + 1 or not sub.forced[k]:
        errs.append("the virtual node ρ is missing or not forced")
    if sub.cover.shape[0] == k + 1 and sub.cover[k].nnz:
        errs.append("ρ scans a target")
    if sub.excess is not None:
        errs.append("the sub-problem carries the excess row (12), invalid with ρ")
    sa = sp.csr_matrix(sub.graph(), dtype=bool).toarray()
    if not np.array_equal(sa[:k, :k], g[nodes][:, nodes].toarray()):
        errs.append("the sub-problem's graph is not G[V_r]")
    outside = np.asarray(g[nodes][:, part != r].sum(axis=1)).ravel() > 0
    if not np.array_equal(sa[k, :k], outside):
        errs.append("ρ's neighbours are not ∂V_r")
    if not np.array_equal(sub.forced[:k], pre.forced[nodes]):
        errs.append("the sub-problem's forced nodes are not F ∩ V_r")
    full = dense[nodes][:, pp.targets]
    sub_t = {int(t) for t in sub.targets}
    for j, t in enumerate(pp.targets):  # dropped targets must be covered by a forced node
        if int(pre.targets[t]) not in sub_t and not full[pre.forced[nodes], j].any():
            errs.append("a target of the part was dropped without a forced scanner")
            break
    return errs


def restriction_ok(pre: Presolved, part: NDArray[np.int64], chosen: NDArray[np.int64]) -> bool:
    """Steps 3-4 on a known connected cover ``chosen`` (local indices of ``pre``): each
    ``X_r`` covers ``T_r``, holds ``F_r`` and every component of ``G[X_r]`` meets ``∂V_r``."""
    g = sp.csr_matrix(pre.graph(), dtype=bool)
    owner = owned_targets(pre, part)
    x = np.zeros(pre.n_candidates, bool)
    x[chosen] = True
    for r in np.unique(part):
        xr = np.flatnonzero(x & (part == r))
        t = np.flatnonzero(owner == r)
        if len(t) and not np.all(np.asarray(pre.cover[xr][:, t].sum(axis=0)).ravel() > 0):
            return False
        if np.any(pre.forced & (part == r) & ~x):
            return False
        if not len(xr):
            continue
        bnd = np.asarray(g[xr][:, part != r].sum(axis=1)).ravel() > 0
        _, comp = connected_components(g[xr][:, xr], directed=False)
        if not np.all(np.isin(np.unique(comp), comp[bnd])):
            return False
    return True


# --------------------------------------------------------------------------------------------
# The bound
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class PartitionBound:
    """Result of :func:`partition_bound`.

    Attributes
    ----------
    bound : int
        ``Σ_r β_r`` (module docstring, step 5).
    parts : list of dict
        Per part: ``candidates``, ``targets``, ``boundary``, ``bound`` (``β_r``), ``upper``
        (``|X* ∩ V_r|`` or ``None``), ``optimal``, ``seconds``.
    complete : bool
        Every anchor part was solved to optimality.
    """

    bound: int
    parts: list[dict] = field(default_factory=list)
    complete: bool = False


def partition_bound(
    pre: Presolved,
    part: NDArray[np.int64],
    *,
    incumbent: NDArray[np.int64] | None = None,
    deadline: float,
    part_time_s: float = math.inf,
    seed: int = 0,
    should_stop: Callable[[], bool] | None = None,
) -> PartitionBound | None:
    """Partition lower bound of the connected problem ``pre`` (module docstring).

    Parameters
    ----------
    pre : Presolved
        Presolved with connectivity (``adjacency`` set).
    part : ndarray, shape (m,), int64
        Part label of each candidate of ``pre``.
    incumbent : ndarray (int64), optional
        A connected cover (local indices): its restrictions are the parts' hints and ``UB_r``.
    deadline : float
        :func:`time.perf_counter` value; parts not started by then contribute 0 (valid).
    part_time_s : float
        Time limit of one part, seconds.
    seed : int
        SCIP's seed.
    should_stop : callable, optional
        Polled between parts and inside SCIP.

    Returns
    -------
    PartitionBound or None
        ``None`` when fewer than two parts are anchors (no bound claimed: step 2).
    """
    part = np.asarray(part, np.int64)
    if part.shape != (pre.n_candidates,):
        raise ParameterError(
            f"part must give one label per candidate ({pre.n_candidates}), got {part.shape}."
        )
    owner = owned_targets(pre, part)
    labels = np.unique(part)
    problems = [part_problem(pre, part, int(r), owner) for r in labels]
    if sum(p.anchor for p in problems) < 2:
        return None
    x = np.zeros(pre.n_candidates, bool)
    if incumbent is not None:
        x[np.asarray(incumbent, np.int64)] = True
    total, rows, complete = 0, [], True
    for pp in problems:
        info: dict[str, Any] = {
            "candidates": len(pp.nodes),
            "targets": len(pp.targets),
            "boundary": len(pp.boundary),
            "upper": int(x[pp.nodes].sum()) if incumbent is not None else None,
        }
        beta, optimal, t = _part_bound(
            pp, x, incumbent is not None, deadline, part_time_s, seed, should_stop
        )
        info.update(bound=beta, optimal=optimal, seconds=round(t, 2))
        complete &= optimal or not pp.anchor
        total += beta
        rows.append(info)
    return PartitionBound(bound=total, parts=rows, complete=complete)


def _part_bound(
    pp: PartProblem,
    x: NDArray[np.bool_],
    have_incumbent: bool,
    deadline: float,
    part_time_s: float,
    seed: int,
    should_stop: Callable[[], bool] | None,
) -> tuple[int, bool, float]:
    """``β_r`` of one part (step 6), whether it is ``LB_r`` exactly, seconds."""
    t0 = time.perf_counter()
    sub = pp.sub
    k = len(pp.nodes)
    if not pp.anchor:
        return 0, True, 0.0  # step 9
    n_forced = int(sub.forced[:k].sum())
    if len(pp.boundary) == 0:  # cut off from the rest: only (b) is claimed (weaker, valid)
        return n_forced, False, 0.0
    limit = min(part_time_s, deadline_left(deadline))
    if limit <= MIN_PART_S or (should_stop is not None and should_stop()):
        return n_forced, False, 0.0  # (b) alone
    if have_incumbent:
        hint = np.append(np.flatnonzero(x[pp.nodes]), k)
        ub = len(hint)
    else:
        hint = np.array([k], np.int64)
        ub = k + 1
    built = build_cuts_model(sub, ub, hint if have_incumbent else np.zeros(0, np.int64))
    out = solve_milp(
        sub,
        built,
        MilpSettings(
            time_limit_s=limit,
            seed=seed,
            separator_cuts=True,
            neighbour_rows=sub.cover.shape[1] > 0,  # step 7: two nodes at least
            fractional_cuts="groups",
            should_stop=should_stop,
        ),
    )
    if out.optimal and out.chosen is not None:
        return len(out.chosen) - 1, True, time.perf_counter() - t0
    beta = n_forced
    if math.isfinite(out.dual_bound):
        beta = max(beta, math.ceil(out.dual_bound - 1e-6) - 1)
    return beta, False, time.perf_counter() - t0


# --------------------------------------------------------------------------------------------
# The coupled variant: one sub-problem, every target kept
# --------------------------------------------------------------------------------------------


def coupled_problem(pre: Presolved, part: NDArray[np.int64]) -> Presolved:
    """The coupled relaxation (module docstring, steps 10-11): ``G`` without the edges between
    parts, plus one forced ``ρ`` (candidate ``m``, scanning nothing) adjacent to ``∪_r ∂V_r``;
    every target and forced node of ``pre`` kept; ``excess=None`` (step 8)."""
    g = sp.csr_matrix(pre.graph(), dtype=bool).tocoo()
    same = part[g.row] == part[g.col]
    n = pre.n_candidates
    boundary = np.unique(g.row[~same])
    inner = sp.coo_matrix((np.ones(int(same.sum())), (g.row[same], g.col[same])), shape=(n, n))
    adj = _with_rho(sp.csr_matrix(inner, dtype=bool), boundary)
    cover = _with_empty_row(pre.cover)
    return Presolved(
        rows=np.append(np.arange(n), n).astype(np.int64),
        forced=np.append(pre.forced, True),
        targets=pre.targets,
        cover=sp.csr_matrix(cover, dtype=bool),
        weight_m=pre.weight_m,
        adjacency=adj,
        connectivity=True,
        stats={},
        excess=None,
    )


def coupled_bound(
    pre: Presolved,
    part: NDArray[np.int64],
    *,
    incumbent: NDArray[np.int64] | None = None,
    time_limit_s: float,
    seed: int = 0,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[int, bool] | None:
    """Lower bound ``⌈dual⌉ − 1`` of :func:`coupled_problem` (steps 10-11) and whether it is
    that problem's proven optimum minus 1; ``None`` with fewer than two anchor parts."""
    part = np.asarray(part, np.int64)
    if part.shape != (pre.n_candidates,):
        raise ParameterError(
            f"part must give one label per candidate ({pre.n_candidates}), got {part.shape}."
        )
    owner = owned_targets(pre, part)
    anchors = set(owner[owner >= 0].tolist()) | set(part[pre.forced].tolist())
    if len(anchors) < 2 or not pre.cover.shape[1]:
        return None
    sub = coupled_problem(pre, part)
    n = pre.n_candidates
    if incumbent is not None:
        hint = np.append(np.sort(np.asarray(incumbent, np.int64)), n)
        ub = len(hint)
    else:
        hint, ub = np.zeros(0, np.int64), n + 1
    built = build_cuts_model(sub, ub, hint)
    out = solve_milp(
        sub,
        built,
        MilpSettings(
            time_limit_s=time_limit_s,
            seed=seed,
            separator_cuts=True,
            neighbour_rows=True,  # step 7: targets exist, so two nodes at least
            fractional_cuts="groups",
            should_stop=should_stop,
        ),
    )
    if out.optimal and out.chosen is not None:
        return len(out.chosen) - 1, True
    beta = int(pre.forced.sum())
    if math.isfinite(out.dual_bound):
        beta = max(beta, math.ceil(out.dual_bound - 1e-6) - 1)
    return beta, False
