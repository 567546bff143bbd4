"""Optimal standpoint network: fewest standpoints that scan every target wall, registrably.

Input is a :class:`~planner.network.problem.CoverProblem`; :func:`solve_network` returns a
:class:`NetworkResult`. The pipeline is

1. connectivity analysis (:mod:`planner.network.connectivity`): exact test whether any connected
cover
   exists; if not, return status ``infeasible`` with the unlinked wall groups and the largest
   ``min_overlap_m`` that links them (never a disconnected plan);
2. the greedy baseline (:func:`planner.network.greedy.greedy_cover`) on the original problem;
3. presolve (:mod:`planner.network.presolve`, exact: rules P1-P8);
4. warm start (greedy heuristics on the reduced problem, improved by a drop-and-repair local
   search), then the MILP below with SCIP
   through OR-Tools MathOpt (``SolverType.GSCIP``: its lazy-constraint callbacks work; HiGHS
   ignores them and CP-SAT refuses them);
5. an independent re-check of the plan (:func:`check_solution`) from the problem's own
   matrices, never from solver variables.

Formulation
-----------
After presolve: candidates ``V``, target pieces ``R``, ``Scan(t) ⊆ V`` the candidates scanning
``t``, forced candidates ``F`` (pinned or sole scanners), overlap graph ``G = (V, E)`` with
``{u, v} ∈ E`` iff ``overlap_m[u, v] >= min_overlap_m``, neighbourhoods ``N(u)``, arcs
``A = {(u, v), (v, u) : {u, v} ∈ E}``, ``UB`` the size of the warm start (an upper bound on the
optimum; every optimal solution has at most ``UB`` nodes). Binary ``x_p`` = candidate ``p`` is a
standpoint.

(1) minimise ``Σ_{p∈V} x_p``
(2) ``Σ_{p∈Scan(t)} x_p >= 1``  for every ``t ∈ R``  (set cover of the critical-point pieces)
(3) ``x_p = 1``  for ``p ∈ F``  (variable bounds)
(4) ``Σ_{p∈V} x_p <= UB``

Only the rows (2) of the rarest pieces start in the model; the others are added when violated
(lazy constraints on integer solutions, user cuts on LP solutions). A geometric cover needs few
of them, and the LP stays small: on the 300 m Helsinki sample this took the plain cover from a
18 % gap after 120 s to proven optimal in 30 s.

Connectivity (only with ``connectivity=True``). Both models also use

(5) ``x_u <= Σ_{w∈N(u)} x_w``  for every ``u ∈ V``, valid when no single candidate is a
    solution (then every solution has >= 2 nodes and a connected one gives each a neighbour);
    separated like (2) (these rows are dense).

*Flow model* (Shirabe 2005, as in Dehbi et al. 2021), single commodity, ``M = UB``.
Root set ``R0 = {ρ}`` for one forced ``ρ`` if ``F ≠ ∅``, else ``R0 = Scan(t*)`` for the target
``t*`` with the fewest scanners (one of them is in every solution):

(6) ``Σ_{p∈R0} y_p = 1``,  ``y_p <= x_p``,  ``y_p ∈ {0, 1}``  (``y_ρ = 1`` when forced)
(7) ``Σ_{(q,p)∈A} f_qp − Σ_{(p,q)∈A} f_pq >= x_p − M·y_p``  for every ``p``  (``y_p = 0`` off R0)
(8) ``Σ_{(q,p)∈A} f_qp <= (M − 1)·(x_p − y_p)``  for every ``p``,  ``0 <= f <= M − 1``

The root emits up to ``M − 1`` units, every other chosen node absorbs one, and flow only
passes chosen nodes, so the chosen nodes are all reachable from the root in ``G``. (8) with
``− y_p`` is valid because a flow along a spanning arborescence never enters the root.

*Cut model* (node-separator cuts, added lazily in a MathOpt callback). For a node set ``Q`` of
which every solution contains a node ("anchor": ``Scan(t)`` for a target ``t``, or ``F``):

(9)  ``x_u <= Σ_{s∈S} x_s``  for ``u ∉ Q`` and every ``S ⊆ V ∖ {u}`` that meets every
     ``u``–``Q`` path in ``G`` (``S`` may contain nodes of ``Q``);
(10) ``x_u + x_v − 1 <= Σ_{s∈S} x_s``  for non-adjacent ``u, v`` and every ``u``–``v`` node
     separator ``S``.

(9) and (10) together with (2)-(3) are exactly connectivity of the chosen set: a disconnected
chosen set has a component ``C``; either it misses a forced node or a target (then (9) with
``u ∈ C`` and ``S = N(C)`` is violated, ``N(C)`` being unchosen) or another component is a
complete cover too (then (10) is). Separation on every integer solution (event
``MIP_SOLUTION``, lazy): for each component ``C`` of the chosen set missing a forced node use
``Q = F``, else missing a target ``t`` (the one with fewest scanners) use ``Q = Scan(t)``, and
add (9) for every ``u ∈ C`` with the *minimal* separator ``S ⊆ N(C)`` (the nodes of ``N(C)``
that are in ``Q`` or adjacent to the part of ``G − N(C)`` reachable from ``Q``); between
complete components add (10) with the same construction. Separating (9) on fractional points
as well (components of ``{x* > θ}``, and exactly by node-capacitated max-flow from a root) was
measured on the sample sites: the LP bound hardly moved and SCIP got slower, so fractional
points only get (2) and (5).

Reported bounds: ``bound`` is SCIP's dual bound rounded up (the objective is an integer),
``gap = (objective − bound) / objective``; status ``optimal`` iff ``gap == 0``.
"""

