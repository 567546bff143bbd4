"""Solving the models of :mod:`planner.network.lp` with SCIP (OR-Tools MathOpt, GSCIP).

The callback :class:`_Separator` adds the lazy rows and cuts of the formulation (numbers as in
:mod:`planner.network.milp`): cover rows (2) on integer and LP points, neighbour rows (5),
separator cuts (9)/(10) on integer points (components of the chosen set) and, on LP points by
max-flow, (11) (:func:`planner.network.separation.separate_groups`, at the root) and optionally (9)
(:func:`planner.network.separation.separate_fractional`, also at tree nodes). It also
reports accepted incumbents and the dual bound (``on_event``) and stops the solve when
``should_stop()`` says so.

Ctrl-C: SCIP's own handler is switched off (``misc/catchctrlc``); while SCIP runs in the main
thread a SIGINT handler requests termination (the next callback, or MathOpt's interrupter,
stops SCIP) and :func:`solve_milp` then raises :class:`KeyboardInterrupt`, so the first Ctrl-C
stops at once and nothing after the solve runs.
"""

from __future__ import annotations

import ctypes
import datetime
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from ortools.math_opt import callback_pb2
from ortools.math_opt.python import mathopt
from ortools.math_opt.solvers.gscip import gscip_pb2
from ortools.util.python.solve_interrupter import SolveInterrupter

from planner.errors import SolverError
from planner.network.greedy import is_connected
from planner.network.lp import BuiltModel
from planner.network.presolve import Presolved
from planner.network.separation import (
    SeparationGraph,
    separate_fractional,
    separate_groups,
    separate_integer,
    terminal_groups,
)

#: Violation an LP cover/neighbour row must have to be added.
MIN_VIOLATION = 0.05
#: At most this many cuts per callback call.
MAX_CUTS_PER_CALL = 400
#: At most this many lazy cover rows per callback call.
MAX_ROWS_PER_CALL = 100
#: Fractional separator cuts: at most this many LP rounds per node (the root gets all).
FRACTIONAL_ROUNDS_PER_NODE = 3

_EMPTY = np.zeros(0, np.int64)

#: ``on_event(chosen_local_or_None, primal_bound, dual_bound)`` from inside the solve.
EventFn = Callable[[NDArray[np.int64] | None, float, float], None]


@dataclass(frozen=True, slots=True, kw_only=True)
class MilpSettings:
    """How :func:`solve_milp` runs (all keyword-only).

    Attributes
    ----------
    time_limit_s : float
        SCIP's time limit, seconds (> 0; the caller skips the solve when no time is left).
    seed : int
        SCIP's random seed.
    separator_cuts : bool
        Separate (9)/(10) on integer points (connectivity with the cut model).
    neighbour_rows : bool
        Separate (5).
    fractional_cuts : str
        LP-point separation by max-flow: ``"none"``, ``"groups"`` ((11) at the root LP) or
        ``"all"`` ((11) and (9), at the root and a few rounds per tree node).
    should_stop : callable, optional
        Polled in every callback; ``True`` ends the solve (best solution kept).
    on_event : callable, optional
        See :data:`EventFn`.
    """

    time_limit_s: float
    seed: int = 0
    separator_cuts: bool = False
    neighbour_rows: bool = False
    fractional_cuts: str = "none"
    should_stop: Callable[[], bool] | None = None
    on_event: EventFn | None = None


@dataclass(frozen=True, slots=True, eq=False)
class MilpOutcome:
    """What a SCIP run gave.

    Attributes
    ----------
    chosen : ndarray (int64) or None
        Best solution found (local candidate indices), ``None`` if none.
    dual_bound : float
        SCIP's dual bound (``-inf`` if none).
    optimal : bool
        SCIP proved ``chosen`` optimal.
    stopped : bool
        Ended by ``should_stop``.
    counters : dict
        ``lazy_rows``, ``lazy_cuts``, ``user_cuts``, ``fractional_cuts``, ``callbacks``.
    """

    chosen: NDArray[np.int64] | None
    dual_bound: float
    optimal: bool
    stopped: bool
    counters: dict[str, int]


