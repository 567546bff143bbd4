"""Root LP of the Steiner-arborescence (directed-cut) formulation of the connected cover.

An experiment for issue 10 (is this relaxation stronger than the cover LP with the
excess-length row (12)?); it is not used by :func:`planner.network.milp.solve_network`
(README, "Connected networks at scale", method notes, for the measured values).

Formulation (on a :class:`~planner.network.presolve.Presolved` problem with its overlap graph
``G = (V, E)``; ``x_i`` chooses candidate ``i``; a dummy root ``r`` with arcs ``r -> i`` (``z_i``)
for ``i`` in a *root set* ``R``; both arcs ``(i, j)``, ``(j, i)`` of every edge of ``G``
(``y_ij``)), minimise ``Σ_i x_i`` subject to:

* (A1) ``Σ_{i∈R} z_i = 1`` (one root). ``R`` is the first forced candidate when there is one,
  else the scanners of the target piece with the fewest scanners: every connected cover holds a
  node of ``R``, so it can be rooted there.
* (A2) ``z_j + Σ_{(i,j)} y_ij = x_j`` for every ``j`` (``z_j = 0`` for ``j ∉ R``): in-degree
  equals selection. With ``y, z >= 0`` this implies ``y_ij <= x_j`` and ``z_j <= x_j``.
* (A3) ``y_ij + y_ji <= x_i`` and ``<= x_j`` for every edge (the tail bound ``y_ij <= x_i`` plus
  the 2-cycle strengthening), added lazily when violated.
* (A4) directed node cuts ``z(R ∩ S) + y(δ⁻(S)) >= x_k`` for ``S ⊆ V``, ``k ∈ S``.
* (A5) directed group cuts ``z(R ∩ S) + y(δ⁻(S)) >= 1`` for ``S ⊇ T_p``, the scanners of a target
  piece ``p`` (some scanner of ``p`` is chosen and must be reached from the root).
* (2) cover rows ``Σ_{i∈T_p} x_i >= 1`` for every remaining target piece, the forced bounds
  ``x_i = 1``, and optionally (12) ``Σ (s_i − L') x_i >= W − L'``.

Validity: a connected cover ``C`` has a spanning tree of ``G[C]``; root it at a node of
``C ∩ R``, set ``z = 1`` there and ``y = 1`` on the tree arcs directed away from the root. Every
node of ``C`` but the root has one in-arc (A2); only one direction of an edge is used and only
between chosen nodes (A3); the tree path from the root to a chosen node of ``S`` enters ``S``
through an arc of ``δ⁻(S)`` or starts in ``S`` (A4, A5). So every LP value (after any round of
cuts) is a lower bound on the connected optimum.

Separation (exact on the LP point, by maximum flow on the support graph: arcs with
``y* > 0`` and root arcs with ``z* > 0``, integer capacities ``floor(value · FLOW_SCALE)``):
(A4) from ``r`` to every node ``k`` with ``x*_k > margin``; (A5) from ``r`` to a super-sink fed by
every node of ``T_p``. A violated cut gives two sets: the sink side farthest from the root (all
nodes not reachable from ``r`` in the residual graph) and the *back cut* (the nodes that reach
the sink in the residual graph, plus ``T_p``); both are added when violated by more than
``margin`` after re-evaluation with the exact LP values. Rounds stop when no cut is violated
(the LP optimum over every (A3)–(A5) up to ``margin``) or at the round/time limit.

The LP is solved by GLOP through MathOpt's incremental solver (dual simplex, warm start after
each round of added rows).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from ortools.math_opt.python import mathopt
from scipy.sparse.csgraph import maximum_flow

from planner.errors import ParameterError, SolverError
from planner.network.lp import LpBuilder
from planner.network.presolve import ExcessRow, Presolved
from planner.network.separation import reachable

#: Max-flow capacities are ``floor(value · FLOW_SCALE)`` (scipy's max-flow takes integers).
FLOW_SCALE = 1_000_000
#: LP values below this count as zero (not in the support graph).
SUPPORT_EPS = 1e-7


@dataclass(frozen=True, slots=True, eq=False)
class ArborescenceLP:
    """The directed-cut root LP after its rounds of cuts.

    Attributes
    ----------
    value : float
        LP optimum of the last round (a lower bound on the connected optimum), standpoints.
    history : ndarray, shape (rounds + 1,)
        LP optimum after each round (index 0: before any cut).
    x : ndarray, shape (m,)
        ``x*`` of the last round (reduced candidates).
    n_arcs : int
        Arc variables ``y`` (twice the overlap-graph edges) plus root arcs.
    node_cuts, group_cuts, pair_rows : int
        Rows (A4), (A5) and (A3) added.
    complete : bool
        ``True``: the last LP point violates no (A3)–(A5) by more than ``margin``.
    seconds : float
        Wall-clock time, build and rounds.
    lp_seconds : float
        Of which in the LP solver.
    """

    value: float
    history: NDArray[np.float64]
    x: NDArray[np.float64]
    n_arcs: int
    node_cuts: int
    group_cuts: int
    pair_rows: int
    complete: bool
    seconds: float
    lp_seconds: float


@dataclass(frozen=True, slots=True, eq=False)
class _Arcs:
    """Arc variables: ``tail[a] -> head[a]``; root arcs ``r -> root[k]``."""

    tail: NDArray[np.int64]
    head: NDArray[np.int64]
    root: NDArray[np.int64]
    partner: NDArray[np.int64]  # index of the reverse arc


def root_set(pre: Presolved) -> NDArray[np.int64]:
    """``R`` of (A1): the first forced candidate, else the scanners of the rarest target."""
    if pre.forced.any():
        return np.flatnonzero(pre.forced)[:1].astype(np.int64)
    scanners = sp.csc_matrix(pre.cover)
    counts = np.diff(scanners.indptr)
    if len(counts) == 0:
        return np.arange(pre.n_candidates, dtype=np.int64)
    p = int(np.argmin(counts))
    return np.sort(scanners.indices[scanners.indptr[p] : scanners.indptr[p + 1]]).astype(np.int64)


def _arcs(pre: Presolved) -> _Arcs:
    g = sp.triu(pre.graph(), k=1).tocoo()
    u, v = g.row.astype(np.int64), g.col.astype(np.int64)
    e = len(u)
    partner = np.r_[np.arange(e, 2 * e), np.arange(e)].astype(np.int64)
    return _Arcs(tail=np.r_[u, v], head=np.r_[v, u], root=root_set(pre), partner=partner)


def _build(pre: Presolved, arcs: _Arcs, excess: ExcessRow | None) -> mathopt.Model:
    """Variables ``x`` (0..m-1), ``z`` (m..m+|R|-1), ``y``; rows (A1), (A2), (2), (12)."""
    m, q = pre.cover.shape
    lp = LpBuilder()
    x = lp.add_vars(m, lb=pre.forced.astype(float), ub=1.0, integer=False, obj=1.0)
    z = lp.add_vars(len(arcs.root), lb=0.0, ub=1.0, integer=False)
    y = lp.add_vars(len(arcs.tail), lb=0.0, ub=1.0, integer=False)
    lp.add_rows(np.zeros(len(z)), z, 1.0, n_rows=1, lb=1.0, ub=1.0)  # (A1)
    # (A2): in-arcs of j (and z_j) minus x_j = 0
    rows = np.r_[arcs.head, arcs.root, np.arange(m)]
    cols = np.r_[y, z, x]
    coef = np.r_[np.ones(len(y) + len(z)), -np.ones(m)]
    lp.add_rows(rows, cols, coef, n_rows=m, lb=0.0, ub=0.0)
    cov = sp.csc_matrix(pre.cover).tocoo()  # (2): piece j is a row
    lp.add_rows(cov.col, x[cov.row], 1.0, n_rows=q, lb=1.0, ub=np.inf)
    if excess is not None:  # (12)
        lp.add_rows(np.zeros(m), x, excess.coef_m, n_rows=1, lb=excess.rhs_m, ub=np.inf)
    return lp.build()


class _Lp:
    """The MathOpt model, its variables by index and the incremental solver."""

    def __init__(self, model: mathopt.Model, m: int, n_root: int, n_arcs: int) -> None:
        self.model = model
        var = list(model.variables())
        self.x = var[:m]
        self.z = var[m : m + n_root]
        self.y = var[m + n_root : m + n_root + n_arcs]
        self.solver = mathopt.IncrementalSolver(model, mathopt.SolverType.GLOP)
        self.seconds = 0.0

    def solve(self) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        t = time.perf_counter()
        res = self.solver.solve()
        self.seconds += time.perf_counter() - t
        if res.termination.reason != mathopt.TerminationReason.OPTIMAL:
            raise SolverError(
                f"Arborescence LP: GLOP ended with {res.termination.reason.name} "
                f"({res.termination.detail}); the relaxation should always be feasible."
            )
        vals = res.variable_values()
        get = lambda vs: np.array([vals[v] for v in vs], np.float64)  # noqa: E731
        return float(res.objective_value()), get(self.x), get(self.z), get(self.y)

    def add_cut(
        self, root_pos: NDArray[np.int64], arc_idx: NDArray[np.int64], k: int | None
    ) -> None:
        """``Σ z[root_pos] + Σ y[arc_idx] − x_k >= 0`` (``k is None``: ``>= 1``)."""
        row = self.model.add_linear_constraint(lb=0.0 if k is not None else 1.0)
        for i in root_pos:
            row.set_coefficient(self.z[int(i)], 1.0)
        for a in arc_idx:
            row.set_coefficient(self.y[int(a)], 1.0)
        if k is not None:
            row.set_coefficient(self.x[k], -1.0)

    def add_pair(self, a: int, b: int, node: int) -> None:
        """``y_a + y_b − x_node <= 0`` (A3)."""
        row = self.model.add_linear_constraint(ub=0.0)
        row.set_coefficient(self.y[a], 1.0)
        row.set_coefficient(self.y[b], 1.0)
        row.set_coefficient(self.x[node], -1.0)


@dataclass(slots=True)
class _Support:
    """Flow network on the support: node ``i`` of ``V`` is ``i``; root ``m``; sink ``m + 1``."""

    graph: sp.csr_matrix  # int32 capacities, without the sink arcs
    m: int


def _support(m: int, arcs: _Arcs, zv: NDArray[np.float64], yv: NDArray[np.float64]) -> _Support:
    on = yv > SUPPORT_EPS
    zon = zv > SUPPORT_EPS
    rows = np.r_[arcs.tail[on], np.full(int(zon.sum()), m)]
    cols = np.r_[arcs.head[on], arcs.root[zon]]
    cap = np.floor(np.r_[yv[on], zv[zon]] * FLOW_SCALE).astype(np.int32)
    g = sp.csr_matrix((cap, (rows, cols)), shape=(m + 2, m + 2), dtype=np.int32)
    return _Support(graph=g, m=m)


def _with_sink(sup: _Support, sinks: NDArray[np.int64]) -> sp.csr_matrix:
    big = np.full(len(sinks), 2 * FLOW_SCALE, np.int32)
    extra = sp.csr_matrix(
        (big, (sinks, np.full(len(sinks), sup.m + 1))), shape=sup.graph.shape, dtype=np.int32
    )
    return (sup.graph + extra).tocsr()


def _sides(graph: sp.csr_matrix, m: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(far, back) sink sides over ``V`` of a minimum ``r``–sink cut of ``graph``."""
    res = maximum_flow(_any(graph), m, m + 1, method="dinic")
    resid = (graph - res.flow.tocsr()).tocsr()
    resid.data = (resid.data > 0).astype(np.int8)
    resid.eliminate_zeros()
    far = ~reachable(resid, m)[:m]
    back = reachable(resid.T.tocsr(), m + 1)[:m]
    return far, back