from __future__ import annotations

import datetime
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from ortools.math_opt import model_pb2
from ortools.math_opt.python import mathopt
from scipy.sparse.csgraph import breadth_first_order, connected_components

from planner.errors import ParameterError, SolverError
from planner.network.connectivity import analyse_connectivity
from planner.network.greedy import (
    best_connected_heuristic,
    cover_then_repair,
    greedy_cover,
    improve_connected,
)
from planner.network.presolve import Presolved, presolve
from planner.network.problem import CoverProblem

#: The connectivity formulations; see the module docstring.
CONNECTIVITY_MODELS = ("flow", "cuts")
#: Default formulation (measured faster in ``bench/bench_network.py``).
DEFAULT_CONNECTIVITY_MODEL = "cuts"
#: Violation a fractional cut must have to be added.
MIN_VIOLATION = 0.05
#: At most this many cuts per callback call.
MAX_CUTS_PER_CALL = 400
#: Pair cuts (10) use at most this many nodes of each of the two components.
PAIR_CUTS_PER_SIDE = 5
#: At most this many lazy cover rows per callback call.
MAX_ROWS_PER_CALL = 100
#: Cover rows (2) in the initial model: this many (or a tenth of the pieces if more).
INITIAL_PIECES = 300
#: Repairs the local search of the warm start may try (drop one standpoint, repair, prune).
LOCAL_SEARCH_TRIES = 200
#: Largest flow model that gets a complete warm start (every arc); larger ones a partial one.
MAX_FULL_HINT = 200_000
#: Shortest time handed to the MILP even when the time limit is (almost) used up, seconds.
MIN_SOLVER_SECONDS = 0.2

Progress = Callable[[str, float | None], None]


@dataclass(frozen=True, slots=True, kw_only=True)
class NetworkOptions:
    """Options of :func:`solve_network` (keyword-only, validated).

    Attributes
    ----------
    connectivity : bool
        Require the standpoints to be connected in the overlap graph (registrable by ICP).
    connectivity_model : str
        ``"flow"`` (single-commodity flow) or ``"cuts"`` (lazy node-separator cuts).
    time_limit_s : float
        Wall-clock limit for the whole call, seconds (> 0). On expiry the best plan found is
        returned with status ``feasible`` and the proven bound. The stages before the MILP
        (analysis, greedy, presolve, warm start) are not interrupted; the MILP gets what is left
        (at least ``MIN_SOLVER_SECONDS``).
    seed : int
        Random seed handed to SCIP (>= 0).
    presolve : bool
        Apply the exact reductions of :mod:`planner.network.presolve`.
    progress : callable, optional
        ``progress(message, fraction_or_None)`` is called at each stage.
    """

    connectivity: bool = True
    connectivity_model: str = DEFAULT_CONNECTIVITY_MODEL
    time_limit_s: float = 60.0
    seed: int = 0
    presolve: bool = True
    progress: Progress | None = None

    def __post_init__(self) -> None:
        for name in ("connectivity", "presolve"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name} must be true or false, got {getattr(self, name)!r}.")
        if self.connectivity_model not in CONNECTIVITY_MODELS:
            raise ParameterError(
                f"connectivity_model must be one of {', '.join(CONNECTIVITY_MODELS)}, "
                f"got {self.connectivity_model!r}."
            )
        t = self.time_limit_s
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t <= 0:
            raise ParameterError(f"time_limit_s must be a positive number of seconds, got {t!r}.")
        object.__setattr__(self, "time_limit_s", float(t))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ParameterError(f"seed must be a non-negative integer, got {self.seed!r}.")
        if self.seed < 0:
            raise ParameterError(f"seed must be a non-negative integer, got {self.seed!r}.")
        object.__setattr__(self, "seed", int(self.seed))
        if self.progress is not None and not callable(self.progress):
            raise ParameterError("progress must be a callable(message, fraction) or None.")


@dataclass(frozen=True, slots=True, eq=False)
class NetworkResult:
    """Outcome of :func:`solve_network`.

    Attributes
    ----------
    chosen : ndarray, shape (k,), int64
        Rows of the :class:`CoverProblem` chosen as standpoints, sorted (empty if infeasible).
    status : str
        ``"optimal"``, ``"feasible"`` (time limit: best plan found, see ``bound``/``gap``) or
        ``"infeasible"`` (connectivity impossible; see ``message`` and ``unlinked``).
    objective : int or None
        Number of standpoints (``None`` if infeasible).
    bound : float
        Proven lower bound on the number of standpoints (``inf`` if infeasible).
    gap : float
        ``(objective − bound) / objective`` (0 when optimal, ``inf`` if infeasible).
    seconds : float
        Wall-clock time of the call.
    greedy_count : int or None
        Standpoints of the greedy baseline (``None`` if infeasible).
    model_size : dict
        ``candidates_before/after``, ``pieces_before/after`` (target pieces),
        ``edges_before/after`` (overlap-graph edges), ``fixed`` (forced candidates), ``rounds``
        and ``seconds`` of presolve; when a MILP ran, its initial ``variables`` and
        ``constraints`` and the rows/cuts the callback added (``lazy_rows``, ``lazy_cuts``,
        ``user_cuts``, ``callbacks``).
    max_connectable_overlap_m : float or None
        Largest ``min_overlap_m`` with a connected cover (``inf``: one standpoint suffices;
        ``None`` without connectivity or when no positive value links the targets).
    unlinked : list of ndarray (int64)
        When infeasible: groups of target pieces (indices into the problem's pieces) that no
        single registrable network scans together (see :mod:`planner.network.connectivity`).
    message : str
        Human explanation of the outcome.
    connectivity_model : str or None
        The connectivity formulation used (``None`` without connectivity).
    solved_by : str
        What produced the plan: ``"flow"``, ``"cuts"``, ``"cover"`` (MILP without
        connectivity), ``"heuristic"`` (proven optimal without a MILP) or ``"none"``.
    """

    chosen: NDArray[np.int64]
    status: str
    objective: int | None
    bound: float
    gap: float
    seconds: float
    greedy_count: int | None
    model_size: dict
    max_connectable_overlap_m: float | None
    unlinked: list[NDArray[np.int64]] = field(default_factory=list)
    message: str = ""
    connectivity_model: str | None = None
    solved_by: str = "none"