class _Rows(mathopt.CallbackResult):
    """A callback result whose rows are kept as index arrays and written straight to the proto.

    MathOpt's ``add_lazy_constraint``/``add_user_cut`` build each row as a Python linear
    expression and normalise it term by term: on the campus at 45 m that took 7 of the 16 s of
    a SCIP solve (1821 rows of ~500 terms: the neighbour rows (5) and cover rows (2) are dense).
    Here a row is two index arrays, summed and sorted with numpy, and :meth:`to_proto` (what
    MathOpt calls on the result) appends them to the
    ``CallbackResultProto`` it builds for the other fields; the rows are the same
    (``tests/test_network_scip.py`` compares both protos).
    """

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[NDArray[np.int64], NDArray[np.float64], float, float, bool]] = []

    def add_row(
        self,
        ids: NDArray[np.int64],
        plus: NDArray[np.integer],
        minus: NDArray[np.integer],
        bounds: tuple[float, float],
        *,
        lazy: bool,
    ) -> None:
        """``lb <= Σ_{i∈plus} x_i − Σ_{i∈minus} x_i <= ub`` with ``x_i`` the variable of id
        ``ids[i]`` (repeated indices add up, zero coefficients are dropped)."""
        var = np.concatenate((ids[np.asarray(plus, np.int64)], ids[np.asarray(minus, np.int64)]))
        coef = np.concatenate((np.ones(len(plus)), -np.ones(len(minus))))
        uniq, inv = np.unique(var, return_inverse=True)  # sorted ids, as the proto needs
        vals = np.bincount(inv, weights=coef, minlength=len(uniq))
        keep = vals != 0
        self.rows.append((uniq[keep], vals[keep], bounds[0], bounds[1], lazy))

    def to_proto(self) -> callback_pb2.CallbackResultProto:
        proto = super().to_proto()
        for var, vals, lb, ub, lazy in self.rows:
            cut = proto.cuts.add()
            cut.is_lazy = lazy
            cut.lower_bound = lb
            cut.upper_bound = ub
            cut.linear_expression.ids.extend(var.tolist())
            cut.linear_expression.values.extend(vals.tolist())
        return proto