def _any(m: sp.csr_matrix) -> Any:
    """scipy's stubs type ``maximum_flow`` for sparse arrays; it takes matrices too."""
    return m


class _Cuts:
    """Candidate cut sets of one round, evaluated exactly and de-duplicated."""

    def __init__(
        self,
        arcs: _Arcs,
        xv: NDArray[np.float64],
        zv: NDArray[np.float64],
        yv: NDArray[np.float64],
        margin: float,
        seen: set[bytes],
    ) -> None:
        self.arcs, self.xv, self.zv, self.yv, self.margin = arcs, xv, zv, yv, margin
        self.seen = seen
        self.found: list[tuple[NDArray[np.int64], NDArray[np.int64], int | None]] = []

    def offer(self, s: NDArray[np.bool_], k: int | None) -> None:
        key = np.packbits(s).tobytes() + (b"g" if k is None else b"n%d" % k)
        if key in self.seen:
            return
        a = self.arcs
        arc_idx = np.flatnonzero(s[a.head] & ~s[a.tail])
        root_pos = np.flatnonzero(s[a.root])
        lhs = float(self.yv[arc_idx].sum() + self.zv[root_pos].sum())
        need = 1.0 if k is None else float(self.xv[k])
        if lhs < need - self.margin:
            self.seen.add(key)
            self.found.append((root_pos, arc_idx, k))


