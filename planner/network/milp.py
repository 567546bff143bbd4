"""Optimal standpoint network: fewest standpoints that scan every target wall, registrably.

Input is a :class:`~planner.network.problem.CoverProblem`; :func:`solve_network` returns a
:class:`NetworkResult`. The stages, all inside ``NetworkOptions.time_limit_s``:

1. connectivity analysis (:mod:`planner.network.connectivity`): exact test whether any connected
   cover exists; if not, return status ``infeasible`` with the unlinked wall groups and the
   largest ``min_overlap_m`` that links them (never a disconnected plan);
2. the greedy baseline (:func:`planner.network.greedy.greedy_cover`) on the original problem:
   the first plan, reported at once through ``on_progress``; a packing lower bound
   (:func:`planner.network.bounds.packing_bound`);
3. presolve (:mod:`planner.network.presolve`, exact: rules P1-P8; stops between rounds at the
   deadline, which is still exact);
3a. with connectivity, while the plan has at most ``KCOVER_MAX_K + 1`` standpoints, the exact
   search of :mod:`planner.network.kcover` for a connected cover of one fewer (together a
   share ``KCOVER_SHARE`` of the remaining time, at most ``KCOVER_MAX_S``): "found" is the new
   plan and it asks again, "none" proves the plan optimal and ends the call (the campus:
   0.05-0.1 s of search where SCIP took 2-10 s); ``NetworkOptions.exact_search=False`` skips
   it;
4. warm start (the smallest of :func:`planner.network.lns.heuristic_plans`; without their
   exchange moves when the LNS runs in a second process, which starts with them and is given
   every heuristic plan for its second chain); on problems that get the LNS (stage 5)
   before the MILP in the same process, a first short run of the MILP of stage 6 (the
   *probe*: ``PROBE_SHARE`` of the remaining time, at most ``PROBE_MAX_S``), which ends the
   call where it proves the optimum and else leaves its plan and dual bound; with
   connectivity, the lower bound of the plain cover
   (:func:`planner.network.bounds.cover_bound`), so ``bound`` is never below the plain-cover
   optimum (or its dual bound) once that solve has run; it is skipped when a feasible solution
   of that relaxation (:func:`planner.network.bounds.cover_upper`) is no larger than the bound
   already proven (the probe's, on large sites): it could not raise it;
5. with connectivity on large reduced problems (``LNS_MIN_CANDIDATES``), large-neighbourhood
   search around the incumbent (:func:`planner.network.lns.improve_by_lns`, each call opened by
   the weighted swap search of :mod:`planner.network.swaps`): with
   ``NetworkOptions.lns_process`` on a machine with two or more CPUs in a second process
   (:mod:`planner.network.lns_worker`, from two starts in turns:
   :func:`planner.network.lns.improve_from_two_starts`) started after the warm start and
   running beside the plain-cover bound and the MILP until the deadline (its plans are taken
   in every SCIP callback; a plan meeting the bound ends the MILP; there is no probe then,
   so the MILP gets all the time from the start instead of redoing a probe's root work),
   else before the MILP for a share ``LNS_SHARE`` of the remaining time;
6. the MILP below with SCIP through OR-Tools MathOpt (``SolverType.GSCIP``: its
   lazy-constraint callbacks work; HiGHS ignores them and CP-SAT refuses them) with what is
   left of the time limit (:mod:`planner.network.scip`; skipped when nothing is left);
7. an independent re-check of the plan (:func:`planner.network.check.check_solution`) from the
   problem's own matrices, never from solver variables.

Stopping: ``options.stop()`` (polled between stages and inside every SCIP callback) ends the
run with the best plan so far (status ``feasible`` unless proven optimal); Ctrl-C during the
SCIP solve stops SCIP at once and raises :class:`KeyboardInterrupt`.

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
complete components add (10) with the same construction.

(11) ``Σ_{s∈S} x_s >= 1``  for two anchors ``Q1, Q2`` and every ``S`` meeting every
     ``Q1``–``Q2`` path (``S`` may contain anchor nodes): both anchors hold a chosen node and a
     path of chosen nodes joins them. Unlike (9), the left side does not shrink with a
     fractional ``x_u``, so (11) cuts off LP points that spread ``x`` thinly along relay chains.

LP points (event ``MIP_NODE``) get (11) at the root, for the pairwise disjoint anchors
``Scan(t)`` of rare targets against a root anchor (``NetworkOptions.fractional_cuts="groups"``,
the default); ``"all"`` adds (9) and separates at tree nodes too. Both are separated exactly by
max-flow on the support graph (:mod:`planner.network.separation`; measured in the README's
method notes: (11) at the root raised the block's bound, (9) did not).

*Excess length* (``NetworkOptions.excess_cut``: always in the plain-cover bound and as an
instant bound; by default also in both connected models and the LNS steps once the plan has
more than ``EXCESS_MODEL_MIN_K`` standpoints, always with ``"model"``, never with ``"bound"``). With
``s_i`` the wall length candidate ``i`` scans (every wall), ``W`` the length of the target
pieces (plus other pieces every solution scans) and ``L'`` the smallest shared length of an
edge (``= min_overlap_m`` for exact overlaps):

(12) ``Σ_{p∈V} (s_p − L') x_p >= W − L'``

A connected chosen set of ``k`` nodes has a spanning tree of ``k − 1`` edges sharing ``>= L'``
each, and the tree edges between the candidates that scan one wall point form a forest, so the
doubly scanned length ``Σ s_p − |∪ V_p|`` is at least ``(k − 1) L'``; ``|∪ V_p| >= W``. Full
proof, and why it holds on the reduced problem, in :mod:`planner.network.bounds`.

Reported bounds: ``bound`` is the largest of the forced count, the packing bound, the instant
bound of (12) alone, the plain cover's bound and SCIP's dual bound rounded up (the objective is
an integer),
``gap = (objective − bound) / objective``; status ``optimal`` iff ``gap == 0``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from planner.errors import ParameterError, SolverError
from planner.network.bounds import (
    cover_bound,
    cover_upper,
    excess_bound,
    excess_row,
    packing_bound,
)
from planner.network.check import check_solution, connected_rows
from planner.network.connectivity import (
    ConnectivityReport,
    analyse_connectivity,
    max_connectable_overlap,
    overlap_adjacency,
    target_matrix,
)
from planner.network.greedy import greedy_cover
from planner.network.kcover import connected_cover_at_most
from planner.network.lns import LnsSettings, heuristic_plans, improve_by_lns, smallest
from planner.network.lns_worker import LnsWorker, can_run_beside
from planner.network.lp import build_cuts_model, build_flow_model
from planner.network.options import (
    CONNECTIVITY_MODELS,
    DEFAULT_CONNECTIVITY_MODEL,
    EXCESS_CUTS,
    EXCESS_MODEL_MIN_K,
    PROGRESS_EVERY_S,
    NetworkOptions,
    NetworkProgress,
    NetworkResult,
)
from planner.network.presolve import Presolved, presolve
from planner.network.problem import CoverProblem
from planner.network.scip import MilpSettings, deadline_left, solve_milp

__all__ = [
    "CONNECTIVITY_MODELS",
    "DEFAULT_CONNECTIVITY_MODEL",
    "EXCESS_CUTS",
    "NetworkOptions",
    "NetworkProgress",
    "NetworkResult",
    "check_solution",
    "solve_network",
]

#: Share of the remaining time the plain-cover bound may use (it is usually done in far less).
COVER_BOUND_SHARE = 0.2
#: The plain-cover bound stops once its rounded-up dual bound has not risen for this long, s.
COVER_BOUND_STALL_S = 5.0
#: Share of the remaining time given to the large-neighbourhood search before the MILP.
LNS_SHARE = 0.35
#: The LNS runs only on reduced problems with at least this many candidates (smaller ones are
#: solved faster by the MILP directly; the campus, 1023 after presolve, is proven by the probe).
LNS_MIN_CANDIDATES = 1000
#: On problems that get the LNS, a first MILP run ("probe") of this share of the remaining time,
#: at most ``PROBE_MAX_S`` seconds, comes before the plain-cover bound and the LNS: where the
#: MILP proves the optimum quickly (the campus: 1023 reduced candidates, proven in ~2 s) nothing
#: else runs; elsewhere its dual bound and plan are kept and the stages go on.
PROBE_SHARE = 0.25
#: Longest probe, seconds. With the LNS in a second process there is no probe: nothing waits
#: for the LNS then, and a probe's root work would be redone by the MILP after it (campus at
#: 45 m: proven in 15-20 s with a 5 s probe, 10-13 s without).
PROBE_MAX_S = 10.0
#: Longest wait past the deadline for the LNS process to end its step and send its summary.
FINISH_GRACE_S = 0.2
#: Below this many seconds left, a SCIP stage is skipped rather than started.
MIN_STAGE_S = 0.05
#: The exact small-k search (stage 3a, :mod:`planner.network.kcover`) asks for a connected
#: cover of at most ``KCOVER_MAX_K`` standpoints at most (it is exponential in k), ...
KCOVER_MAX_K = 8
#: ... with this share of the remaining time, at most ``KCOVER_MAX_S`` seconds for all its
#: calls (the campus at 20-50 m: 0.05-0.1 s of search each, where SCIP's proof took 2-10 s).
KCOVER_SHARE = 0.25
KCOVER_MAX_S = 3.0

# --------------------------------------------------------------------------------------------
# State of one call
# --------------------------------------------------------------------------------------------


class _Run:
    """Incumbent, bound and reporting of one :func:`solve_network` call (private, mutable)."""

    def __init__(self, problem: CoverProblem, options: NetworkOptions, t0: float) -> None:
        self.problem = problem
        self.o = options
        self.t0 = t0
        self.deadline = t0 + options.time_limit_s
        self.conn = options.connectivity
        self.incumbent: NDArray[np.int64] | None = None
        self.bound = 0.0
        self.by = "none"
        self.presolved: Presolved | None = None
        self.size: dict = {}
        self.greedy_count: int | None = None
        self.stopped = False
        self.lstar: float | None = None
        self._last_report = -math.inf
        self.beside: Callable[[], None] | None = None  # drains the LNS process's plans

    # -- time and stopping
    def left(self) -> float:
        return deadline_left(self.deadline)

    def should_stop(self) -> bool:
        if self.beside is not None:
            self.beside()
        if not self.stopped and self.o.stop is not None and self.o.stop():
            self.stopped = True
        return self.stopped

    def stage_should_stop(self) -> bool:
        """For a SCIP stage: a stop, the deadline passed (SCIP's own time limit can overrun
        it by a callback's separation), or a plan from the LNS process that meets the bound."""
        return self.should_stop() or self.left() <= 0 or (self.beside is not None and self.proven())

    def ub(self) -> int:
        """Size of the incumbent (an upper bound on the optimum)."""
        if self.incumbent is None:
            raise SolverError("internal error: no plan before the MILP stages.")
        return len(self.incumbent)

    def proven(self) -> bool:
        return self.incumbent is not None and len(self.incumbent) <= self.bound

    def over(self) -> bool:
        """Nothing more to do: proven, out of time, or asked to stop."""
        return self.proven() or self.left() <= MIN_STAGE_S or self.should_stop()

    # -- reporting
    def say(self, message: str, fraction: float | None = None) -> None:
        if self.o.progress is not None:
            self.o.progress(message, fraction)

    def _report(self, stage: str, chosen: NDArray[np.int64] | None) -> None:
        if self.o.on_progress is None:
            return
        obj = None if self.incumbent is None else len(self.incumbent)
        bound = self.bound if obj is None else min(self.bound, obj)
        gap = None if not obj else (obj - bound) / obj
        now = time.perf_counter()
        self._last_report = now
        xy = None if chosen is None else self.problem.xy[chosen].copy()
        self.o.on_progress(NetworkProgress(stage, now - self.t0, obj, bound, gap, chosen, xy))

    def offer(self, rows: NDArray[np.int64], by: str, stage: str) -> bool:
        """Take ``rows`` as the incumbent if it is smaller and passes the independent check."""
        rows = np.sort(np.asarray(rows, np.int64))
        if self.incumbent is not None and len(rows) >= len(self.incumbent):
            return False
        if check_solution(self.problem, rows, connectivity=self.conn):
            return False
        self.incumbent, self.by = rows, by
        self.size.setdefault("first_plan_s", round(time.perf_counter() - self.t0, 3))
        self._report(stage, rows.copy())
        return True

    def raise_bound(self, bound: float, stage: str, *, throttle: bool = False) -> None:
        if not bound > self.bound:
            return
        self.bound = float(bound)
        if not throttle or time.perf_counter() - self._last_report >= PROGRESS_EVERY_S:
            self._report(stage, None)

    def local(self, pre: Presolved) -> NDArray[np.int64] | None:
        """The incumbent in the reduced problem's indices (``None`` if it uses dropped rows)."""
        if self.incumbent is None:
            return None
        pos = np.full(self.problem.n_candidates, -1, np.int64)
        pos[pre.rows] = np.arange(pre.n_candidates)
        hint = pos[self.incumbent]
        return None if np.any(hint < 0) else hint

    def finish(self) -> NetworkResult:
        chosen = self.incumbent if self.incumbent is not None else np.zeros(0, np.int64)
        errs = check_solution(self.problem, chosen, connectivity=self.conn)
        if errs or self.incumbent is None:
            raise SolverError(
                "internal error: the plan fails the independent check: " + " ".join(errs)
            )
        obj = len(chosen)
        bound = float(min(self.bound, obj))
        gap = 0.0 if obj == 0 else (obj - bound) / obj
        status = "optimal" if gap == 0 else "feasible"
        why = "stopped on request" if self.stopped else "time limit reached"
        msg = (
            f"{obj} standpoints, proven optimal."
            if status == "optimal"
            else f"{obj} standpoints found; {why}: at least {bound:g} are needed "
            f"(gap {100 * gap:.1f} %)."
        )
        self.bound = bound
        self._report("done", None)
        self.say("done", 1.0)
        return NetworkResult(
            chosen=chosen,
            status=status,
            objective=obj,
            bound=bound,
            gap=gap,
            seconds=time.perf_counter() - self.t0,
            greedy_count=self.greedy_count,
            model_size=self.size,
            max_connectable_overlap_m=self.lstar,
            message=msg,
            connectivity_model=self.o.connectivity_model if self.conn else None,
            solved_by=self.by,
            presolved=self.presolved,
        )


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def _validate_problem(problem: CoverProblem) -> tuple[sp.csr_matrix, sp.csc_matrix]:
    """Check the problem; returns its target matrix in CSR and CSC form (built once here)."""
    if not isinstance(problem, CoverProblem):
        raise ParameterError(f"solve_network needs a CoverProblem, got {type(problem).__name__}.")
    n = problem.n_candidates
    if len(problem.pinned) and (problem.pinned.min() < 0 or problem.pinned.max() >= n):
        raise ParameterError(f"pinned rows must lie in 0..{n - 1}.")
    cover = target_matrix(problem)
    scanners = cover.tocsc()
    if len(problem.targets):
        counts = np.diff(scanners.indptr)
        if np.any(counts == 0):
            bad = problem.targets[counts == 0]
            raise ParameterError(
                f"{len(bad)} target pieces (e.g. {bad[:5].tolist()}) have no candidate that "
                "scans them; targets must be observable pieces (rebuild the CoverProblem with "
                "planner.coverage.pieces, which reports unobservable walls separately)."
            )
    return cover, scanners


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


def _infeasible(
    problem: CoverProblem, options: NetworkOptions, report: ConnectivityReport, t0: float
) -> NetworkResult:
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
        max_connectable_overlap_m=report.max_connectable_overlap_m,
        unlinked=report.unlinked,
        message=report.message,
        connectivity_model=options.connectivity_model,
        solved_by="none",
    )