class _Separator:
    """The callback: lazy cover rows (2), neighbour rows (5) and separator cuts (9)/(10)."""

    def __init__(self, pre: Presolved, built: BuiltModel, settings: MilpSettings):
        self.x = built.x
        self.ids = np.fromiter((v.id for v in built.x), np.int64, len(built.x))
        self.scanners = pre.cover.T.tocsr()  # (q, m)
        self.size = np.diff(self.scanners.indptr)
        self.s = settings
        self.deadline = time.perf_counter() + settings.time_limit_s  # SCIP's, for the max-flows
        adj = pre.adjacency
        use_graph = settings.separator_cuts or settings.neighbour_rows
        self.graph = (
            SeparationGraph.of(adj, pre.cover, pre.forced)
            if adj is not None and use_graph
            else None
        )
        self.counters = dict.fromkeys(
            ("lazy_rows", "lazy_cuts", "user_cuts", "fractional_cuts", "callbacks"), 0
        )
        self.groups = (
            terminal_groups(self.graph)
            if self.graph is not None
            and settings.fractional_cuts != "none"
            and settings.separator_cuts
            else []
        )
        self.rounds: dict[int, int] = {}
        self.stopped = False
        self.interrupted = False

    def _stop_now(self) -> bool:
        if self.interrupted:
            return True
        if self.s.should_stop is not None and self.s.should_stop():
            self.stopped = True
        return self.stopped

    def __call__(self, data: mathopt.CallbackData) -> mathopt.CallbackResult:
        result = _Rows()
        self.counters["callbacks"] += 1
        integral = data.event == mathopt.Event.MIP_SOLUTION
        if self._stop_now():
            result.terminate = True
            if not integral:  # a candidate solution is still rejected if it violates a row
                return result
        if data.solution is None:
            return result
        vals = np.fromiter((data.solution.get(v, 0.0) for v in self.x), float, len(self.x))
        added = self._separate(vals, integral, data, result)
        if self.s.on_event is not None:
            stats = data.mip_stats
            chosen = np.flatnonzero(vals > 0.5) if integral and not added else None
            self.s.on_event(chosen, stats.primal_bound, stats.dual_bound)
        return result

    def valid(self, chosen: NDArray[np.int64]) -> bool:
        """Whether ``chosen`` (local indices) meets every row (2) and, in the cut model, is
        connected: a solve stopped inside a callback may end on a candidate solution whose
        lazy rows were never added."""
        x = np.zeros(len(self.x))
        x[chosen] = 1.0
        if np.any(self.scanners @ x < 0.5):
            return False
        if self.graph is None or not self.s.separator_cuts:
            return True  # no connectivity, or the flow model's own rows hold it
        return is_connected(self.graph.adj, chosen)

    def _add(
        self,
        result: _Rows,
        plus: NDArray[np.integer],
        minus: NDArray[np.integer],
        bounds: tuple[float, float],
        integral: bool,
        kind: str,
    ) -> None:
        """Add ``lb <= Σ_plus x − Σ_minus x <= ub`` as a lazy row (integral) or a user cut."""
        result.add_row(self.ids, plus, minus, bounds, lazy=integral)
        if integral:
            self.counters["lazy_rows" if kind == "row" else "lazy_cuts"] += 1
        else:
            self.counters["fractional_cuts" if kind == "frac" else "user_cuts"] += 1

    def _separate(self, vals, integral: bool, data, result) -> int:
        """Add the violated rows/cuts; returns how many."""
        n0 = sum(self.counters[k] for k in ("lazy_rows", "lazy_cuts", "user_cuts"))
        # (2) cover rows: uncovered (integral) / violated (fractional), rarest first.
        lhs = self.scanners @ vals
        viol = np.flatnonzero(lhs < (0.5 if integral else 1.0 - MIN_VIOLATION))
        viol = viol[np.lexsort((self.size[viol], lhs[viol]))][:MAX_ROWS_PER_CALL]
        sc = self.scanners
        for t in viol:
            plus = sc.indices[sc.indptr[t] : sc.indptr[t + 1]]
            self._add(result, plus, _EMPTY, (1.0, math.inf), integral, "row")
        g = self.graph
        if g is not None and self.s.neighbour_rows:  # (5) every standpoint needs a neighbour
            nb_sum = g.adj @ vals
            bad = np.flatnonzero(vals - nb_sum > (0.5 if integral else MIN_VIOLATION))
            bad = bad[np.argsort(nb_sum[bad] - vals[bad], kind="stable")][:MAX_CUTS_PER_CALL]
            for u in bad:
                nb = g.adj.indices[g.adj.indptr[u] : g.adj.indptr[u + 1]]
                self._add(result, np.array([u]), nb, (-math.inf, 0.0), integral, "cut")
        if g is not None and self.s.separator_cuts:
            if integral:  # (9)/(10) on the components of the chosen set
                for cut in separate_integer(g, vals > 0.5):
                    bounds = (-math.inf, float(cut.rhs))
                    self._add(result, cut.plus, cut.sep, bounds, True, "cut")
            elif self.s.fractional_cuts != "none" and self._fractional_round(data):
                cuts = separate_groups(g, vals, self.groups, deadline=self.deadline)
                if self.s.fractional_cuts == "all":
                    cuts += separate_fractional(g, vals)
                for cut in cuts[:MAX_CUTS_PER_CALL]:
                    bounds = (-math.inf, float(cut.rhs))
                    self._add(result, cut.plus, cut.sep, bounds, False, "frac")
        n1 = sum(self.counters[k] for k in ("lazy_rows", "lazy_cuts", "user_cuts"))
        return n1 - n0

    def _fractional_round(self, data: mathopt.CallbackData) -> bool:
        """Max-flow separation at the root always; with "all" a few rounds per tree node."""
        node = int(data.mip_stats.explored_nodes)
        if node == 0:
            return True
        if self.s.fractional_cuts != "all":
            return False
        self.rounds[node] = self.rounds.get(node, 0) + 1
        return self.rounds[node] <= FRACTIONAL_ROUNDS_PER_NODE


