"""Options, progress reports and results of :func:`planner.network.milp.solve_network`."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError

if TYPE_CHECKING:
    from planner.network.presolve import Presolved

#: The connectivity formulations; see the module docstring.
CONNECTIVITY_MODELS = ("flow", "cuts")
#: Uses of the excess-length inequality (12), ``NetworkOptions.excess_cut``.
EXCESS_CUTS = ("none", "bound", "model", "auto")
#: With ``excess_cut="auto"``, (12) enters the connected MILP and the LNS steps when the plan
#: at that point has more than this many standpoints (README method notes: on the campus, 5–6
#: standpoints, SCIP's proof took 9.0–9.5 s with it against 5.4–5.5 s without; on the Munich
#: box, 32, 7.2–8.5 s against 10.8–13.6 s; the block's bound rose from 18 to 20 and 28 to 29).
EXCESS_MODEL_MIN_K = 10
#: LP-point separation choices of ``NetworkOptions.fractional_cuts``.
FRACTIONAL_CUTS = ("none", "groups", "all")
#: Default formulation (measured faster in ``bench/bench_network.py``).
DEFAULT_CONNECTIVITY_MODEL = "cuts"
#: Seconds between two bound-only progress reports from inside SCIP.
PROGRESS_EVERY_S = 0.5

Progress = Callable[[str, float | None], None]


@dataclass(frozen=True, slots=True)
class NetworkProgress:
    """One progress report of :func:`solve_network` (``NetworkOptions.on_progress``).

    Attributes
    ----------
    stage : str
        ``"greedy"``, ``"presolve"``, ``"exact search"``, ``"warm start"``, ``"probe"`` (a
        first short MILP run on problems that get the LNS), ``"cover bound"``, ``"lns"``,
        ``"solve"`` or ``"done"``.
    seconds : float
        Since the call started, seconds.
    objective : int or None
        Standpoints of the best plan so far (``None`` before the first).
    bound : float
        Proven lower bound so far.
    gap : float or None
        ``(objective − bound) / objective``.
    chosen : ndarray (int64) or None
        Rows of the problem of a *new* best plan (checked connected and complete); ``None``
        when only the bound (or the stage) changed.
    xy : ndarray, shape (k, 2), or None
        Coordinates of those standpoints (the problem's ``xy``: site CRS, metres).
    """

    stage: str
    seconds: float
    objective: int | None
    bound: float
    gap: float | None
    chosen: NDArray[np.int64] | None = None
    xy: NDArray[np.float64] | None = None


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
        Wall-clock limit for the whole call, seconds (> 0): connectivity analysis, greedy,
        presolve, bounds, LNS and MILP. On expiry the best plan found is returned with status
        ``feasible`` and the proven bound. (Only the analysis and the greedy baseline always
        run to the end, and then the largest connectable overlap: without them there is no plan
        and no ``max_connectable_overlap_m``; on the samples they take < 3 s.)
    seed : int
        Random seed handed to SCIP and the LNS (>= 0).
    presolve : bool
        Apply the exact reductions of :mod:`planner.network.presolve`.
    lns : bool
        Run the large-neighbourhood search before the MILP (connectivity only).
    lns_process : bool
        Run that search in a second process beside the plain-cover bound and the MILP, for all
        the time they have, instead of before them for a share of it (default ``True``; used
        only where this process may start one and has two or more CPUs:
        :func:`planner.network.lns_worker.can_run_beside`).
    exact_search : bool
        With connectivity, while the plan has at most ``KCOVER_MAX_K + 1`` standpoints, ask
        the exact search of :mod:`planner.network.kcover` for a connected cover of one
        standpoint fewer before the MILP (a "none" proves the plan optimal; default ``True``;
        ``False`` leaves every proof to the MILP, e.g. to test its models).
    fractional_cuts : str
        Separation on LP points by max-flow (cut model only): ``"groups"`` (default: the
        anchor-to-anchor cuts (11) at the root LP), ``"all"`` ((11) and (9), at the root and
        a few rounds per tree node) or ``"none"``; see the README's method notes.
    excess_cut : str
        The excess-length inequality (12) (connectivity only; :mod:`planner.network.bounds`):
        ``"auto"`` (default) adds it to the plain-cover bound, reports its instant bound, and
        adds it to the connected MILP and the LNS steps too when the plan then has more than
        ``EXCESS_MODEL_MIN_K`` standpoints; ``"bound"`` never adds it to the MILP, ``"model"``
        always does, ``"none"`` leaves it out. (In the MILP it raises the bound of large plans
        but slows SCIP's proof of small ones such as the campus: README method notes.)
    progress : callable, optional
        ``progress(message, fraction_or_None)`` is called at each stage (text for a CLI).
    on_progress : callable, optional
        ``on_progress(NetworkProgress)``: the first plan as soon as the greedy baseline is
        done, then every better plan and every better bound (at most every
        ``PROGRESS_EVERY_S`` for bounds), from the calling thread.
    stop : callable, optional
        ``stop() -> bool``, polled between stages, in every SCIP callback and (from a watcher
        thread, every 20 ms) during the exact search; ``True`` ends the run with the best plan
        so far ("stop and keep the best"), e.g. ``stop=threading.Event().is_set``.
    keep_presolved : bool
        Return the reduced problem in :attr:`NetworkResult.presolved` (default ``False``: the
        result holds no matrix).
    """

    connectivity: bool = True
    connectivity_model: str = DEFAULT_CONNECTIVITY_MODEL
    time_limit_s: float = 60.0
    seed: int = 0
    presolve: bool = True
    lns: bool = True
    lns_process: bool = True
    exact_search: bool = True
    fractional_cuts: str = "groups"
    excess_cut: str = "auto"
    progress: Progress | None = None
    on_progress: Callable[[NetworkProgress], None] | None = None
    stop: Callable[[], bool] | None = None
    keep_presolved: bool = False

    def __post_init__(self) -> None:
        for name in (
            "connectivity",
            "presolve",
            "lns",
            "lns_process",
            "exact_search",
            "keep_presolved",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ParameterError(f"{name} must be true or false, got {getattr(self, name)!r}.")
        if self.fractional_cuts not in FRACTIONAL_CUTS:
            raise ParameterError(
                f"fractional_cuts must be one of {', '.join(FRACTIONAL_CUTS)}, "
                f"got {self.fractional_cuts!r}."
            )
        if self.excess_cut not in EXCESS_CUTS:
            raise ParameterError(
                f"excess_cut must be one of {', '.join(EXCESS_CUTS)}, got {self.excess_cut!r}."
            )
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
        for name in ("progress", "on_progress", "stop"):
            value = getattr(self, name)
            if value is not None and not callable(value):
                raise ParameterError(f"{name} must be a callable or None, got {value!r}.")


@dataclass(frozen=True, slots=True, eq=False)
class NetworkResult:
    """Outcome of :func:`solve_network`.

    Attributes
    ----------
    chosen : ndarray, shape (k,), int64
        Rows of the :class:`CoverProblem` chosen as standpoints, sorted (empty if infeasible).
    status : str
        ``"optimal"``, ``"feasible"`` (time limit or stop: best plan found, see
        ``bound``/``gap``) or ``"infeasible"`` (connectivity impossible; see ``message`` and
        ``unlinked``).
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
        and ``seconds`` of presolve; ``packing_bound``, ``excess_bound`` (the fewest
        candidates meeting (12) alone, unless ``excess_cut="none"``), ``cover_bound`` (plain
        cover, with (12) unless ``excess_cut="none"``);
        ``lns_steps``/``lns_improvements``; ``first_plan_s`` (seconds to the first plan);
        when a MILP ran, its initial ``variables`` and ``constraints`` and the rows/cuts the
        callback added (``lazy_rows``, ``lazy_cuts``, ``user_cuts``, ``fractional_cuts``,
        ``callbacks``).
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
        connectivity), ``"lns"``, ``"exact search"`` (:mod:`planner.network.kcover` found it
        or proved the heuristic's plan optimal), ``"heuristic"`` (nothing improved it) or
        ``"none"``.
    presolved : Presolved or None
        The reduced problem the solver worked on, with ``keep_presolved`` (else ``None``, and
        ``None`` when it stopped before presolve);
        e.g. :mod:`planner.district.bound` solves its LP instead of the full cover's.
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
    presolved: Presolved | None = None