def _trivial(run: _Run, pre: Presolved) -> None:
    """Bounds from forced rows; the plans that need no search (forced only, one row)."""
    q = pre.cover.shape[1]
    run.raise_bound(max(int(pre.forced.sum()), 1 if q else 0), "presolve")
    forced_rows = pre.rows[pre.forced]
    if q == 0 and (not run.conn or connected_rows(run.problem, forced_rows)):
        run.offer(forced_rows, "heuristic", "presolve")
        return
    single = _single_solution(pre)
    if single is not None:
        run.offer(pre.rows[[single]], "heuristic", "presolve")


def _kcover_stage(run: _Run, pre: Presolved) -> None:
    """Stage 3a: while the plan is small, ask the exact search for one standpoint fewer (all
    its calls together within ``KCOVER_SHARE`` of the time left, at most ``KCOVER_MAX_S``)."""
    end = time.perf_counter() + min(KCOVER_MAX_S, run.left() * KCOVER_SHARE)
    while not run.over():
        k = run.ub() - 1
        limit = end - time.perf_counter()
        if k > KCOVER_MAX_K or k < run.bound or limit <= MIN_STAGE_S:
            return
        run.say(f"exact search for a network of {k} standpoints (up to {limit:.1f} s)")
        # the user's stop() is polled from the search's watcher thread; run.over() re-polls it
        out = connected_cover_at_most(pre, k, time_limit_s=limit, should_stop=run.o.stop)
        run.size["kcover_nodes"] = run.size.get("kcover_nodes", 0) + out.nodes
        if out.status == "none":
            run.raise_bound(k + 1, "exact search")
            if run.by in ("heuristic", "lns"):
                run.by = "exact search"  # it proved the heuristic's plan optimal
            return
        if out.status != "found" or not run.offer(
            pre.rows[out.chosen], "exact search", "exact search"
        ):
            return