@contextmanager
def _sigint_stops(sep: _Separator, interrupter: SolveInterrupter) -> Iterator[None]:
    """While SCIP runs in the main thread, Ctrl-C asks it to stop (then re-raised)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(_signum, _frame) -> None:
        sep.interrupted = True
        interrupter.interrupt()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def solve_milp(pre: Presolved, built: BuiltModel, settings: MilpSettings) -> MilpOutcome:
    """Run SCIP on ``built`` (a model of ``pre``) with the callback; see the module docstring.

    Raises
    ------
    SolverError
        The backend failed, or stopped for a reason other than optimality or a limit.
    KeyboardInterrupt
        Ctrl-C during the solve (after SCIP has stopped).
    """
    release_freed_heap()
    params = mathopt.SolveParameters(
        time_limit=datetime.timedelta(seconds=settings.time_limit_s),
        random_seed=settings.seed,
        absolute_gap_tolerance=0.999,  # integer objective: a gap below 1 proves optimality
        relative_gap_tolerance=0.0,
        gscip=gscip_pb2.GScipParameters(bool_params={"misc/catchctrlc": False}),
    )
    model_params = mathopt.ModelSolveParameters(
        solution_hints=[mathopt.SolutionHint(variable_values=built.hint)] if built.hint else []
    )
    sep = _Separator(pre, built, settings)
    registration = mathopt.CallbackRegistration(
        events={mathopt.Event.MIP_SOLUTION, mathopt.Event.MIP_NODE},
        add_lazy_constraints=True,
        add_cuts=True,
    )
    interrupter = SolveInterrupter()
    try:
        with _sigint_stops(sep, interrupter):
            result = mathopt.solve(
                built.model,
                mathopt.SolverType.GSCIP,
                params=params,
                model_params=model_params,
                callback_reg=registration,
                cb=sep,
                interrupter=interrupter,
            )
    except Exception as exc:  # re-raised as SolverError with the real cause
        cause = exc.__context__ if isinstance(exc, AttributeError) and exc.__context__ else exc
        raise SolverError(f"SCIP (OR-Tools MathOpt GSCIP) failed: {cause}") from exc
    if sep.interrupted:
        raise KeyboardInterrupt
    return _outcome(result, built, sep)


def release_freed_heap() -> bool:
    """Give the C heap's free memory back to the operating system (glibc ``malloc_trim``).

    Each solve frees its model, LP and cut pool when it ends, but glibc keeps most of that in
    its arenas; the next solve then grows the resident set again instead of reusing it (on
    Helsinki 300 m at 35 m, 200 MiB were held this way after the large-neighbourhood search).
    Called before every solve; nothing is read or changed but the allocator's free lists.

    Returns
    -------
    bool
        Whether memory was released (``False`` off glibc, e.g. macOS or musl: a no-op there).
    """
    try:
        trim = ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return False
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return bool(trim(0))


def _outcome(result: mathopt.SolveResult, built: BuiltModel, sep: _Separator) -> MilpOutcome:
    reason = result.termination.reason
    if reason == mathopt.TerminationReason.INFEASIBLE:
        raise SolverError(
            "internal error: SCIP reports the reduced model infeasible although a plan is known."
        )
    if reason not in (
        mathopt.TerminationReason.OPTIMAL,
        mathopt.TerminationReason.FEASIBLE,
        mathopt.TerminationReason.NO_SOLUTION_FOUND,
    ):
        raise SolverError(f"SCIP stopped with {reason.name}: {result.termination.detail}".strip())
    chosen = None
    if result.has_primal_feasible_solution():
        vals = np.array([result.variable_values(v) for v in built.x])
        chosen = np.flatnonzero(vals > 0.5).astype(np.int64)
        if not sep.valid(chosen):  # only after a stop inside a callback: not a plan
            chosen = None
    dual = result.termination.objective_bounds.dual_bound
    return MilpOutcome(
        chosen=chosen,
        dual_bound=float(dual) if math.isfinite(dual) else -math.inf,
        optimal=reason == mathopt.TerminationReason.OPTIMAL and chosen is not None,
        stopped=sep.stopped,
        counters=sep.counters,
    )


def deadline_left(deadline: float) -> float:
    """Seconds until ``deadline`` (a :func:`time.perf_counter` value), never negative."""
    return max(0.0, deadline - time.perf_counter())
