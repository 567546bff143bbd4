"""Survey-time optimal networks: standpoints and route chosen together.

The paper plans in two stages — the fewest standpoints, then the shortest route through them —
and names the integrated problem as future work. A field crew pays for time on site: every
station costs ``scan_time_s`` (setup and a 360° scan) and every metre walked costs
``1 / walk_speed_mps`` seconds. This module minimises

    T(S) = |S| · scan_time_s + L(S) / walk_speed_mps                                  (0)

over standpoint sets ``S`` that satisfy the same coverage, registrability and connectivity
constraints as the count objective, where ``L(S)`` is the shortest closed loop (or open path)
through ``S`` under the walking distances.

Exact model (small instances, :func:`solve_survey_time_exact`)
--------------------------------------------------------------
On candidates ``V`` with walking distances ``d_pq`` (plus a dummy depot ``o`` at distance 0 from
everyone for an open path), binary ``x_p`` (``p`` is a standpoint) and integer
``y_pq ∈ {0, 1, 2}`` (times the route walks between ``p`` and ``q``; 2 only for a two-station
loop):

    min  τ Σ_p x_p + (1/v) Σ_pq d_pq y_pq                                             (1)
    s.t. Σ_{p scans k} x_p ≥ 1                  for every target piece k              (2)
         Σ_q y_pq = 2 x_p                       for every p  (= 2 at the depot o)     (3)
         Σ_{e ∈ δ(W)} y_e ≥ 2 (x_i + x_j − 1)   for W ⊂ V, i ∈ W, j ∉ W, o ∉ W        (4)
         Σ_{s ∈ N(C)} x_s ≥ x_i + x_j − 1       for C ⊂ V, i ∈ C, j ∉ C ∪ N(C)        (5)
         Σ_p x_p ≥ 2 ;  x_p = 1 for pins                                              (6)

(4) are the generalized subtour-elimination constraints of the covering tour; (5) are the
node-separator cuts of the overlap graph ``G_L`` (``N(C)``: neighbours of ``C`` outside it),
only with connectivity. Both are added lazily on integer solutions: (4) with ``W`` a connected
component of the route's support, (5) with ``C`` a component of ``G_L`` restricted to the chosen
standpoints. (6) excludes the one-station plan, which (3) cannot express; it is compared
separately (a single standpoint that scans everything costs ``τ`` and no walking).

Heuristic (any size, :func:`improve_survey_time`)
-------------------------------------------------
From the two-stage plan (a minimum-count network, the warm start) a local search over a pool of
nearby candidates applies, while ``T`` drops: *drop* a station, *swap* a station for another
candidate, *split* a station into two (one station more that saves a longer walk). Every move
keeps coverage, pins and connectivity; tours are evaluated by nearest neighbour + 2-opt/Or-opt;
the final route is then solved exactly by the route stage.

Lower bound (valid for any size, :func:`survey_time_lower_bound`)
-----------------------------------------------------------------
Any plan has at least ``n_lb`` stations (the count bound). For two target pieces ``a``, ``b``
with scanner sets ``S_a``, ``S_b`` the route visits a scanner of each, and walking is never
shorter than the straight line, so a closed loop has ``L ≥ 2 min_{p∈S_a, q∈S_b} |p − q|`` (an
open path half of it). Hence ``T ≥ n_lb τ + c · max_{a,b} min |p − q| / v`` with ``c = 2``
(closed) or 1 (open), maximised over a sample of pieces with few scanners.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from planner.errors import ParameterError
from planner.network.problem import CoverProblem

#: Largest number of candidates the exact joint MILP is tried on.
EXACT_MAX_CANDIDATES = 60
#: Candidates per station kept in the local-search pool (nearest first).
POOL_PER_STATION = 24
#: Largest pool (its walking-distance matrix is computed once).
MAX_POOL = 900
#: Target pieces sampled for the walking lower bound.
BOUND_PIECES = 80

#: Walking distances between problem rows: ``dist(rows) -> (k, k)`` metres (``inf``: no walk).
DistanceFn = Callable[[NDArray[np.int64]], NDArray[np.float64]]


@dataclass(frozen=True, slots=True)
class SurveyTimeOptions:
    """Options of the survey-time solvers (keyword-only, validated).

    Attributes
    ----------
    scan_time_s : float
        Seconds per station (setup + scan), > 0.
    walk_speed_mps : float
        Walking speed, metres per second, > 0.
    closed : bool
        Closed loop (``True``) or open path.
    connectivity : bool
        Require the stations to be connected in the overlap graph.
    time_limit_s : float
        Wall-clock limit, seconds (> 0).
    seed : int
        SCIP's random seed.
    """

    scan_time_s: float = 120.0
    walk_speed_mps: float = 1.0
    closed: bool = True
    connectivity: bool = True
    time_limit_s: float = 30.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("scan_time_s", "walk_speed_mps", "time_limit_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"{name} must be a finite number, got {v!r}.")
            if v <= 0:
                raise ParameterError(f"{name} must be > 0, got {v!r}.")
        for name in ("closed", "connectivity"):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name} must be true or false.")

    def replace(self, **changes: Any) -> SurveyTimeOptions:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def seconds(self, n_stations: int, length_m: float) -> float:
        """Survey time (0) of ``n_stations`` stations and ``length_m`` of walking, seconds."""
        return n_stations * self.scan_time_s + length_m / self.walk_speed_mps


@dataclass(frozen=True, slots=True, eq=False)
class SurveyTimeResult:
    """A survey-time plan.

    Attributes
    ----------
    chosen : ndarray, shape (k,), int64
        Rows of the :class:`CoverProblem`, sorted.
    order : ndarray, shape (k,), int64
        Visiting order (indices into ``chosen``) of the route the solver evaluated.
    length_m : float
        Route length under the distances, metres (the route stage re-solves it exactly).
    total_s, bound_s : float
        Survey time (0) of the plan and a proven lower bound, seconds.
    status : str
        ``"optimal"`` (proven) or ``"feasible"``.
    method : str
        ``"exact"`` (joint MILP), ``"single"`` (one station scans all) or ``"local-search"``.
    seconds : float
        Wall-clock time, seconds.
    moves : int
        Improving local-search moves applied (0 for the exact model).
    """

    chosen: NDArray[np.int64]
    order: NDArray[np.int64]
    length_m: float
    total_s: float
    bound_s: float
    status: str
    method: str
    seconds: float
    moves: int = 0

    @property
    def gap(self) -> float:
        """``(total − bound) / total`` (0 when optimal)."""
        return 0.0 if self.total_s <= 0 else max(0.0, (self.total_s - self.bound_s) / self.total_s)


# --------------------------------------------------------------------------------------------
# Feasibility (shared by every method) and tours
# --------------------------------------------------------------------------------------------


def overlap_adjacency(problem: CoverProblem) -> sp.csr_matrix:
    e = problem.edges()
    n = problem.n_candidates
    a = sp.coo_matrix((np.ones(len(e), bool), (e[:, 0], e[:, 1])), shape=(n, n))
    return (a + a.T).tocsr()


def is_feasible(
    problem: CoverProblem, chosen: NDArray[np.int64], *, connectivity: bool, adj: sp.csr_matrix
) -> bool:
    """Coverage (2), pins (6) and, with ``connectivity``, connectedness in ``G_L`` (5)."""
    s = np.unique(np.asarray(chosen, np.int64))
    if len(s) == 0:
        return False
    if len(problem.pinned) and not np.isin(problem.pinned, s).all():
        return False
    covered = np.asarray(problem.scan[s].sum(axis=0)).ravel() > 0
    if not covered[problem.targets].all():
        return False
    if connectivity and len(s) > 1:
        n_comp, _ = connected_components(adj[s][:, s], directed=False)
        return n_comp == 1
    return True


def _augment(d: NDArray[np.float64], closed: bool) -> NDArray[np.float64]:
    if closed:
        return d
    k = len(d)
    a = np.zeros((k + 1, k + 1))
    a[:k, :k] = d
    return a


def heuristic_tour(d: NDArray[np.float64], *, closed: bool) -> tuple[NDArray[np.int64], float]:
    """Nearest neighbour + 2-opt/Or-opt tour on ``d`` (k, k); returns (order, length_m)."""
    from planner.route.tsp import improve_tour, nearest_neighbour_tour, tour_length

    k = len(d)
    if k <= 1:
        return np.arange(k, dtype=np.int64), 0.0
    if not np.isfinite(d).all():
        return np.arange(k, dtype=np.int64), math.inf
    a = _augment(d, closed)
    cyc = nearest_neighbour_tour(a, closed=True).order
    cyc = improve_tour(a, cyc)
    if not closed:  # cut the loop at the dummy depot (index k)
        i = int(np.flatnonzero(cyc == k)[0])
        cyc = np.concatenate([cyc[i + 1 :], cyc[:i]])
    return cyc.astype(np.int64), tour_length(d, cyc, closed=closed)


# --------------------------------------------------------------------------------------------
# Lower bound
# --------------------------------------------------------------------------------------------


def survey_time_lower_bound(
    problem: CoverProblem, options: SurveyTimeOptions, *, count_bound: float
) -> float:
    """A valid lower bound on (0), seconds (see the module docstring).

    Parameters
    ----------
    count_bound : float
        A proven lower bound on the number of stations (e.g. the count solver's bound).
    """
    n_lb = max(1, math.ceil(count_bound - 1e-9))
    scans = problem.scan.tocsc()
    sizes = np.diff(scans.indptr)[problem.targets]
    order = problem.targets[np.argsort(sizes, kind="stable")]
    sets = [scans.indices[scans.indptr[k] : scans.indptr[k + 1]] for k in order[:BOUND_PIECES]]
    sets += [np.array([p]) for p in problem.pinned]
    sets = [s for s in sets if len(s)]
    best = 0.0
    trees = [cKDTree(problem.xy[s]) for s in sets]
    for i in range(len(sets)):
        for j in range(i + 1, len(sets)):
            if np.intersect1d(sets[i], sets[j], assume_unique=True).size:
                continue
            dmin = np.asarray(trees[j].query(problem.xy[sets[i]], k=1)[0], dtype=float)
            best = max(best, float(dmin.min()))
    walk = (2.0 if options.closed else 1.0) * best
    return n_lb * options.scan_time_s + walk / options.walk_speed_mps


# --------------------------------------------------------------------------------------------
# Local search (any size)
# --------------------------------------------------------------------------------------------


def station_pool(
    problem: CoverProblem, start: NDArray[np.int64], *, per_station: int | None = None
) -> NDArray[np.int64]:
    """Start stations plus, per station, the ``per_station`` nearest candidates that scan a
    piece only that station covers (sorted rows; default: :data:`POOL_PER_STATION`, less when
    the pool would exceed :data:`MAX_POOL`)."""
    s = np.asarray(start, np.int64)
    cov = problem.scan[s][:, problem.targets].astype(np.int32)
    count = np.asarray(cov.sum(axis=0)).ravel()
    keep: list[NDArray[np.int64]] = [s]
    tree_xy = problem.xy
    per = per_station or max(4, min(POOL_PER_STATION, MAX_POOL // max(len(s), 1)))
    for i, st in enumerate(s):
        private = problem.targets[(cov[i].toarray().ravel() > 0) & (count == 1)]
        if len(private) == 0:
            cand = np.arange(problem.n_candidates)
        else:
            cand = np.flatnonzero(np.asarray(problem.scan[:, private].sum(axis=1)).ravel() > 0)
        dist = np.hypot(*(tree_xy[cand] - tree_xy[st]).T)
        keep.append(cand[np.argsort(dist, kind="stable")[:per]])
    return np.unique(np.concatenate(keep))


@dataclass(slots=True)
class _Search:
    """Mutable state of one local search (never escapes :func:`improve_survey_time`)."""

    problem: CoverProblem
    options: SurveyTimeOptions
    pool: NDArray[np.int64]
    dist: NDArray[np.float64]  # (len(pool), len(pool)) walking metres
    adj: sp.csr_matrix
    deadline: float

    def cost(self, idx: NDArray[np.int64]) -> tuple[float, NDArray[np.int64], float]:
        order, length = heuristic_tour(self.dist[np.ix_(idx, idx)], closed=self.options.closed)
        return self.options.seconds(len(idx), length), order, length

    def feasible(self, idx: NDArray[np.int64]) -> bool:
        return is_feasible(
            self.problem, self.pool[idx], connectivity=self.options.connectivity, adj=self.adj
        )

    def neighbours(self, cur: NDArray[np.int64]) -> list[NDArray[np.int64]]:
        """Drop, swap and split moves of every station, most promising first."""
        prob = self.problem
        rows = self.pool[cur]
        cov = prob.scan[rows][:, prob.targets].astype(np.int32)
        count = np.asarray(cov.sum(axis=0)).ravel()
        outside = np.setdiff1d(np.arange(len(self.pool)), cur)
        out_scan = prob.scan[self.pool[outside]][:, prob.targets].astype(bool)
        moves: list[tuple[float, NDArray[np.int64]]] = []
        pinned = set(prob.pinned.tolist())
        for i in range(len(cur)):
            if int(rows[i]) in pinned:
                continue
            rest = np.delete(cur, i)
            moves.append((-self.options.scan_time_s, rest))  # drop
            private = np.flatnonzero((cov[i].toarray().ravel() > 0) & (count == 1))
            if len(private) == 0:
                continue
            hit = out_scan[:, private].toarray()
            full = np.flatnonzero(hit.all(axis=1))
            near = (
                self.dist[np.ix_(outside, rest)].min(axis=1)
                if len(rest)
                else np.zeros(len(outside))
            )
            for j in full[np.argsort(near[full])[:8]]:
                moves.append((near[j], np.append(rest, outside[j])))  # swap
            part = np.flatnonzero(hit.any(axis=1) & ~hit.all(axis=1))
            part = part[np.argsort(near[part])[:10]]
            for a in range(len(part)):
                for b in range(a + 1, len(part)):
                    if (hit[part[a]] | hit[part[b]]).all():
                        est = near[part[a]] + near[part[b]] + self.options.scan_time_s
                        moves.append((est, np.append(rest, outside[[part[a], part[b]]])))
        moves.sort(key=lambda m: m[0])
        return [m for _, m in moves]


def improve_survey_time(
    problem: CoverProblem,
    start: NDArray[np.int64],
    options: SurveyTimeOptions,
    *,
    distance: DistanceFn,
    bound_s: float,
) -> SurveyTimeResult:
    """Local search from a feasible plan ``start`` (rows of ``problem``) on (0).

    Parameters
    ----------
    distance : callable
        Walking distances between rows of ``problem`` (see :data:`DistanceFn`).
    bound_s : float
        A proven lower bound (reported; the search stops early if it reaches it).

    Raises
    ------
    ParameterError
        ``start`` is not a feasible plan.
    """
    t0 = time.perf_counter()
    adj = overlap_adjacency(problem)
    start = np.unique(np.asarray(start, np.int64))
    if not is_feasible(problem, start, connectivity=options.connectivity, adj=adj):
        raise ParameterError("The starting plan of the survey-time search is not feasible.")
    pool = station_pool(problem, start)
    dist = np.asarray(distance(pool), float)
    search = _Search(problem, options, pool, dist, adj, t0 + options.time_limit_s)
    cur = np.searchsorted(pool, start).astype(np.int64)
    best, order, length = search.cost(cur)
    moves = 0
    improved = True
    while improved and time.perf_counter() < search.deadline and best > bound_s + 1e-6:
        improved = False
        for cand in search.neighbours(cur):
            if time.perf_counter() >= search.deadline:
                break
            if not search.feasible(cand):
                continue
            c, o, ln = search.cost(cand)
            if c < best - 1e-6:
                cur, best, order, length = cand, c, o, ln
                moves += 1
                improved = True
                break
    idx = np.argsort(pool[cur], kind="stable")
    chosen = pool[cur][idx]
    inv = np.empty(len(idx), np.int64)
    inv[idx] = np.arange(len(idx))
    status = "optimal" if best <= bound_s + 1e-6 else "feasible"
    return SurveyTimeResult(
        chosen, inv[order], length, best, min(bound_s, best), status, "local-search",
        time.perf_counter() - t0, moves,
    )  # fmt: skip
