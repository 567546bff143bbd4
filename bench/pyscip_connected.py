"""The connected cut model of :mod:`planner.network.milp` in PySCIPOpt, with a constraint handler.

An experiment for issue 10 ("PySCIPOpt is an allowed alternative if it measurably wins"): the
same formulation as :func:`planner.network.lp.build_cuts_model` + :mod:`planner.network.scip`
(numbers as in :mod:`planner.network.milp`), solved by SCIP 10 through PySCIPOpt, with
connectivity in a real SCIP constraint handler (:class:`ConnectedHandler`) instead of MathOpt
callbacks. PySCIPOpt is not a dependency of the planner (not in ``environment.txt``); this
module lives in ``bench/`` and is imported by ``bench/bench_pyscipopt.py`` and
``tests/test_network_pyscip.py`` only.

Formulation (on a :class:`~planner.network.presolve.Presolved` problem, ``x_p`` binary):

(1) minimise ``Σ_p x_p``
(2) ``Σ_{p∈Scan(t)} x_p >= 1`` for every target ``t`` -- the rarest pieces' rows
    (:func:`planner.network.lp.initial_pieces`) in the initial model, as in the MathOpt model,
    the others separated by the handler on LP and integer points (``all_cover_rows``: all of
    them up front; measured slower: the campus's first root LP bound came 4.7 s after presolve
    with every row, 0.7 s with the lazy ones);
(3) ``x_p = 1`` for forced ``p`` (bounds);
(4) ``Σ_p x_p <= UB`` (UB = size of the warm start);
(5) ``x_u <= Σ_{w∈N(u)} x_w`` when no one-node solution exists -- separated on LP and
    integer points (violated by ``MIN_VIOLATION``), as :mod:`planner.network.scip` does;
(9)/(10) node-separator cuts on integer points whose chosen set is not connected
    (:func:`planner.network.separation.separate_integer`): in ``consenfolp`` (LP solutions that
    are integral; the handler's enforcement priority is below the integrality handler's);
(11) anchor-to-anchor cuts ``Σ_{s∈S} x_s >= 1`` on LP points by max-flow
    (:func:`planner.network.separation.separate_groups` on
    :func:`~planner.network.separation.terminal_groups`) in ``conssepalp``, at nodes of depth
    ``<= PyscipSettings.group_cut_depth`` (0: the root only, as ``fractional_cuts="groups"``).

``conscheck`` rejects every solution (heuristic or LP) whose chosen set is disconnected;
``consenfops`` rejects disconnected pseudo solutions (branching then fixes more variables, or
the node is cut off when nothing is left to fix). ``conslock`` locks every ``x`` both ways
(adding or removing a node can both break connectivity), so SCIP's dual reductions never fix a
variable on the objective alone.

Propagation (``consprop``, :func:`propagate_connected`; what MathOpt callbacks cannot do), on
the graph ``H`` = ``G`` minus the nodes with local upper bound 0 and with ``O`` the nodes with
local lower bound 1 (forced or branched):

(P1) the chosen set lies in one component of ``H``; a component is *usable* if it holds every
     node of ``O`` and a scanner of every target; no usable component: **cutoff**;
(P2) if exactly one component ``C`` is usable, every node outside ``C`` is fixed to 0;
(P3) for an articulation point ``a`` of ``C`` (not in ``O``): a solution without ``a`` lies in
     one piece of ``C − a``; if no piece holds all of ``O`` and a scanner (other than ``a``)
     of every target, ``a`` is fixed to 1 (this covers "``a`` separates two forced nodes",
     "``a`` separates a forced node from all scanners of a target" and "``a`` separates two
     anchors").

Each rule only removes assignments that are not connected covers, so no connected cover (in
particular no optimum) is ever cut off; ``tests/test_network_pyscip.py`` checks the rules under
random bounds against every connected cover (enumerated), and the whole solve, with and without
them, against exhaustive search.
Results are re-checked independently with :func:`planner.network.check.check_solution` by the
callers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np
import pyscipopt
import scipy.sparse as sp
from numpy.typing import NDArray
from pyscipopt import SCIP_RESULT, quicksum
from scipy.sparse.csgraph import connected_components

from planner.network.lp import initial_pieces
from planner.network.presolve import Presolved
from planner.network.separation import (
    Cut,
    SeparationGraph,
    separate_groups,
    separate_integer,
    terminal_groups,
)

#: Violation an LP neighbour row (5) must have to be added (as :mod:`planner.network.scip`).
MIN_VIOLATION = 0.05
#: At most this many lazy cover rows (2) per call.
MAX_ROWS_PER_CALL = 100
#: At most this many cuts per separation call.
MAX_CUTS_PER_CALL = 400
#: Max-flow separation rounds of (11) per node (the root gets ``ROOT_ROUNDS``).
ROUNDS_PER_NODE = 3
#: Max-flow separation rounds of (11) at the root.
ROOT_ROUNDS = 1000
#: Articulation points tested per propagation call, at most.
MAX_ARTICULATION_TESTS = 500

_EMPTY = np.zeros(0, np.int64)

#: Codes of :func:`propagate_connected`.
PROP_NOTHING, PROP_REDUCED, PROP_CUTOFF = 0, 1, 2


@dataclass(frozen=True, slots=True, kw_only=True)
class PyscipSettings:
    """How :func:`solve_pyscip` runs (all keyword-only).

    Attributes
    ----------
    time_limit_s : float
        SCIP's time limit, seconds (> 0).
    seed : int
        SCIP's random seed shift.
    all_cover_rows : bool
        Put every row (2) in the initial model; by default only the rarest pieces'
        (:func:`planner.network.lp.initial_pieces`), the others are separated by the handler.
    propagate : bool
        Run the connectivity propagation (P1)-(P3) at every node (before the LP, and only
        when the local bounds changed since its last call).
    propagate_in_probing : bool
        Also during SCIP's probing (presolve probing, diving heuristics): costly, off.
    group_cuts : bool
        Separate (11) by max-flow on LP points.
    group_cut_depth : int
        Deepest tree level at which (11) is separated (0: root only).
    emphasis : str
        ``"default"``, ``"optimality"`` (SCIP's ``SCIP_PARAMEMPHASIS.OPTIMALITY``) or
        ``"feasibility"``.
    scip_cuts : bool
        Keep SCIP's Gomory and aggregation (c-MIR) separators; off by default (on the campus
        they took 3.5 s of a 7 s proof and never raised the bound).
    params : dict
        Further SCIP parameters (name to value), set last.
    verbose : bool
        Show SCIP's log.
    """

    time_limit_s: float
    seed: int = 0
    all_cover_rows: bool = False
    propagate: bool = True
    propagate_in_probing: bool = False
    group_cuts: bool = True
    group_cut_depth: int = 0
    emphasis: str = "default"
    scip_cuts: bool = False
    params: dict = field(default_factory=dict)
    verbose: bool = False


@dataclass(frozen=True, slots=True, eq=False)
class PyscipOutcome:
    """What a PySCIPOpt run gave.

    Attributes
    ----------
    chosen : ndarray (int64) or None
        Best solution (local candidate indices), ``None`` if none.
    dual_bound : float
        SCIP's dual bound (``-inf`` if none).
    optimal : bool
        SCIP proved ``chosen`` optimal.
    nodes : int
        Branch-and-bound nodes.
    seconds : float
        Wall-clock seconds of ``optimize()``.
    counters : dict
        ``integer_cuts``, ``group_cuts``, ``neighbour_cuts``, ``check_rejects``,
        ``prop_calls``, ``prop_cutoffs``, ``prop_fixed0``, ``prop_fixed1``.
    """

    chosen: NDArray[np.int64] | None
    dual_bound: float
    optimal: bool
    nodes: int
    seconds: float
    counters: dict[str, int]


# --------------------------------------------------------------------------------------------
# Propagation (numba)
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _components(indptr, indices, alive):  # pragma: no cover - compiled
    m = len(alive)
    label = np.full(m, -1, np.int64)
    stack = np.empty(m, np.int64)
    n = 0
    for s in range(m):
        if not alive[s] or label[s] >= 0:
            continue
        label[s] = n
        top = 0
        stack[0] = s
        top = 1
        while top:
            top -= 1
            u = stack[top]
            for k in range(indptr[u], indptr[u + 1]):
                w = indices[k]
                if alive[w] and label[w] < 0:
                    label[w] = n
                    stack[top] = w
                    top += 1
        n += 1
    return label, n


@numba.njit(cache=True)
def _usable(label, n_comp, one, t_indptr, t_indices):  # pragma: no cover - compiled
    """Components holding every node of ``one`` and a scanner of every target."""
    ok = np.ones(n_comp, np.bool_)
    m = len(label)
    first = -1
    for u in range(m):
        if one[u]:
            if label[u] < 0:
                ok[:] = False
                return ok
            if first < 0:
                first = label[u]
            elif label[u] != first:
                ok[:] = False
                return ok
    if first >= 0:
        ok[:] = False
        ok[first] = True
    q = len(t_indptr) - 1
    seen = np.zeros(n_comp, np.bool_)
    for t in range(q):
        seen[:] = False
        for k in range(t_indptr[t], t_indptr[t + 1]):
            c = label[t_indices[k]]
            if c >= 0:
                seen[c] = True
        for c in range(n_comp):
            if not seen[c]:
                ok[c] = False
    return ok


@numba.njit(cache=True)
def _articulation_dfs(indptr, indices, inside, root):  # pragma: no cover - compiled
    """Iterative DFS of the subgraph ``inside`` from ``root``: preorder, low, parent, size."""
    m = len(inside)
    disc = np.full(m, -1, np.int64)
    low = np.zeros(m, np.int64)
    parent = np.full(m, -1, np.int64)
    size = np.ones(m, np.int64)
    ptr = np.zeros(m, np.int64)
    stack = np.empty(m, np.int64)
    order = np.empty(m, np.int64)
    t = 0
    disc[root] = 0
    low[root] = 0
    order[0] = root
    t = 1
    stack[0] = root
    ptr[root] = indptr[root]
    top = 1
    while top:
        u = stack[top - 1]
        if ptr[u] < indptr[u + 1]:
            w = indices[ptr[u]]
            ptr[u] += 1
            if not inside[w]:
                continue
            if disc[w] < 0:
                disc[w] = t
                low[w] = t
                order[t] = w
                t += 1
                parent[w] = u
                ptr[w] = indptr[w]
                stack[top] = w
                top += 1
            elif w != parent[u] and disc[w] < low[u]:
                low[u] = disc[w]
        else:
            top -= 1
            p = parent[u]
            if p >= 0:
                if low[u] < low[p]:
                    low[p] = low[u]
                size[p] += size[u]
    return disc, low, parent, size, order[:t]


@numba.njit(cache=True)
def _pieces(
    a, order, disc, low, parent, size, indptr, indices, inside, piece_of
):  # pragma: no cover
    """Label the nodes of ``inside`` by their piece of ``inside − a`` (``a`` itself -1):
    0 = the part through ``a``'s parent, ``r + 1`` = the subtree of its ``r``-th separating
    child (a preorder interval). Returns the number of pieces."""
    starts = np.empty(indptr[a + 1] - indptr[a], np.int64)
    ends = np.empty_like(starts)
    k = 0
    for kk in range(indptr[a], indptr[a + 1]):
        c = indices[kk]
        if inside[c] and parent[c] == a and low[c] >= disc[a]:
            starts[k] = disc[c]
            ends[k] = disc[c] + size[c]
            k += 1
    for j in range(len(order)):
        piece_of[order[j]] = 0
        for r in range(k):
            if starts[r] <= j < ends[r]:
                piece_of[order[j]] = r + 1
                break
    piece_of[a] = -1
    return k + 1


@numba.njit(cache=True)
def _piece_ok(
    a, is_root, n_pieces, order, piece_of, one, inside, t_indptr, t_indices
):  # pragma: no cover
    """Whether some piece of ``inside − a`` holds all of ``one`` and a scanner of every target."""
    ok = np.ones(n_pieces, np.bool_)
    ok[0] = not is_root  # the root has no piece through a parent
    first = -1
    for j in range(len(order)):
        v = order[j]
        if one[v]:
            if first < 0:
                first = piece_of[v]
            elif piece_of[v] != first:
                return False
    if first >= 0:
        keep = ok[first]
        ok[:] = False
        ok[first] = keep
    seen = np.zeros(n_pieces, np.bool_)
    for t in range(len(t_indptr) - 1):
        seen[:] = False
        for kk in range(t_indptr[t], t_indptr[t + 1]):
            v = t_indices[kk]
            if inside[v] and v != a:
                seen[piece_of[v]] = True
        ok &= seen
        if not ok.any():
            return False
    return ok.any()


@numba.njit(cache=True)
def _must_take(indptr, indices, inside, one, t_indptr, t_indices, max_tests):  # pragma: no cover
    """Articulation points ``a`` of the connected node set ``inside`` that every solution
    inside it must contain (rule (P3)); returns a boolean mask."""
    m = len(inside)
    must = np.zeros(m, np.bool_)
    root = -1
    for u in range(m):
        if inside[u]:
            root = u
            break
    if root < 0:
        return must
    disc, low, parent, size, order = _articulation_dfs(indptr, indices, inside, root)
    n_sep = np.zeros(m, np.int64)  # separating children: child c of a with low[c] >= disc[a]
    for i in range(1, len(order)):
        c = order[i]
        if low[c] >= disc[parent[c]]:
            n_sep[parent[c]] += 1
    piece_of = np.full(m, -1, np.int64)
    tests = 0
    for i in range(len(order)):
        a = order[i]
        if one[a] or n_sep[a] < (2 if a == root else 1):
            continue
        tests += 1
        if tests > max_tests:
            break
        n_pieces = _pieces(a, order, disc, low, parent, size, indptr, indices, inside, piece_of)
        if not _piece_ok(a, a == root, n_pieces, order, piece_of, one, inside, t_indptr, t_indices):
            must[a] = True
    return must


def propagate_connected(
    adj: sp.csr_matrix,
    scanners: sp.csr_matrix,
    alive: NDArray[np.bool_],
    one: NDArray[np.bool_],
    *,
    max_tests: int = MAX_ARTICULATION_TESTS,
) -> tuple[int, NDArray[np.bool_], NDArray[np.bool_]]:
    """Rules (P1)-(P3) of the module docstring.

    Parameters
    ----------
    adj : csr_matrix, shape (m, m)
        Overlap graph ``G``.
    scanners : csr_matrix, shape (q, m)
        Target piece to its scanners.
    alive : ndarray, shape (m,), bool
        Nodes not fixed to 0.
    one : ndarray, shape (m,), bool
        Nodes fixed to 1 (a subset of ``alive``).

    Returns
    -------
    code : int
        ``PROP_CUTOFF`` (no connected cover within these bounds), ``PROP_REDUCED`` or
        ``PROP_NOTHING``.
    fix0, fix1 : ndarray, shape (m,), bool
        Nodes to fix to 0 / to 1 (not already fixed).
    """
    m = len(alive)
    none = np.zeros(m, bool)
    label, n_comp = _components(adj.indptr, adj.indices, alive)
    if n_comp == 0:
        return PROP_CUTOFF, none, none
    ok = _usable(label, n_comp, one, scanners.indptr, scanners.indices)
    if not ok.any():
        return PROP_CUTOFF, none, none
    usable = ok[label] & (label >= 0)
    fix0 = alive & ~usable
    fix1 = none
    if ok.sum() == 1:
        fix1 = _must_take(
            adj.indptr, adj.indices, usable, one, scanners.indptr, scanners.indices, max_tests
        )
        fix1 &= ~one
    code = PROP_REDUCED if fix0.any() or fix1.any() else PROP_NOTHING
    return code, fix0, fix1


# --------------------------------------------------------------------------------------------
# The constraint handler
# --------------------------------------------------------------------------------------------


class ConnectedHandler(pyscipopt.Conshdlr):
    """Connectivity of the chosen set: check, enforcement, separation, propagation, locks."""

    def __init__(
        self,
        pre: Presolved,
        x: list,
        settings: PyscipSettings,
        neighbour_rows: bool,
    ) -> None:
        super().__init__()
        adj = pre.graph()
        self.g = SeparationGraph.of(adj, pre.cover, pre.forced)
        self.adj = sp.csr_matrix(self.g.adj, dtype=bool)
        self.adj.sort_indices()
        self.scanners = self.g.scanners
        self.size = np.diff(self.scanners.indptr)
        self.groups = terminal_groups(self.g) if settings.group_cuts else []
        self.x = x
        self.tx: list = []
        self.s = settings
        self.neighbour_rows = neighbour_rows
        self.rounds: dict[int, int] = {}
        self._last_prop: tuple[bytes, bytes] | None = None
        self.counters = dict.fromkeys(
            (
                "cover_rows",
                "integer_cuts",
                "group_cuts",
                "neighbour_cuts",
                "check_rejects",
                "prop_calls",
                "prop_cutoffs",
                "prop_fixed0",
                "prop_fixed1",
            ),
            0,
        )

    # -- helpers
    def _vars(self) -> list:
        if not self.tx:
            self.tx = [self.model.getTransformedVar(v) for v in self.x]
        return self.tx

    def _values(self, sol) -> NDArray[np.float64]:
        get = self.model.getSolVal
        return np.fromiter((get(sol, v) for v in self._vars()), float, len(self.x))

    def _lp_values(self) -> NDArray[np.float64]:
        return np.fromiter((v.getLPSol() for v in self._vars()), float, len(self.x))

    def _connected(self, chosen: NDArray[np.bool_]) -> bool:
        idx = np.flatnonzero(chosen)
        if len(idx) <= 1:
            return True
        return connected_components(self.adj[idx][:, idx], directed=False)[0] == 1

    def _add_cut(self, cut: Cut, *, force: bool, removable: bool = True) -> bool:
        """Add ``Σ plus − Σ sep <= rhs`` as a global row; returns infeasibility."""
        tx = self._vars()
        row = self.model.createEmptyRowUnspec(
            name="conn", lhs=None, rhs=float(cut.rhs), local=False, removable=removable
        )
        self.model.cacheRowExtensions(row)
        for a in cut.plus:
            self.model.addVarToRow(row, tx[int(a)], 1.0)
        for s in cut.sep:
            self.model.addVarToRow(row, tx[int(s)], -1.0)
        self.model.flushRowExtensions(row)
        infeasible = self.model.addCut(row, forcecut=force)
        self.model.releaseRow(row)
        return bool(infeasible)

    def _cover_cuts(self, vals: NDArray[np.float64], integral: bool) -> list[Cut]:
        """Violated rows (2) ``− Σ_{Scan(t)} x_p <= −1``, rarest pieces first."""
        sc = self.scanners
        lhs = sc @ vals
        viol = np.flatnonzero(lhs < (0.5 if integral else 1.0 - MIN_VIOLATION))
        viol = viol[np.lexsort((self.size[viol], lhs[viol]))][:MAX_ROWS_PER_CALL]
        return [Cut(_EMPTY, sc.indices[sc.indptr[t] : sc.indptr[t + 1]], -1) for t in viol]

    def _add_all(self, cuts: list[Cut], *, force: bool) -> tuple[int, bool]:
        """Add the cuts (cover rows kept, the rest removable); returns (added, infeasible)."""
        infeasible = False
        for cut in cuts[:MAX_CUTS_PER_CALL]:
            infeasible |= self._add_cut(cut, force=force, removable=cut.rhs >= 0)
        return min(len(cuts), MAX_CUTS_PER_CALL), infeasible

    def _neighbour_cuts(self, vals: NDArray[np.float64], integral: bool) -> list[Cut]:
        """Violated rows (5) ``x_u − Σ_{N(u)} x_w <= 0``."""
        if not self.neighbour_rows:
            return []
        nb_sum = self.g.adj @ vals
        bad = np.flatnonzero(vals - nb_sum > (0.5 if integral else MIN_VIOLATION))
        bad = bad[np.argsort(nb_sum[bad] - vals[bad], kind="stable")][:MAX_CUTS_PER_CALL]
        a = self.g.adj
        return [
            Cut(np.array([u], np.int64), a.indices[a.indptr[u] : a.indptr[u + 1]], 0) for u in bad
        ]

    def _separate_integral(self, vals: NDArray[np.float64]) -> tuple[int, bool]:
        """(2), (5), (9), (10) on an integral point; returns (cuts added, infeasible)."""
        cover = self._cover_cuts(vals, True)
        nb = self._neighbour_cuts(vals, True)
        conn = separate_integer(self.g, vals > 0.5)
        self.counters["cover_rows"] += len(cover)
        self.counters["neighbour_cuts"] += len(nb)
        self.counters["integer_cuts"] += len(conn)
        return self._add_all(cover + nb + conn, force=True)

    def _feasible(self, vals: NDArray[np.float64]) -> bool:
        """Integral point: covers every target (2) and is connected."""
        chosen = vals > 0.5
        covered = bool(np.all(self.scanners @ chosen.astype(float) > 0.5))
        return covered and self._connected(chosen)

    # -- SCIP callbacks
    def conscheck(self, constraints, solution, checkintegrality, checklprows, printreason,
                  completely):  # fmt: skip
        vals = self._values(solution)
        if self._feasible(vals):
            return {"result": SCIP_RESULT.FEASIBLE}
        self.counters["check_rejects"] += 1
        return {"result": SCIP_RESULT.INFEASIBLE}

    def consenfolp(self, constraints, nusefulconss, solinfeasible):
        vals = self._lp_values()
        if self._feasible(vals):
            return {"result": SCIP_RESULT.FEASIBLE}
        added, infeasible = self._separate_integral(vals)
        if infeasible:
            return {"result": SCIP_RESULT.CUTOFF}
        if added:
            return {"result": SCIP_RESULT.SEPARATED}
        return {"result": SCIP_RESULT.INFEASIBLE}  # cannot happen: a disconnected point has cuts

    def consenfops(self, constraints, nusefulconss, solinfeasible, objinfeasible):
        vals = self._values(None)
        if self._feasible(vals):
            return {"result": SCIP_RESULT.FEASIBLE}
        tx = self._vars()
        if all(v.getLbLocal() > 0.5 or v.getUbLocal() < 0.5 for v in tx):
            return {"result": SCIP_RESULT.CUTOFF}
        return {"result": SCIP_RESULT.INFEASIBLE}  # SCIP branches on an unfixed variable

    def conssepalp(self, constraints, nusefulconss):
        vals = self._lp_values()
        cover = self._cover_cuts(vals, False)
        self.counters["cover_rows"] += len(cover)
        cuts = cover + self._neighbour_cuts(vals, False)
        self.counters["neighbour_cuts"] += len(cuts) - len(cover)
        depth = self.model.getDepth()
        if self.groups and depth <= self.s.group_cut_depth:
            node = self.model.getCurrentNode().getNumber()
            self.rounds[node] = self.rounds.get(node, 0) + 1
            if self.rounds[node] <= (ROOT_ROUNDS if depth == 0 else ROUNDS_PER_NODE):
                group = separate_groups(self.g, vals, self.groups)
                self.counters["group_cuts"] += len(group)
                cuts += group
        if not cuts:
            return {"result": SCIP_RESULT.DIDNOTFIND}
        _, infeasible = self._add_all(cuts, force=False)
        return {"result": SCIP_RESULT.CUTOFF if infeasible else SCIP_RESULT.SEPARATED}

    def consprop(self, constraints, nusefulconss, nmarkedconss, proptiming):
        if not self.s.propagate:
            return {"result": SCIP_RESULT.DIDNOTRUN}
        if self.model.inProbing() and not self.s.propagate_in_probing:
            return {"result": SCIP_RESULT.DIDNOTRUN}
        tx = self._vars()
        alive = np.fromiter((v.getUbLocal() > 0.5 for v in tx), bool, len(tx))
        one = np.fromiter((v.getLbLocal() > 0.5 for v in tx), bool, len(tx))
        key = (alive.tobytes(), one.tobytes())
        if key == self._last_prop:  # same local domains as the last call: nothing new
            return {"result": SCIP_RESULT.DIDNOTFIND}
        self._last_prop = key
        self.counters["prop_calls"] += 1
        code, fix0, fix1 = propagate_connected(self.adj, self.scanners, alive, one)
        if code == PROP_CUTOFF:
            self.counters["prop_cutoffs"] += 1
            return {"result": SCIP_RESULT.CUTOFF}
        if code == PROP_NOTHING:
            return {"result": SCIP_RESULT.DIDNOTFIND}
        for i in np.flatnonzero(fix0):
            infeasible, _ = self.model.tightenVarUb(tx[int(i)], 0.0)
            if infeasible:
                self.counters["prop_cutoffs"] += 1
                return {"result": SCIP_RESULT.CUTOFF}
        for i in np.flatnonzero(fix1):
            infeasible, _ = self.model.tightenVarLb(tx[int(i)], 1.0)
            if infeasible:
                self.counters["prop_cutoffs"] += 1
                return {"result": SCIP_RESULT.CUTOFF}
        self.counters["prop_fixed0"] += int(fix0.sum())
        self.counters["prop_fixed1"] += int(fix1.sum())
        return {"result": SCIP_RESULT.REDUCEDDOM}

    def conslock(self, constraint, locktype, nlockspos, nlocksneg):
        both = nlockspos + nlocksneg
        original = self.model.getStage() == pyscipopt.SCIP_STAGE.PROBLEM
        for v in self.x if original else self._vars():
            self.model.addVarLocks(v, both, both)


# --------------------------------------------------------------------------------------------
# Model and solve
# --------------------------------------------------------------------------------------------


def build_model(
    pre: Presolved, ub: int, hint: NDArray[np.int64], settings: PyscipSettings, neighbour_rows: bool
) -> tuple[pyscipopt.Model, list, ConnectedHandler]:
    """The PySCIPOpt model (1)-(4) with the connectivity handler and the warm start."""
    model = pyscipopt.Model("standpoint_network")
    if not settings.verbose:
        model.hideOutput()
    m = pre.n_candidates
    x = [
        model.addVar(name=f"x{i}", vtype="B", lb=1.0 if pre.forced[i] else 0.0, obj=1.0)
        for i in range(m)
    ]  # (1), (3)
    csc = pre.cover.tocsc()
    pieces = range(csc.shape[1]) if settings.all_cover_rows else initial_pieces(pre)
    for t in pieces:  # (2), the others separated by the handler
        who = csc.indices[csc.indptr[t] : csc.indptr[t + 1]]
        model.addCons(quicksum(x[int(i)] for i in who) >= 1, name=f"cover{t}")
    model.addCons(quicksum(x) <= ub, name="ub")  # (4)
    model.setMinimize()
    handler = ConnectedHandler(pre, x, settings, neighbour_rows)
    model.includeConshdlr(
        handler,
        "connected",
        "chosen standpoints connected in the overlap graph",
        sepapriority=10,
        enfopriority=-10,
        chckpriority=-10,
        sepafreq=1,
        propfreq=1,
        eagerfreq=-1,
        maxprerounds=0,
        needscons=True,
        proptiming=pyscipopt.SCIP_PROPTIMING.BEFORELP,
    )
    model.addPyCons(model.createCons(handler, "connected"))
    if settings.emphasis == "optimality":
        model.setEmphasis(pyscipopt.SCIP_PARAMEMPHASIS.OPTIMALITY)
    elif settings.emphasis == "feasibility":
        model.setEmphasis(pyscipopt.SCIP_PARAMEMPHASIS.FEASIBILITY)
    model.setParam("limits/time", float(settings.time_limit_s))
    model.setParam("limits/absgap", 0.999)  # integer objective: a gap below 1 proves optimality
    model.setParam("randomization/randomseedshift", int(settings.seed))
    model.setParam("presolving/maxrestarts", 0)  # the handler keeps transformed variables
    model.setParam("misc/allowstrongdualreds", False)
    model.setParam("misc/allowweakdualreds", False)
    if not settings.scip_cuts:
        model.setParam("separating/gomory/freq", -1)
        model.setParam("separating/aggregation/freq", -1)
    for name, value in settings.params.items():
        model.setParam(name, value)
    if len(hint):
        sol = model.createSol()
        for i in hint:
            model.setSolVal(sol, x[int(i)], 1.0)
        model.addSol(sol)
    return model, x, handler


def solve_pyscip(
    pre: Presolved,
    ub: int,
    hint: NDArray[np.int64],
    settings: PyscipSettings,
    *,
    neighbour_rows: bool,
) -> PyscipOutcome:
    """Solve the connected cut model of ``pre`` with PySCIPOpt (see the module docstring).

    Parameters
    ----------
    pre : Presolved
        Reduced problem with its overlap graph (connectivity presolve).
    ub : int
        Upper bound (4) (the warm start's size or larger).
    hint : ndarray (int64)
        Warm start (local indices; may be empty).
    settings : PyscipSettings
    neighbour_rows : bool
        Whether (5) is valid (no one-node solution).

    Returns
    -------
    PyscipOutcome
    """
    model, x, handler = build_model(pre, ub, hint, settings, neighbour_rows)
    t = time.perf_counter()
    model.optimize()
    seconds = time.perf_counter() - t
    status = model.getStatus()
    if status == "infeasible":
        raise RuntimeError(
            "PySCIPOpt reports the reduced model infeasible although a plan is known; "
            "check the upper bound and the warm start."
        )
    chosen = None
    if model.getNSols() > 0:
        best = model.getBestSol()
        vals = np.array([model.getSolVal(best, v) for v in x])
        chosen = np.flatnonzero(vals > 0.5).astype(np.int64)
    dual = model.getDualbound()
    return PyscipOutcome(
        chosen=chosen,
        dual_bound=float(dual) if math.isfinite(dual) and abs(dual) < 1e19 else -math.inf,
        optimal=status == "optimal" and chosen is not None,
        nodes=int(model.getNNodes()),
        seconds=seconds,
        counters=dict(handler.counters),
    )


__all__ = [
    "ConnectedHandler",
    "PyscipOutcome",
    "PyscipSettings",
    "build_model",
    "propagate_connected",
    "solve_pyscip",
]