# --------------------------------------------------------------------------------------------
# Independent check
# --------------------------------------------------------------------------------------------


def check_solution(
    problem: CoverProblem, chosen: NDArray[np.int64], *, connectivity: bool = True
) -> list[str]:
    """Re-check a plan on the problem's own matrices (not on any solver's variables).

    Parameters
    ----------
    problem : CoverProblem
    chosen : array_like, shape (k,), int
        Chosen candidate rows.
    connectivity : bool
        Also require the chosen set to be connected in the overlap graph
        (``overlap_m >= min_overlap_m``).

    Returns
    -------
    list of str
        Problems found; empty when the plan is valid.
    """
    errors: list[str] = []
    c = np.asarray(chosen)
    n = problem.n_candidates
    if c.ndim != 1 or (len(c) and not np.issubdtype(c.dtype, np.integer)):
        return [f"chosen must be a 1-D array of row indices, got shape {c.shape} {c.dtype}."]
    c = c.astype(np.int64)
    if len(c) and (c.min() < 0 or c.max() >= n):
        return [f"chosen has rows outside 0..{n - 1}."]
    if len(np.unique(c)) != len(c):
        errors.append("chosen lists a standpoint more than once.")
    c = np.unique(c)
    missing_pins = np.setdiff1d(problem.pinned, c)
    if len(missing_pins):
        errors.append(f"pinned standpoints not chosen: rows {missing_pins.tolist()}.")
    scanned = np.zeros(problem.scan.shape[1], bool)
    if len(c):
        scanned[sp.csr_matrix(problem.scan)[c].indices] = True
    uncovered = problem.targets[~scanned[problem.targets]]
    if len(uncovered):
        length = float(problem.piece_target_length_m[uncovered].sum())
        errors.append(
            f"{len(uncovered)} target pieces ({length:.2f} m) are not scanned, e.g. pieces "
            f"{uncovered[:5].tolist()}."
        )
    if connectivity and len(c) > 1:
        edges = problem.edges()
        inside = np.zeros(n, bool)
        inside[c] = True
        e = edges[inside[edges[:, 0]] & inside[edges[:, 1]]]
        pos = np.full(n, -1, np.int64)
        pos[c] = np.arange(len(c))
        g = sp.coo_matrix((np.ones(len(e)), (pos[e[:, 0]], pos[e[:, 1]])), shape=(len(c),) * 2)
        n_comp, _ = connected_components(g, directed=False)
        if n_comp > 1:
            errors.append(
                f"the standpoints are not connected in the overlap graph "
                f"(min_overlap_m = {problem.min_overlap_m:g} m): {n_comp} separate groups."
            )
    return errors


# --------------------------------------------------------------------------------------------
# Separation
# --------------------------------------------------------------------------------------------