def _cover_bound_stage(run: _Run, pre: Presolved, hint: NDArray[np.int64]) -> None:
    upper = cover_upper(pre)
    run.size["cover_upper"] = upper
    if upper <= run.bound:  # the relaxation's optimum is <= upper: SCIP cannot raise the bound
        run.say(f"plain-cover bound skipped (a plain cover of {upper} is known)")
        return
    ub = run.ub()
    limit = run.left() * COVER_BOUND_SHARE
    run.say(f"lower bound from the plain cover (up to {limit:.1f} s)")
    bound, plain = cover_bound(
        pre,
        ub,
        hint,
        time_limit_s=limit,
        seed=run.o.seed,
        should_stop=run.stage_should_stop,
        stall_s=COVER_BOUND_STALL_S,
    )
    run.size["cover_bound"] = None if math.isinf(bound) else int(bound)
    run.raise_bound(bound, "cover bound")
    if plain is not None:  # an optimal plain cover that happens to be connected is optimal
        run.offer(pre.rows[plain], "cover", "cover bound")


def _lns_stage(run: _Run, pre: Presolved, start: NDArray[np.int64], neighbour_rows: bool) -> None:
    budget = run.left() * LNS_SHARE
    run.say(f"large-neighbourhood search (up to {budget:.1f} s)")

    def improved(chosen: NDArray[np.int64]) -> None:
        run.offer(pre.rows[chosen], "lns", "lns")

    res = improve_by_lns(
        pre,
        run.problem.xy[pre.rows],
        start,
        LnsSettings(
            deadline=time.perf_counter() + budget,
            seed=run.o.seed,
            neighbour_rows=neighbour_rows,
            should_stop=lambda: run.should_stop() or run.proven(),
            on_improve=improved,
        ),
    )
    run.size.update(lns_steps=res.steps, lns_improvements=res.improvements)