def _separate(
    pre: Presolved,
    arcs: _Arcs,
    groups: list[NDArray[np.int64]],
    vals: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    margin: float,
    seen: set[bytes],
    max_cuts: int,
) -> _Cuts:
    xv, zv, yv = vals
    m = pre.n_candidates
    sup = _support(m, arcs, zv, yv)
    cuts = _Cuts(arcs, xv, zv, yv, margin, seen)
    for grp in groups:  # (A5)
        if len(cuts.found) >= max_cuts:
            break
        far, back = _sides(_with_sink(sup, grp), m)
        for s in (far, back):
            s[grp] = True
            cuts.offer(s, None)
    for k in np.argsort(-xv, kind="stable"):  # (A4)
        if xv[k] <= margin or len(cuts.found) >= max_cuts:
            break
        far, back = _sides(_with_sink(sup, np.array([k])), m)
        if far[k]:
            cuts.offer(far, int(k))
        if back[k]:
            cuts.offer(back, int(k))
    return cuts


def _pairs(
    arcs: _Arcs,
    xv: NDArray[np.float64],
    yv: NDArray[np.float64],
    margin: float,
    done: set[tuple[int, int]],
) -> list[tuple[int, int, int]]:
    """Violated (A3) rows ``(arc, reverse arc, node)``."""
    e = len(arcs.tail) // 2
    both = yv[:e] + yv[e:]
    out = []
    for node_of in (arcs.tail[:e], arcs.head[:e]):
        hit = np.flatnonzero(both > xv[node_of] + margin)
        for a in hit:
            key = (int(a), int(node_of[a]))
            if key not in done:
                done.add(key)
                out.append((int(a), int(a) + e, int(node_of[a])))
    return out