def _reach(
    adj: sp.csr_matrix, start: NDArray[np.bool_], blocked: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Nodes reachable from ``start`` in ``G`` minus ``blocked`` (start nodes not blocked)."""
    seen = start & ~blocked
    frontier = np.flatnonzero(seen)
    while len(frontier):
        nbr = adj[frontier].indices
        nbr = nbr[~seen[nbr] & ~blocked[nbr]]
        nbr = np.unique(nbr)
        seen[nbr] = True
        frontier = nbr
    return seen


@dataclass(frozen=True, slots=True, eq=False)
class _Graph:
    """The reduced problem in the form the separation routines use."""

    adj: sp.csr_matrix  # (m, m) bool
    cover: sp.csr_matrix  # (m, q) bool
    scanners: sp.csr_matrix  # (q, m) bool, cover.T
    forced: NDArray[np.bool_]  # (m,)


def _minimal_separator(
    g: _Graph, comp: NDArray[np.bool_], anchor: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Minimal subset of ``N(comp)`` meeting every path from ``comp`` to ``anchor``."""
    m = g.adj.shape[0]
    nb = np.zeros(m, bool)
    nb[g.adj[np.flatnonzero(comp)].indices] = True
    nb &= ~comp
    z = _reach(g.adj, anchor & ~nb, nb)
    near_z = np.zeros(m, bool)
    zi = np.flatnonzero(z)
    if len(zi):
        near_z[g.adj[zi].indices] = True
    return np.flatnonzero(nb & (anchor | near_z)).astype(np.int64)


def _anchor_for(g: _Graph, comp: NDArray[np.bool_]) -> NDArray[np.bool_] | None:
    """An anchor set disjoint from ``comp`` (forced nodes, or scanners of a missed target)."""
    if g.forced.any() and not (g.forced & comp).any():
        return g.forced.copy()
    hit = np.zeros(g.cover.shape[1], bool)
    ci = np.flatnonzero(comp)
    if len(ci):
        hit[g.cover[ci].indices] = True
    missed = np.flatnonzero(~hit)
    if len(missed) == 0:
        return None
    sizes = np.diff(g.scanners.indptr)[missed]
    t = missed[np.argmin(sizes)]
    anchor = np.zeros(g.adj.shape[0], bool)
    anchor[g.scanners[t].indices] = True
    return anchor


def _separate(
    g: _Graph, chosen: NDArray[np.bool_]
) -> list[tuple[NDArray[np.int64], NDArray[np.int64], int]]:
    """Cuts (9)/(10) violated by an integer solution ``chosen``.

    Returns ``(plus, S, rhs)`` meaning ``Σ_{a∈plus} x_a − Σ_{s∈S} x_s <= rhs``: rhs 0 for (9)
    (one node ``u`` in ``plus``), rhs 1 for (10) (``plus = [u, v]``). Empty when the chosen set
    is connected.
    """
    idx = np.flatnonzero(chosen)
    if len(idx) <= 1:
        return []
    n_comp, labels = connected_components(g.adj[idx][:, idx], directed=False)
    if n_comp == 1:
        return []
    m = g.adj.shape[0]
    cuts: list[tuple[NDArray[np.int64], NDArray[np.int64], int]] = []
    complete: list[NDArray[np.bool_]] = []
    for c in range(n_comp):
        comp = np.zeros(m, bool)
        comp[idx[labels == c]] = True
        anchor = _anchor_for(g, comp)
        if anchor is None:
            complete.append(comp)
            continue
        sep = _minimal_separator(g, comp, anchor)
        cuts.extend((np.array([u], np.int64), sep, 0) for u in np.flatnonzero(comp))  # (9)
        if len(cuts) >= MAX_CUTS_PER_CALL:
            return cuts
    if len(complete) > 1:
        # (10) between complete covers: separate each from the first one.
        first = complete[0]
        for comp in complete[1:]:
            sep = _minimal_separator(g, comp, first)
            for u in np.flatnonzero(comp)[:PAIR_CUTS_PER_SIDE]:
                for v in np.flatnonzero(first)[:PAIR_CUTS_PER_SIDE]:
                    cuts.append((np.array([u, v], np.int64), sep, 1))
    return cuts


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------


class _Lp:
    """Accumulates a MILP as numpy arrays and turns it into a MathOpt model via its proto.

    (Building through the proto is about 4x faster than through Python expressions.)
    """

    def __init__(self) -> None:
        self.var_lb: list[NDArray[np.float64]] = []
        self.var_ub: list[NDArray[np.float64]] = []
        self.var_int: list[NDArray[np.bool_]] = []
        self.obj: list[NDArray[np.float64]] = []
        self.row_lb: list[NDArray[np.float64]] = []
        self.row_ub: list[NDArray[np.float64]] = []
        self.entries: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]] = []
        self.n_vars = 0
        self.n_rows = 0

    def add_vars(self, count: int, *, lb, ub, integer: bool, obj: float = 0.0):
        ids = np.arange(self.n_vars, self.n_vars + count, dtype=np.int64)
        self.var_lb.append(np.broadcast_to(np.asarray(lb, float), (count,)).copy())
        self.var_ub.append(np.broadcast_to(np.asarray(ub, float), (count,)).copy())
        self.var_int.append(np.full(count, integer))
        self.obj.append(np.full(count, float(obj)))
        self.n_vars += count
        return ids

    def add_rows(self, row, col, coef, *, n_rows: int, lb, ub) -> NDArray[np.int64]:
        """Rows ``lb <= Σ coef·x[col] <= ub``; ``row`` is local (0..n_rows-1)."""
        ids = np.arange(self.n_rows, self.n_rows + n_rows, dtype=np.int64)
        self.row_lb.append(np.broadcast_to(np.asarray(lb, float), (n_rows,)).copy())
        self.row_ub.append(np.broadcast_to(np.asarray(ub, float), (n_rows,)).copy())
        self.entries.append(
            (
                np.asarray(row, np.int64) + self.n_rows,
                np.asarray(col, np.int64),
                np.broadcast_to(np.asarray(coef, float), (len(row),)).copy(),
            )
        )
        self.n_rows += n_rows
        return ids

    def build(self) -> mathopt.Model:
        proto = model_pb2.ModelProto(name="standpoint_network")
        ids = list(range(self.n_vars))
        proto.variables.ids.extend(ids)
        proto.variables.lower_bounds.extend(np.concatenate(self.var_lb).tolist())
        proto.variables.upper_bounds.extend(np.concatenate(self.var_ub).tolist())
        proto.variables.integers.extend(np.concatenate(self.var_int).tolist())
        obj = np.concatenate(self.obj)
        nz = np.flatnonzero(obj)
        proto.objective.maximize = False
        proto.objective.linear_coefficients.ids.extend(nz.tolist())
        proto.objective.linear_coefficients.values.extend(obj[nz].tolist())
        proto.linear_constraints.ids.extend(range(self.n_rows))
        proto.linear_constraints.lower_bounds.extend(np.concatenate(self.row_lb).tolist())
        proto.linear_constraints.upper_bounds.extend(np.concatenate(self.row_ub).tolist())
        row = np.concatenate([e[0] for e in self.entries])
        col = np.concatenate([e[1] for e in self.entries])
        val = np.concatenate([e[2] for e in self.entries])
        mat = sp.coo_matrix((val, (row, col)), shape=(self.n_rows, self.n_vars)).tocsr()
        mat.sum_duplicates()
        mat.eliminate_zeros()
        mat = mat.tocoo()  # canonical CSR -> row-major, column-sorted
        proto.linear_constraint_matrix.row_ids.extend(mat.row.tolist())
        proto.linear_constraint_matrix.column_ids.extend(mat.col.tolist())
        proto.linear_constraint_matrix.coefficients.extend(mat.data.tolist())
        return mathopt.Model.from_model_proto(proto)