def _milp_stage(
    run: _Run,
    pre: Presolved,
    hint: NDArray[np.int64],
    neighbour_rows: bool,
    *,
    limit_s: float | None = None,
    stage: str = "solve",
) -> None:
    """Stage 6 (or, with ``limit_s``, the probe before stage 4): SCIP on the model of ``pre``."""
    model = run.o.connectivity_model if run.conn else "cover"
    limit = run.left() if limit_s is None else min(limit_s, run.left())
    if limit <= MIN_STAGE_S:
        return
    t = time.perf_counter()
    q = pre.cover.shape[1]
    ub = run.ub()
    run.say(f"building the {model} model ({pre.n_candidates} candidates, {q} pieces)")
    builder = build_flow_model if run.conn and model == "flow" else build_cuts_model
    built = builder(pre, ub, hint)
    run.size.update(variables=built.n_vars, constraints=built.n_cons)
    limit = min(limit - (time.perf_counter() - t), run.left())  # the build took its share
    if limit <= MIN_STAGE_S:
        return

    def event(chosen: NDArray[np.int64] | None, _primal: float, dual: float) -> None:
        if chosen is not None:
            run.offer(pre.rows[chosen], model, stage)
        if math.isfinite(dual):
            run.raise_bound(math.ceil(dual - 1e-6), stage, throttle=True)

    what = "solving with SCIP" if stage == "solve" else "a first short MILP run (probe)"
    run.say(f"{what} (time limit {limit:.1f} s)")
    out = solve_milp(
        pre,
        built,
        MilpSettings(
            time_limit_s=limit,
            seed=run.o.seed,
            separator_cuts=run.conn and model == "cuts",
            neighbour_rows=neighbour_rows,
            fractional_cuts=run.o.fractional_cuts,
            should_stop=run.stage_should_stop,
            on_event=event,
        ),
    )
    for key, count in out.counters.items():  # summed over the probe and the solve
        run.size[key] = run.size.get(key, 0) + count
    if out.chosen is not None:
        run.offer(pre.rows[out.chosen], model, stage)
    if math.isfinite(out.dual_bound):
        run.raise_bound(math.ceil(out.dual_bound - 1e-6), stage)
    if out.optimal and out.chosen is not None:
        run.raise_bound(len(out.chosen), stage)
    if stage == "probe":
        run.size.update(
            probe_s=round(time.perf_counter() - t, 3),
            probe_bound=math.ceil(out.dual_bound - 1e-6) if math.isfinite(out.dual_bound) else None,
        )
    if run.by in ("heuristic", "lns") and run.proven():
        run.by = model  # the MILP proved the heuristic's plan optimal