def arborescence_lp(
    pre: Presolved,
    *,
    excess: ExcessRow | None = None,
    group_cuts: bool = True,
    max_rounds: int = 50,
    time_limit_s: float = 600.0,
    margin: float = 1e-4,
    max_cuts: int = 400,
    on_round: Callable[[int, float, int, float], None] | None = None,
) -> ArborescenceLP:
    """Solve the directed-cut root LP (module docstring) with rounds of separated cuts.

    Parameters
    ----------
    pre : Presolved
        Reduced problem presolved with connectivity (it has the overlap graph).
    excess : ExcessRow, optional
        Add the excess-length row (12).
    group_cuts : bool
        Separate the group cuts (A5) for every target piece (``False``: node cuts (A4) only,
        the textbook formulation).
    max_rounds, time_limit_s : int, float
        Stop after this many separation rounds or once this much time has passed (checked
        between rounds; the value is a valid bound either way).
    margin : float
        A cut is added only when violated by more than this.
    max_cuts : int
        At most about this many (A4)/(A5) rows per round.
    on_round : callable, optional
        Called as ``on_round(round, value, n_cuts, seconds)`` after each LP solve.

    Returns
    -------
    ArborescenceLP

    Raises
    ------
    ParameterError
        ``pre`` has no overlap graph, or a limit is not positive.
    SolverError
        GLOP did not solve an LP to optimality.
    """
    if pre.adjacency is None:
        raise ParameterError("arborescence_lp needs a problem presolved with connectivity=True.")
    if max_rounds < 0 or time_limit_s <= 0 or margin <= 0 or max_cuts <= 0:
        raise ParameterError(
            "arborescence_lp: max_rounds >= 0, time_limit_s > 0, margin > 0, max_cuts > 0."
        )
    t0 = time.perf_counter()
    arcs = _arcs(pre)
    m = pre.n_candidates
    lp = _Lp(_build(pre, arcs, excess), m, len(arcs.root), len(arcs.tail))
    scanners = sp.csc_matrix(pre.cover)
    order = np.argsort(np.diff(scanners.indptr), kind="stable")
    groups: list[NDArray[np.int64]] = []
    if group_cuts:  # (A5) for every target piece, rarest first
        groups = [
            scanners.indices[scanners.indptr[p] : scanners.indptr[p + 1]].astype(np.int64)
            for p in order
        ]
    seen: set[bytes] = set()
    done: set[tuple[int, int]] = set()
    n_node = n_group = n_pair = 0
    value, xv, zv, yv = lp.solve()
    history = [value]
    complete = False
    for rnd in range(1, max_rounds + 1):
        if time.perf_counter() - t0 > time_limit_s:
            break
        pairs = _pairs(arcs, xv, yv, margin, done)
        for a, b, node in pairs:
            lp.add_pair(a, b, node)
        cuts = _separate(pre, arcs, groups, (xv, zv, yv), margin, seen, max_cuts)
        for root_pos, arc_idx, k in cuts.found:
            lp.add_cut(root_pos, arc_idx, k)
        n_pair += len(pairs)
        n_group += sum(k is None for *_, k in cuts.found)
        n_node += sum(k is not None for *_, k in cuts.found)
        if not pairs and not cuts.found:
            complete = True
            break
        value, xv, zv, yv = lp.solve()
        history.append(value)
        if on_round is not None:
            on_round(rnd, value, len(pairs) + len(cuts.found), time.perf_counter() - t0)
    return ArborescenceLP(
        value=value,
        history=np.array(history),
        x=xv,
        n_arcs=len(arcs.tail) + len(arcs.root),
        node_cuts=n_node,
        group_cuts=n_group,
        pair_rows=n_pair,
        complete=complete,
        seconds=time.perf_counter() - t0,
        lp_seconds=lp.seconds,
    )