@dataclass(slots=True)
class _Built:
    model: mathopt.Model
    x: list  # MathOpt variables of x, in presolved-candidate order
    hint: dict
    n_vars: int
    n_cons: int


def initial_pieces(pre: Presolved) -> NDArray[np.int64]:
    """Pieces whose cover rows (2) start in the model: the rarest ones (fewest scanners).

    The other rows of (2) are added lazily when violated (geometric covers need only a small
    fraction of them), which keeps the LP small.
    """
    q = pre.cover.shape[1]
    k = min(q, max(INITIAL_PIECES, q // 10))
    sizes = np.diff(pre.cover.tocsc().indptr)
    return np.sort(np.argsort(sizes, kind="stable")[:k]).astype(np.int64)


def _base_rows(
    lp: _Lp, pre: Presolved, x: NDArray[np.int64], ub: int, pieces: NDArray[np.int64]
) -> None:
    """The initial rows of (2) (``pieces``) and (4)."""
    m = pre.n_candidates
    csc = pre.cover.tocsc()[:, pieces]
    q = csc.shape[1]
    piece = np.repeat(np.arange(q), np.diff(csc.indptr))
    lp.add_rows(piece, x[csc.indices], 1.0, n_rows=q, lb=1.0, ub=math.inf)  # (2)
    lp.add_rows(np.zeros(m, np.int64), x, 1.0, n_rows=1, lb=-math.inf, ub=float(ub))  # (4)


def _x_vars(lp: _Lp, pre: Presolved) -> NDArray[np.int64]:
    """Binary x (objective 1); forced candidates get lower bound 1, constraint (3)."""
    return lp.add_vars(
        pre.n_candidates, lb=pre.forced.astype(float), ub=1.0, integer=True, obj=1.0
    )  # (1), (3)


def _flow_hint(
    pre: Presolved, chosen: NDArray[np.int64], root: int
) -> dict[tuple[int, int], float]:
    """Arc flows of a spanning arborescence of ``G[chosen]`` rooted at ``root`` (subtree sizes)."""
    sub = pre.adjacency[chosen][:, chosen]
    pos = int(np.flatnonzero(chosen == root)[0])
    order, pred = breadth_first_order(sub, pos, directed=False, return_predecessors=True)
    size = np.ones(len(chosen))
    flows: dict[tuple[int, int], float] = {}
    for v in order[::-1]:
        p = pred[v]
        if p >= 0:
            size[p] += size[v]
            flows[(int(chosen[p]), int(chosen[v]))] = float(size[v])
    return flows


def _build_flow(pre: Presolved, ub: int, hint: NDArray[np.int64]) -> _Built:
    lp = _Lp()
    m = pre.n_candidates
    x = _x_vars(lp, pre)
    _base_rows(lp, pre, x, ub, initial_pieces(pre))
    big_m = float(ub)
    roots, fixed = _root_set(pre)
    fixed_root = int(roots[0]) if fixed else -1
    # y: root choice (6); y_of[p] = variable id or -1.
    y_of = np.full(m, -1, np.int64)
    if fixed_root < 0:
        y_of[roots] = _add_root_rows(lp, x, roots)
    coo = sp.triu(pre.adjacency, k=1).tocoo()
    tail = np.concatenate([coo.row, coo.col]).astype(np.int64)
    head = np.concatenate([coo.col, coo.row]).astype(np.int64)
    if fixed_root >= 0:
        keep = head != fixed_root  # no flow into a fixed root
        tail, head = tail[keep], head[keep]
    f = lp.add_vars(len(tail), lb=0.0, ub=big_m - 1.0, integer=False)
    # (7): Σ_in f − Σ_out f − x_p + M·y_p >= 0   (root p = fixed_root: y_p = 1 -> rhs 1 − M)
    rows7 = np.concatenate([head, tail, np.arange(m)])
    cols7 = np.concatenate([f, f, x])
    coef7 = np.concatenate([np.ones(len(f)), -np.ones(len(f)), -np.ones(m)])
    lb7 = np.zeros(m)
    if fixed_root >= 0:
        lb7[fixed_root] = -big_m
    else:
        rows7 = np.concatenate([rows7, roots])
        cols7 = np.concatenate([cols7, y_of[roots]])
        coef7 = np.concatenate([coef7, np.full(len(roots), big_m)])
    lp.add_rows(rows7, cols7, coef7, n_rows=m, lb=lb7, ub=math.inf)
    # (8): Σ_in f − (M − 1)·x_p + (M − 1)·y_p <= 0
    rows8 = np.concatenate([head, np.arange(m)])
    cols8 = np.concatenate([f, x])
    coef8 = np.concatenate([np.ones(len(f)), np.full(m, -(big_m - 1.0))])
    if fixed_root < 0:
        rows8 = np.concatenate([rows8, roots])
        cols8 = np.concatenate([cols8, y_of[roots]])
        coef8 = np.concatenate([coef8, np.full(len(roots), big_m - 1.0)])
    lp.add_rows(rows8, cols8, coef8, n_rows=m, lb=-math.inf, ub=0.0)
    model = lp.build()
    xv = [model.get_variable(int(i)) for i in x]
    values: dict = {}
    if len(hint):
        val = np.zeros(lp.n_vars)
        val[x[hint]] = 1.0
        in_hint = np.zeros(m, bool)
        in_hint[hint] = True
        root = fixed_root if fixed_root >= 0 else int(roots[in_hint[roots]][0])
        if fixed_root < 0:
            val[y_of[root]] = 1.0
        flows = _flow_hint(pre, hint, root)
        if flows:
            keys = tail * m + head
            order = np.argsort(keys)
            want = np.array([a * m + b for a, b in flows], np.int64)
            val[f[order[np.searchsorted(keys[order], want)]]] = list(flows.values())
        # A complete hint (flows included) unless the graph is huge; SCIP completes a partial
        # one (x, y and the flows of the arborescence) itself.
        ids = np.arange(lp.n_vars) if lp.n_vars <= MAX_FULL_HINT else np.flatnonzero(val)
        if lp.n_vars > MAX_FULL_HINT:
            ids = np.union1d(ids, np.concatenate([x, y_of[y_of >= 0]]))
        values = {model.get_variable(int(i)): float(val[i]) for i in ids}
    return _Built(model, xv, values, lp.n_vars, lp.n_rows)


def _root_set(pre: Presolved) -> tuple[NDArray[np.int64], bool]:
    """``R0`` of (6): one forced candidate (fixed root) or the scanners of the rarest piece."""
    if pre.forced.any():
        return np.array([int(np.flatnonzero(pre.forced)[0])]), True
    csc = pre.cover.tocsc()
    t = int(np.argmin(np.diff(csc.indptr)))
    return csc.indices[csc.indptr[t] : csc.indptr[t + 1]].astype(np.int64), False


def _add_root_rows(lp: _Lp, x: NDArray[np.int64], roots: NDArray[np.int64]) -> NDArray[np.int64]:
    """Root variables ``y`` with (6): ``y_p <= x_p`` and ``Σ y = 1``."""
    k = len(roots)
    y = lp.add_vars(k, lb=0.0, ub=1.0, integer=True)
    lp.add_rows(
        np.repeat(np.arange(k), 2),
        np.stack([y, x[roots]], 1).ravel(),
        np.tile([1.0, -1.0], k),
        n_rows=k,
        lb=-math.inf,
        ub=0.0,
    )  # (6) y_p <= x_p
    lp.add_rows(np.zeros(k, np.int64), y, 1.0, n_rows=1, lb=1.0, ub=1.0)  # (6) Σ y = 1
    return y


def _build_cuts(pre: Presolved, ub: int, hint: NDArray[np.int64]) -> _Built:
    lp = _Lp()
    x = _x_vars(lp, pre)
    _base_rows(lp, pre, x, ub, initial_pieces(pre))
    model = lp.build()
    xv = [model.get_variable(int(i)) for i in x]
    values: dict = {}
    if len(hint):
        chosen = np.zeros(len(xv))
        chosen[hint] = 1.0
        values = {v: float(c) for v, c in zip(xv, chosen, strict=True)}
    return _Built(model, xv, values, lp.n_vars, lp.n_rows)


class _Separator:
    """The callback: lazy cover rows (2), neighbour rows (5) and separator cuts (9)/(10)."""

    def __init__(
        self, pre: Presolved, built: _Built, *, separator_cuts: bool, neighbour_rows: bool
    ):
        self.x = built.x
        self.scanners = pre.cover.T.tocsr()  # (q, m)
        self.size = np.diff(self.scanners.indptr)
        self.separator_cuts = separator_cuts
        self.neighbour_rows = neighbour_rows
        use_graph = pre.adjacency is not None and (separator_cuts or neighbour_rows)
        self.graph = (
            _Graph(pre.adjacency, pre.cover, self.scanners, pre.forced) if use_graph else None
        )
        self.counters = {"lazy_rows": 0, "lazy_cuts": 0, "user_cuts": 0, "callbacks": 0}

    def _expr(self, plus: NDArray[np.int64], minus: NDArray[np.int64]):
        x = self.x
        expr = mathopt.fast_sum(x[int(a)] for a in plus)
        if len(minus):
            expr = expr - mathopt.fast_sum(x[int(s)] for s in minus)
        return expr

    def __call__(self, data: mathopt.CallbackData) -> mathopt.CallbackResult:
        result = mathopt.CallbackResult()
        self.counters["callbacks"] += 1
        if data.solution is None:
            return result
        x = self.x
        vals = np.fromiter((data.solution.get(v, 0.0) for v in x), float, len(x))
        integral = data.event == mathopt.Event.MIP_SOLUTION

        def add(expr, kind: str) -> None:
            if integral:
                result.add_lazy_constraint(expr)
                self.counters["lazy_rows" if kind == "row" else "lazy_cuts"] += 1
            else:
                result.add_user_cut(expr)
                self.counters["user_cuts"] += 1

        # (2) cover rows: uncovered (integral) / violated (fractional), rarest first.
        lhs = self.scanners @ vals
        limit = 0.5 if integral else 1.0 - MIN_VIOLATION
        viol = np.flatnonzero(lhs < limit)
        viol = viol[np.lexsort((self.size[viol], lhs[viol]))][:MAX_ROWS_PER_CALL]
        sc = self.scanners
        for t in viol:
            add(self._expr(sc.indices[sc.indptr[t] : sc.indptr[t + 1]], _EMPTY) >= 1, "row")
        g = self.graph
        if g is None:
            return result
        # (5) every standpoint needs a chosen neighbour.
        if self.neighbour_rows:
            nb_sum = g.adj @ vals
            bad = np.flatnonzero(vals - nb_sum > (0.5 if integral else MIN_VIOLATION))
            bad = bad[np.argsort(nb_sum[bad] - vals[bad], kind="stable")][:MAX_CUTS_PER_CALL]
            for u in bad:
                nb = g.adj.indices[g.adj.indptr[u] : g.adj.indptr[u + 1]]
                add(self._expr(np.array([u]), nb) <= 0, "cut")
        if not self.separator_cuts or not integral:
            return result
        # (9)/(10) separator cuts on the components of the chosen set (integer solutions).
        for plus, sep, rhs in _separate(g, vals > 0.5):
            add(self._expr(plus, sep) <= rhs, "cut")
        return result


_EMPTY = np.zeros(0, np.int64)


def _solve_milp(
    pre: Presolved,
    built: _Built,
    *,
    separator_cuts: bool,
    neighbour_rows: bool,
    time_limit_s: float,
    seed: int,
) -> tuple[mathopt.SolveResult, dict[str, int]]:
    params = mathopt.SolveParameters(
        time_limit=datetime.timedelta(seconds=max(time_limit_s, MIN_SOLVER_SECONDS)),
        random_seed=seed,
        absolute_gap_tolerance=0.999,  # integer objective: a gap below 1 proves optimality
        relative_gap_tolerance=0.0,
    )
    model_params = mathopt.ModelSolveParameters(
        solution_hints=[mathopt.SolutionHint(variable_values=built.hint)] if built.hint else []
    )
    sep = _Separator(pre, built, separator_cuts=separator_cuts, neighbour_rows=neighbour_rows)
    registration = mathopt.CallbackRegistration(
        events={mathopt.Event.MIP_SOLUTION, mathopt.Event.MIP_NODE},
        add_lazy_constraints=True,
        add_cuts=True,
    )
    try:
        result = mathopt.solve(
            built.model,
            mathopt.SolverType.GSCIP,
            params=params,
            model_params=model_params,
            callback_reg=registration,
            cb=sep,
        )
    except Exception as exc:  # re-raised as SolverError with the real cause
        cause = exc.__context__ if isinstance(exc, AttributeError) and exc.__context__ else exc
        raise SolverError(f"SCIP (OR-Tools MathOpt GSCIP) failed: {cause}") from exc
    return result, sep.counters


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def _validate_problem(problem: CoverProblem) -> None:
    if not isinstance(problem, CoverProblem):
        raise ParameterError(f"solve_network needs a CoverProblem, got {type(problem).__name__}.")
    n = problem.n_candidates
    if len(problem.pinned) and (problem.pinned.min() < 0 or problem.pinned.max() >= n):
        raise ParameterError(f"pinned rows must lie in 0..{n - 1}.")
    if len(problem.targets):
        counts = np.diff(sp.csc_matrix(problem.scan[:, problem.targets]).indptr)
        if np.any(counts == 0):
            bad = problem.targets[counts == 0]
            raise ParameterError(
                f"{len(bad)} target pieces (e.g. {bad[:5].tolist()}) have no candidate that "
                "scans them; targets must be observable pieces (rebuild the CoverProblem with "
                "planner.coverage.pieces, which reports unobservable walls separately)."
            )


def _single_solution(pre: Presolved) -> int | None:
    """A kept row that alone is a solution (scans every remaining target, holds all forced)."""
    q = pre.cover.shape[1]
    full = np.flatnonzero(np.diff(pre.cover.indptr) == q)
    forced = np.flatnonzero(pre.forced)
    if len(forced) > 1:
        return None
    if len(forced) == 1:
        return int(forced[0]) if forced[0] in full else None
    return int(full[0]) if len(full) else None


def solve_network(problem: CoverProblem, options: NetworkOptions) -> NetworkResult:
    """Fewest standpoints that scan every target piece (and are registrable when required).

    Parameters
    ----------
    problem : CoverProblem
    options : NetworkOptions

    Returns
    -------
    NetworkResult
        Never a disconnected plan when ``options.connectivity``; status ``infeasible`` (with
        ``message``, ``unlinked`` and ``max_connectable_overlap_m``) when no connected cover
        exists.

    Raises
    ------
    ParameterError
        Invalid options, or a target piece with no scanner (the problem was built wrongly).
    SolverError
        The MILP backend failed, or returned a plan that fails :func:`check_solution`.
    """
    t0 = time.perf_counter()
    if not isinstance(options, NetworkOptions):
        raise ParameterError("options must be a NetworkOptions.")
    _validate_problem(problem)
    say = options.progress or (lambda _msg, _frac: None)
    conn = options.connectivity
    deadline = t0 + options.time_limit_s

    lstar: float | None = None
    allowed = None
    report = None
    if conn:
        say("checking that a registrable network exists", None)
        report = analyse_connectivity(problem)
        lstar = report.max_connectable_overlap_m
        if not report.feasible:
            say("done: connectivity is infeasible", 1.0)
            return NetworkResult(
                chosen=np.zeros(0, np.int64),
                status="infeasible",
                objective=None,
                bound=math.inf,
                gap=math.inf,
                seconds=time.perf_counter() - t0,
                greedy_count=None,
                model_size={
                    "candidates_before": problem.n_candidates,
                    "pieces_before": len(problem.targets),
                    "edges_before": len(problem.edges()),
                },
                max_connectable_overlap_m=lstar,
                unlinked=report.unlinked,
                message=report.message,
                connectivity_model=options.connectivity_model,
                solved_by="none",
            )
        allowed = np.isin(report.component, report.feasible_components)

    say("greedy baseline", None)
    greedy = greedy_cover(problem, connectivity=conn, report=report if conn else None)
    say(f"presolve (greedy: {len(greedy)} standpoints)", None)
    pre = presolve(problem, connectivity=conn, enabled=options.presolve, allowed=allowed)
    size = dict(pre.stats)

    forced_rows = pre.rows[pre.forced]
    q = pre.cover.shape[1]
    lb = float(max(int(pre.forced.sum()), 1 if q else 0))
    single = _single_solution(pre)
    # Warm start on the reduced problem, weighting pieces by length and by count (the minimal
    # pieces left by presolve are often slivers, so length alone is a poor guide).
    # With connectivity each start is then improved by local search (drop one, repair).
    tries = []
    for weight in (pre.weight_m, np.ones(q)):
        if conn:
            got = best_connected_heuristic(pre.cover, weight, pre.adjacency, pre.forced)
            if got is not None:
                got = improve_connected(
                    pre.cover, weight, pre.adjacency, pre.forced, got, max_tries=LOCAL_SEARCH_TRIES
                )
        else:
            got = cover_then_repair(pre.cover, weight, None, pre.forced)
        if got is not None:
            tries.append(got)
    hint_local = min(tries, key=len) if tries else np.zeros(0, np.int64)
    incumbent = greedy
    if len(hint_local) and len(hint_local) < len(incumbent):
        incumbent = pre.rows[hint_local]
    if q == 0 and (not conn or _connected_rows(problem, forced_rows)):
        incumbent = forced_rows
    elif single is not None:
        incumbent = pre.rows[[single]]
        lb = 1.0
    ub = len(incumbent)

    def finish(chosen, status, bound, model, extra_msg=""):
        chosen = np.sort(np.asarray(chosen, np.int64))
        errs = check_solution(problem, chosen, connectivity=conn)
        if errs:
            raise SolverError(
                "internal error: the plan fails the independent check: " + " ".join(errs)
            )
        obj = len(chosen)
        bound = float(min(bound, obj))
        gap = 0.0 if obj == 0 else (obj - bound) / obj
        st = "optimal" if gap == 0 else status
        msg = (
            f"{obj} standpoints, proven optimal."
            if st == "optimal"
            else f"{obj} standpoints found; time limit reached: at least {bound:g} are needed "
            f"(gap {100 * gap:.1f} %)."
        )
        say("done", 1.0)
        return NetworkResult(
            chosen=chosen,
            status=st,
            objective=obj,
            bound=bound,
            gap=gap,
            seconds=time.perf_counter() - t0,
            greedy_count=len(greedy),
            model_size=size,
            max_connectable_overlap_m=lstar,
            unlinked=[],
            message=msg + extra_msg,
            connectivity_model=options.connectivity_model if conn else None,
            solved_by=model,
        )

    if ub <= lb:
        return finish(incumbent, "optimal", lb, "heuristic")

    # Warm start in local indices (must satisfy (4); the incumbent has exactly ub nodes).
    pos = np.full(problem.n_candidates, -1, np.int64)
    pos[pre.rows] = np.arange(pre.n_candidates)
    hint = pos[incumbent]
    if np.any(hint < 0):
        hint = hint_local if len(hint_local) == ub else np.zeros(0, np.int64)
    model_name = options.connectivity_model if conn else "cover"
    say(f"building the {model_name} model ({pre.n_candidates} candidates, {q} pieces)", None)
    neighbour_rows = conn and single is None  # (5) is valid: no one-node solution
    if conn and model_name == "flow":
        built = _build_flow(pre, ub, hint)
    else:
        built = _build_cuts(pre, ub, hint)
    size.update(variables=built.n_vars, constraints=built.n_cons)
    remaining = deadline - time.perf_counter()
    say(f"solving with SCIP (time limit {remaining:.1f} s)", None)
    result, counters = _solve_milp(
        pre,
        built,
        separator_cuts=conn and model_name == "cuts",
        neighbour_rows=neighbour_rows,
        time_limit_s=remaining,
        seed=options.seed,
    )
    size.update(counters)
    reason = result.termination.reason
    if reason == mathopt.TerminationReason.INFEASIBLE:
        raise SolverError(
            "internal error: SCIP reports the reduced model infeasible although a plan with "
            f"{ub} standpoints is known."
        )
    dual = result.termination.objective_bounds.dual_bound
    bound = lb
    if math.isfinite(dual):
        bound = max(bound, float(math.ceil(dual - 1e-6)))
    chosen = incumbent
    if result.has_primal_feasible_solution():
        vals = np.array([result.variable_values(v) for v in built.x])
        milp = pre.rows[vals > 0.5]
        if len(milp) <= len(chosen):
            chosen = milp
    if reason == mathopt.TerminationReason.OPTIMAL:
        bound = max(bound, float(len(chosen)))
    elif reason not in (
        mathopt.TerminationReason.FEASIBLE,
        mathopt.TerminationReason.NO_SOLUTION_FOUND,
    ):
        raise SolverError(f"SCIP stopped with {reason.name}: {result.termination.detail}".strip())
    return finish(chosen, "feasible", bound, model_name)


def _connected_rows(problem: CoverProblem, rows: NDArray[np.int64]) -> bool:
    return not check_solution(problem, rows, connectivity=True) or len(rows) <= 1