def _solve_reduced(run: _Run, pre: Presolved) -> None:
    """Stages 3a-6 of the module docstring on the reduced problem."""
    _trivial(run, pre)
    if run.conn and run.o.exact_search and not run.over():
        _kcover_stage(run, pre)
    if run.over():
        return
    if run.conn and run.o.excess_cut != "none":  # built only now: stage 3a may prove it first
        pre = _with_excess(run, run.problem, pre)
    neighbour_rows = run.conn and _single_solution(pre) is None  # (5) valid: no 1-node plan
    large = run.conn and run.o.lns and pre.n_candidates >= LNS_MIN_CANDIDATES
    two_cpus = large and run.o.lns_process and can_run_beside()
    run.say("warm start")
    # the LNS process starts with the exchange moves: the MILP need not wait for them here
    plans = heuristic_plans(
        pre, connectivity=run.conn, deadline=run.deadline, exchanges=not two_cpus
    )
    local = smallest(plans)
    if local is not None:
        run.offer(pre.rows[local], "heuristic", "warm start")
    hint = run.local(pre)
    if hint is None:  # the incumbent uses rows presolve dropped: start from the warm start
        hint = local if local is not None and len(local) <= run.ub() else None
    start = np.zeros(0, np.int64) if hint is None else hint
    # (12) in the MILP and the LNS only for large plans (excess_cut="auto") or when asked
    in_model = pre.excess is not None and _excess_in_model(run)
    run.size["excess_in_model"] = in_model
    lean = pre if in_model else dataclasses.replace(pre, excess=None)
    lns = large and len(start) > 0
    beside = two_cpus and lns
    if lns and not beside and not run.over():
        # probe: the MILP may prove the optimum before the plain-cover bound and the LNS
        probe = min(PROBE_MAX_S, run.left() * PROBE_SHARE)
        _milp_stage(run, lean, start, neighbour_rows, limit_s=probe, stage="probe")
        start = _or(run.local(pre), start)
    worker = None
    if beside and not run.over():
        worker = _start_lns_process(run, lean, start, neighbour_rows, plans)
    try:
        if run.conn and not run.over():
            _cover_bound_stage(run, pre, start)  # with (12) unless excess_cut="none"
        if lns and worker is None and not run.over():
            _lns_stage(run, lean, start, neighbour_rows)
            start = _or(run.local(pre), start)
        if not run.over():
            _milp_stage(run, lean, start, neighbour_rows)
    except BaseException:  # Ctrl-C or an error: end the child at once, keep nothing of it
        if worker is not None:
            run.beside = None
            worker.finish(wait_s=0.0)
        raise
    if worker is not None:
        _finish_lns_process(run, lean, worker)


def _excess_in_model(run: _Run) -> bool:
    """Whether the connected MILP and the LNS steps carry the excess-length row (12)."""
    mode = run.o.excess_cut
    return mode == "model" or (mode == "auto" and run.ub() > EXCESS_MODEL_MIN_K)


def _start_lns_process(
    run: _Run,
    pre: Presolved,
    start: NDArray[np.int64],
    neighbour_rows: bool,
    heuristics: list[NDArray[np.int64]],
) -> LnsWorker:
    """Stage 5 beside stages 4 and 6: the LNS in a second process for all the time left."""
    run.say(f"large-neighbourhood search in a second process (up to {run.left():.1f} s)")
    worker = LnsWorker(
        pre,
        run.problem.xy[pre.rows],
        start,
        seconds=run.left(),
        seed=run.o.seed,
        neighbour_rows=neighbour_rows,
        heuristics=heuristics,  # the child's second chain starts from them, no greedy again
    )

    def take() -> None:
        for plan in worker.poll():
            run.offer(pre.rows[plan], "lns", "lns")

    run.beside = take
    return worker


def _finish_lns_process(run: _Run, pre: Presolved, worker: LnsWorker) -> None:
    run.beside = None
    # proven: its plans cannot help; else it may end its step, but past the deadline only for
    # FINISH_GRACE_S (its plans were sent as found; only its step counts can be lost)
    grace = 0.0 if run.proven() else max(run.left(), FINISH_GRACE_S)
    plans, summary = worker.finish(wait_s=grace)
    for plan in plans:
        run.offer(pre.rows[plan], "lns", "lns")
    run.size.update(
        lns_process=True, lns_steps=summary.steps, lns_improvements=summary.improvements
    )


def _or(a: NDArray[np.int64] | None, b: NDArray[np.int64]) -> NDArray[np.int64]:
    return b if a is None else a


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
    KeyboardInterrupt
        Ctrl-C (during the SCIP solve: after SCIP stopped; nothing is returned).
    """
    t0 = time.perf_counter()
    if not isinstance(options, NetworkOptions):
        raise ParameterError("options must be a NetworkOptions.")
    cover, scanners = _validate_problem(problem)  # built once: seconds each on large sites
    run = _Run(problem, options, t0)
    lstar = None
    allowed = None
    report = None
    adjacency = None
    if run.conn:
        run.say("checking that a registrable network exists")
        adjacency = overlap_adjacency(problem)
        # lstar after the first plan
        report = analyse_connectivity(problem, with_lstar=False, cover=cover, adjacency=adjacency)
        if not report.feasible:
            run.say("done: connectivity is infeasible", 1.0)
            return _infeasible(problem, options, report, t0)
        allowed = np.isin(report.component, report.feasible_components)
    run.say("greedy baseline")
    greedy = greedy_cover(
        problem,
        connectivity=run.conn,
        report=report,
        cover=cover,
        adjacency=adjacency,
        scanners=scanners,
    )
    run.greedy_count = len(greedy)
    run.offer(greedy, "heuristic", "greedy")
    run.size.update(
        candidates_before=problem.n_candidates,
        pieces_before=len(problem.targets),
        packing_bound=_packing(problem, scanners),
    )
    run.raise_bound(run.size["packing_bound"], "greedy")
    del adjacency, scanners
    if run.conn:
        lstar = max_connectable_overlap(problem, cover=cover, feasible_at_m=problem.min_overlap_m)
    del cover
    if not run.over():
        run.say(f"presolve (greedy: {len(greedy)} standpoints)")
        pre = presolve(
            problem,
            connectivity=run.conn,
            enabled=options.presolve,
            allowed=allowed,
            deadline=run.deadline,
        )
        run.size.update(pre.stats)
        run.presolved = pre if options.keep_presolved else None
        _solve_reduced(run, pre)
    run.lstar = lstar
    return run.finish()


def _with_excess(run: _Run, problem: CoverProblem, pre: Presolved) -> Presolved:
    """``pre`` carrying the excess-length row (12); its instant bound raises ``bound``."""
    row = excess_row(problem, pre)
    run.size["excess_bound"] = excess_bound(row, pre.forced)
    run.raise_bound(run.size["excess_bound"], "presolve")
    return dataclasses.replace(pre, excess=row)


def _packing(problem: CoverProblem, scanners: sp.csc_matrix) -> int:
    forced = np.zeros(problem.n_candidates, bool)
    forced[problem.pinned] = True
    return packing_bound(scanners, forced)
