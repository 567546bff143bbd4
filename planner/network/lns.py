"""Incumbents for the network MILP: the warm start and a large-neighbourhood search (LNS).

:func:`warm_start` runs the greedy heuristics of :mod:`planner.network.greedy` on the reduced
problem (weighting pieces by length and by count) and improves each by drop-and-repair local
search and, with connectivity, by the 2-for-1 and 3-for-2 exchanges of
:mod:`planner.network.moves`.

:func:`improve_by_lns` repeatedly *frees a region* around the incumbent and re-solves it
exactly: pick a standpoint ``c`` of the incumbent ``I`` (in turn, shuffled), take the disc
around ``c`` holding its ``k`` nearest standpoints of ``I``; the sub-problem keeps the
standpoints of ``I`` outside the disc as forced, every candidate inside the disc free, and the
targets those forced ones do not scan. It is the connected cover problem again (same MILP,
same callback), so its optimum ``S`` is a connected cover of the whole problem with
``|S| <= |I|`` (``I`` restricted is feasible and is the hint). ``S`` replaces ``I`` when not
larger (equal: a different solution to move on from). ``k`` grows while the sub-problems solve
to optimality quickly and shrinks when they time out. It stops at the deadline, on
``should_stop()``, or when every centre was tried at the largest ``k`` without a gain.

Neighbourhoods (``LnsSettings.neighbourhoods``), tried in turn:

* ``"disc"``: the disc above, centred on a standpoint;
* ``"relay"``: centred on a *relay* of ``I`` (a standpoint that scans no target piece no other
  standpoint of ``I`` scans: it is there to link, :func:`relay_standpoints`); the freed
  standpoints are the ``k`` nearest to it *by hops* in the induced graph ``G[I]`` (ties by
  distance) — the relay and the chain it links — and the free candidates are those whose
  nearest standpoint of ``I`` is a freed one (their Voronoi cells), so the region follows the
  chain instead of a circle. Without relays it falls back to a disc.

Each sub-problem is the connected cover problem with the fixed standpoints forced, so every
neighbourhood shape keeps the argument above (``S`` is a connected cover, ``|S| <= |I|``).

:func:`improve_from_two_starts` (the LNS process of :mod:`planner.network.lns_worker`) runs
the LNS from two starts in turns of ``TURN_S`` seconds: the given plan and the warm start with
its exchange moves, since where the search ends depends on where it starts (README, method
notes of session 9: from the one start the block reached 25 and Helsinki stopped at 61, from
the other the block stopped at 27 and Helsinki reached 57).

Before the first step and after every step that changed ``I``, the exchange moves of
:mod:`planner.network.moves` (2-for-1, 3-for-2) run on ``I`` (at most ``EXCHANGE_S``; one
complete search took 0.4-0.6 s on the block with 28-42 standpoints; ``LnsSettings.exchanges``).
After the first exchange moves and before the first step, the weighted swap search of
:mod:`planner.network.swaps` runs from ``I`` (``LnsSettings.swap_s``, at most ``SWAP_S``
seconds and ``SWAP_SHARE`` of the call's time, seeded by ``LnsSettings.seed``): so each turn of
:func:`improve_from_two_starts` opens with one, from its chain's best plan and a new seed
(README, method notes of session 11: on Helsinki 300 m it found plans of 46 and 56 standpoints
where the LNS alone stopped at 48 and 59 in the same 150 s).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.sparse.csgraph import shortest_path
from scipy.spatial import cKDTree

from planner.errors import ParameterError
from planner.network.greedy import (
    _covered_counts,
    best_connected_heuristic,
    cover_then_repair,
    improve_connected,
)
from planner.network.lp import build_cuts_model
from planner.network.moves import MoveArrays, improve_by_exchanges
from planner.network.presolve import Presolved, _graph_dominance
from planner.network.scip import MilpSettings, deadline_left, solve_milp
from planner.network.swaps import improve_by_swaps

#: Repairs the local search of the warm start may try (drop one standpoint, repair, prune).
LOCAL_SEARCH_TRIES = 200
#: Standpoints freed per LNS step: start, smallest, largest.
LNS_K = (4, 3, 16)
#: Time limit of one LNS sub-problem, seconds.
LNS_STEP_S = 4.0
#: A sub-problem proven optimal faster than this grows the region.
LNS_FAST_S = 1.0
#: Kinds of neighbourhood :func:`improve_by_lns` knows (module docstring).
NEIGHBOURHOOD_KINDS = ("disc", "relay")
#: The default: a relay-centred step, then a disc step, in turn.
NEIGHBOURHOODS = ("relay", "disc")
#: Time the exchange moves may take each time they run, seconds.
EXCHANGE_S = 1.0
#: Seconds of LNS each start of :func:`improve_from_two_starts` gets in its turn.
TURN_S = 15.0
#: Seconds of weighted swap search (:mod:`planner.network.swaps`) before the LNS steps of each
#: :func:`improve_by_lns` call (each turn of :func:`improve_from_two_starts`), at most
#: ``SWAP_SHARE`` of the call's time.
SWAP_S = 5.0
SWAP_SHARE = 1 / 3


def heuristic_plans(
    pre: Presolved, *, connectivity: bool, deadline: float, exchanges: bool = True
) -> list[NDArray[np.int64]]:
    """The greedy heuristics' solutions of the reduced problem (local indices), one per weight.

    The greedy runs with the wall lengths as weights, then with unit weights (the second is
    skipped once ``deadline`` has passed). With connectivity, each plan is improved by
    drop-and-repair (:func:`planner.network.greedy.improve_connected`), then, with
    ``exchanges``, by the exchange moves of :mod:`planner.network.moves` (at most
    ``EXCHANGE_S`` seconds each; :func:`improve_by_lns` starts with them too, so a caller whose
    LNS follows at once may leave them to it). A heuristic that finds nothing is left out.
    """
    q = pre.cover.shape[1]
    tries: list[NDArray[np.int64]] = []
    arrays = MoveArrays.of(pre) if connectivity and exchanges else None
    for weight in (pre.weight_m, np.ones(q)):
        if tries and deadline_left(deadline) <= 0:
            break
        if connectivity:
            adj = pre.graph()
            got = best_connected_heuristic(pre.cover, weight, adj, pre.forced)
            if got is not None and deadline_left(deadline) > 0:
                got = improve_connected(
                    pre.cover, weight, adj, pre.forced, got, max_tries=LOCAL_SEARCH_TRIES
                )
            if got is not None and arrays is not None and deadline_left(deadline) > 0:
                got = _exchanged(arrays, got, deadline)
        else:
            got = cover_then_repair(pre.cover, weight, None, pre.forced)
        if got is not None:
            tries.append(np.asarray(got, np.int64))
    return tries


def warm_start(
    pre: Presolved, *, connectivity: bool, deadline: float, exchanges: bool = True
) -> NDArray[np.int64] | None:
    """Smallest of :func:`heuristic_plans` (local indices), or ``None`` if there is none."""
    return smallest(
        heuristic_plans(pre, connectivity=connectivity, deadline=deadline, exchanges=exchanges)
    )


def smallest(plans: Sequence[NDArray[np.int64]]) -> NDArray[np.int64] | None:
    """The plan with the fewest standpoints (the first of equals), or ``None`` if none."""
    return min(plans, key=len) if plans else None


def _exchanged(arrays: MoveArrays, plan: NDArray[np.int64], deadline: float) -> NDArray[np.int64]:
    """``plan`` after the exchange moves, given at most ``EXCHANGE_S`` seconds."""
    end = min(deadline, time.perf_counter() + EXCHANGE_S)
    return np.asarray(improve_by_exchanges(arrays, plan, deadline=end).chosen, np.int64)


@dataclass(frozen=True, slots=True, kw_only=True)
class LnsSettings:
    """Options of :func:`improve_by_lns`.

    Attributes
    ----------
    deadline : float
        :func:`time.perf_counter` value at which to stop.
    seed : int
        Order of the centres and SCIP's seed.
    neighbour_rows : bool
        Whether (5) is valid (no one-node solution), passed to the sub-MILPs.
    should_stop : callable, optional
        Polled between and inside steps.
    on_improve : callable, optional
        ``on_improve(chosen_local)`` after each strict improvement.
    neighbourhoods : tuple of str
        Kinds of region freed, used in turn (:data:`NEIGHBOURHOOD_KINDS`; module docstring).
    exchanges : bool
        Run the exchange moves of :mod:`planner.network.moves` on the incumbent.
    reduce : bool
        Drop dominated free candidates from each sub-problem (exact; ``_sub_problem``). Off
        by default: on the block at 30 m it cut the sub-problems from 669 to 526 candidates on
        average but not the time per step (0.42 against 0.45 steps per second).
    swap_s : float
        Seconds of weighted swap search (:func:`planner.network.swaps.improve_by_swaps`) after
        the first exchange moves, before the LNS steps (at most ``SWAP_SHARE`` of the time
        left); 0 turns it off.
    """

    deadline: float
    seed: int = 0
    neighbour_rows: bool = True
    should_stop: Callable[[], bool] | None = None
    on_improve: Callable[[NDArray[np.int64]], None] | None = None
    neighbourhoods: tuple[str, ...] = field(default=NEIGHBOURHOODS)
    exchanges: bool = True
    reduce: bool = False
    swap_s: float = SWAP_S

    def over(self) -> bool:
        """The deadline is (all but) reached, or ``should_stop()`` says stop."""
        return deadline_left(self.deadline) <= 0.05 or bool(self.should_stop and self.should_stop())

    def __post_init__(self) -> None:
        bad = set(self.neighbourhoods) - set(NEIGHBOURHOOD_KINDS)
        if bad or not self.neighbourhoods:
            raise ParameterError(
                f"LnsSettings.neighbourhoods must be a non-empty tuple of {NEIGHBOURHOOD_KINDS}, "
                f"got {self.neighbourhoods!r}."
            )
        if not self.swap_s >= 0:
            raise ParameterError(f"LnsSettings.swap_s must be >= 0 seconds, got {self.swap_s!r}.")


@dataclass(frozen=True, slots=True)
class LnsResult:
    """Best solution (local indices), steps run, steps that improved strictly, exchange moves
    applied (2-for-1 and 3-for-2 together) and the steps of each neighbourhood kind."""

    chosen: NDArray[np.int64]
    steps: int
    improvements: int
    exchanges: int = 0
    kinds: dict[str, int] = field(default_factory=dict)


def relay_standpoints(pre: Presolved, chosen: NDArray[np.int64]) -> NDArray[np.int64]:
    """Standpoints of ``chosen`` that scan no target piece no other one of ``chosen`` scans.

    Parameters
    ----------
    pre : Presolved
    chosen : ndarray, shape (k,), int64
        Local indices.

    Returns
    -------
    ndarray, int64
        The relays among ``chosen`` (sorted); forced standpoints are never relays.
    """
    chosen = np.unique(np.asarray(chosen, np.int64))
    sub = pre.cover[chosen]
    counts = _covered_counts(pre.cover, chosen)
    own = np.add.reduceat(
        np.r_[(counts[sub.indices] == 1).astype(np.int64), 0], sub.indptr[:-1]
    ) * (np.diff(sub.indptr) > 0)
    return chosen[(own == 0) & ~pre.forced[chosen]]


def _sub_problem(
    pre: Presolved,
    fixed: NDArray[np.int64],
    free: NDArray[np.int64],
    keep: NDArray[np.int64] | None = None,
) -> Presolved:
    """The problem with ``fixed`` forced and only ``free`` (and ``fixed``) as candidates.

    With ``keep`` (local indices never to drop: the incumbent, so the hint stays feasible),
    the free candidates dominated in the sub-problem are dropped (rule P7 of
    :mod:`planner.network.presolve` on the sub-problem: ``T_u ⊆ T_v`` on the targets the fixed
    standpoints leave, ``N(u) ⊆ N[v]`` in the sub-problem's graph, which holds the fixed
    standpoints too). Exact for the sub-problem: P7's proof allows any forced set, so a
    candidate that is the only link to a fixed standpoint is kept (a witness must be adjacent
    to that standpoint as well); the rows in ``keep`` are treated as forced by the rule only,
    which keeps them and lets them serve as witnesses.
    """
    sub = np.union1d(fixed, free)
    forced = pre.forced[sub] | np.isin(sub, fixed)
    cover = pre.cover[sub]
    covered = np.zeros(cover.shape[1], bool)
    covered[cover[np.flatnonzero(forced)].indices] = True
    cols = np.flatnonzero(~covered)
    cover = cover[:, cols].tocsr()
    adjacency = pre.graph()[sub][:, sub].tocsr()
    if keep is not None and len(cols):
        adjacency.sort_indices()
        drop = _graph_dominance(cover, adjacency, forced | np.isin(sub, keep))
        if drop.any():
            sub, forced, cover = sub[~drop], forced[~drop], cover[~drop]
            adjacency = adjacency[~drop][:, ~drop].tocsr()
    return Presolved(
        rows=sub,
        forced=forced,
        targets=pre.targets[cols],
        cover=cover,
        weight_m=pre.weight_m[cols],
        adjacency=adjacency,
        connectivity=True,
        stats={},
        excess=None if pre.excess is None else pre.excess.restrict(sub),  # (12) still holds
    )


def _disc(xy: NDArray[np.float64], best: NDArray[np.int64], c: int, k: int) -> NDArray[np.bool_]:
    """Candidates in the disc around ``c`` holding its ``k`` nearest standpoints."""
    d_best = np.linalg.norm(xy[best] - xy[c], axis=1)
    radius = np.sort(d_best)[min(k, len(best)) - 1] + 1e-6
    return np.asarray(np.linalg.norm(xy - xy[c], axis=1) <= radius)


def _hop_ball(
    pre: Presolved, xy: NDArray[np.float64], best: NDArray[np.int64], c: int, k: int
) -> NDArray[np.int64]:
    """The ``k`` standpoints of ``best`` nearest to ``c`` by hops in ``G[best]`` (ties by
    distance; standpoints not reached come last, by distance)."""
    induced = pre.graph()[best][:, best]
    start = int(np.searchsorted(best, c))
    hops = shortest_path(induced, unweighted=True, indices=start, directed=False)
    dist = np.linalg.norm(xy[best] - xy[c], axis=1)
    order = np.lexsort((dist, hops))
    return best[order[: min(k, len(best))]]


def _voronoi(
    xy: NDArray[np.float64], best: NDArray[np.int64], freed: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """Candidates whose nearest standpoint of ``best`` is in ``freed`` (plus ``freed``)."""
    tree = cKDTree(xy[best])
    nearest = best[tree.query(xy, k=1)[1]]
    inside = np.isin(nearest, freed)
    inside[freed] = True
    return np.asarray(inside)


def _step(
    pre: Presolved,
    inside: NDArray[np.bool_],
    best: NDArray[np.int64],
    s: LnsSettings,
) -> tuple[NDArray[np.int64] | None, bool, float]:
    """One LNS step freeing the candidates ``inside``: (new solution or None, proven optimal,
    seconds)."""
    t = time.perf_counter()
    fixed = best[~inside[best]]
    sub = _sub_problem(pre, fixed, np.flatnonzero(inside), best if s.reduce else None)
    if sub.cover.shape[1] == 0:
        return None, True, 0.0
    limit = min(LNS_STEP_S, deadline_left(s.deadline))
    if limit <= 0.05:
        return None, False, 0.0
    pos = np.searchsorted(sub.rows, best)
    built = build_cuts_model(sub, len(best), pos)
    out = solve_milp(
        sub,
        built,
        MilpSettings(
            time_limit_s=limit,
            seed=s.seed,
            separator_cuts=True,
            neighbour_rows=s.neighbour_rows,
            should_stop=s.should_stop,
        ),
    )
    got = None if out.chosen is None else sub.rows[out.chosen]
    return got, out.optimal, time.perf_counter() - t


def _adapt(k: int, optimal: bool, secs: float) -> tuple[int, bool]:
    """The next region size: grow after a fast proven step, shrink after a timed-out one."""
    _, k_min, k_max = LNS_K
    if optimal and secs < LNS_FAST_S and k < k_max:
        return k + 1, True
    if not optimal and k > k_min:
        return k - 1, False
    return k, False


class _Centres:
    """Centres of the LNS steps: the standpoints in a shuffled order, the relays likewise
    (each list refilled from the current incumbent when it runs out or the incumbent shrank)."""

    def __init__(self, pre: Presolved, xy: NDArray[np.float64], seed: int) -> None:
        self.pre, self.xy = pre, xy
        self.rng = np.random.default_rng(seed)
        self.todo: dict[str, list[int]] = {"disc": [], "relay": []}

    def reset(self) -> None:
        self.todo = {"disc": [], "relay": []}

    def region(
        self, kind: str, best: NDArray[np.int64], k: int
    ) -> tuple[str, NDArray[np.bool_]] | None:
        """(kind used, candidates freed), or ``None`` if the centre drawn left the incumbent."""
        if kind == "relay" and not self.todo["relay"]:
            self.todo["relay"] = list(self.rng.permutation(relay_standpoints(self.pre, best)))
        if kind != "relay" or not self.todo["relay"]:
            kind = "disc"  # no relays: a disc instead
            if not self.todo["disc"]:
                self.todo["disc"] = list(self.rng.permutation(best))
        c = int(self.todo[kind].pop())
        if c not in best:
            return None
        if kind == "relay":
            return kind, _voronoi(self.xy, best, _hop_ball(self.pre, self.xy, best, c, k))
        return kind, _disc(self.xy, best, c, k)


def improve_by_lns(
    pre: Presolved, xy: NDArray[np.float64], start: NDArray[np.int64], s: LnsSettings
) -> LnsResult:
    """Large-neighbourhood search from the connected cover ``start`` (see the module docstring).

    Parameters
    ----------
    pre : Presolved
        The reduced connected problem (``adjacency`` set).
    xy : ndarray, shape (m, 2)
        Coordinates of the reduced candidates, metres.
    start : ndarray, shape (k,), int64
        A connected cover (local indices).
    s : LnsSettings
    """
    best = np.sort(np.asarray(start, np.int64))
    k = LNS_K[0]
    steps = gains = moved = 0
    kinds: dict[str, int] = {}
    centres = _Centres(pre, xy, s.seed)
    arrays = MoveArrays.of(pre) if s.exchanges or s.swap_s > 0 else None
    idle = 0  # centres tried since the last gain at the current k

    def exchange(chosen: NDArray[np.int64]) -> NDArray[np.int64]:
        nonlocal moved
        if arrays is None or not s.exchanges:
            return chosen
        res = improve_by_exchanges(
            arrays,
            chosen,
            deadline=min(s.deadline, time.perf_counter() + EXCHANGE_S),
            seed=s.seed + steps,
        )
        moved += res.two_for_one + res.three_for_two
        return res.chosen

    got = exchange(best)
    if len(got) < len(best):
        best, gains = got, gains + 1
        if s.on_improve is not None:
            s.on_improve(best)
    if s.swap_s > 0 and arrays is not None and not s.over():
        swapped = improve_by_swaps(
            arrays,
            best,
            deadline=time.perf_counter() + min(s.swap_s, SWAP_SHARE * deadline_left(s.deadline)),
            seed=s.seed,
            should_stop=s.should_stop,
            on_improve=s.on_improve,
        )
        if len(swapped.chosen) < len(best):
            best, gains = swapped.chosen, gains + swapped.improvements
    while not s.over():
        drawn = centres.region(s.neighbourhoods[steps % len(s.neighbourhoods)], best, k)
        if drawn is None:
            continue
        kind, inside = drawn
        new, optimal, secs = _step(pre, inside, best, s)
        steps += 1
        kinds[kind] = kinds.get(kind, 0) + 1
        if new is not None and len(new) <= len(best) and not np.array_equal(np.sort(new), best):
            new = exchange(np.sort(new))  # a different plan: the moves may apply now
        if new is not None and len(new) < len(best):
            best, idle, gains = np.sort(new), 0, gains + 1
            centres.reset()
            if s.on_improve is not None:
                s.on_improve(best)
        else:
            if new is not None and len(new) == len(best):
                best = np.sort(new)
            idle += 1
        k, grew = _adapt(k, optimal, secs)
        idle = 0 if grew else idle
        if idle > len(best) * len(s.neighbourhoods) and k >= min(LNS_K[2], len(best)):
            break
    return LnsResult(best, steps, gains, moved, kinds)


def improve_from_two_starts(
    pre: Presolved,
    xy: NDArray[np.float64],
    start: NDArray[np.int64],
    s: LnsSettings,
    *,
    heuristics: Sequence[NDArray[np.int64]] | None = None,
) -> LnsResult:
    """:func:`improve_by_lns` from ``start`` and from the warm start, in turns.

    Turn 0 runs from ``start`` for ``TURN_S`` seconds; then the warm start with its exchange
    moves becomes the second chain (unless it equals the first): the smallest of
    ``heuristics`` (connected covers, local indices: the caller's :func:`heuristic_plans`
    without exchanges) after the exchange moves, or, without them, :func:`warm_start`
    run here. Then the
    chains take turns of ``TURN_S``, each going on from its own best plan (a turn starts the
    adaptive region size afresh; its seed is ``s.seed`` plus the turn). ``s.on_improve`` gets
    only plans smaller than every plan before, so the caller sees one decreasing sequence.
    It ends at ``s.deadline``, on ``s.should_stop()``, or when in a whole round of turns no
    chain got smaller and every turn ended before its time (each search had given up).

    Parameters
    ----------
    pre, xy, start, s
        As for :func:`improve_by_lns`.
    heuristics : sequence of ndarray of int64, optional
        The greedy heuristics' plans, so that the second chain need not run the greedy again
        (3.3-5.3 s on Helsinki 300 m). Each must be a connected cover.

    Returns
    -------
    LnsResult
        The smaller of the chains' plans; steps, improvements reported and exchanges summed.
    """
    chains = [np.sort(np.asarray(start, np.int64))]
    best = [len(chains[0])]
    steps = gains = moved = 0
    kinds: dict[str, int] = {}

    def report(chosen: NDArray[np.int64]) -> None:
        nonlocal gains
        if len(chosen) < best[0]:
            best[0] = len(chosen)
            gains += 1
            if s.on_improve is not None:
                s.on_improve(chosen)

    turn = 0
    idle_round = True  # in this round: no chain got smaller and every turn gave up early
    while not s.over():
        i = turn % len(chains)
        end = min(s.deadline, time.perf_counter() + TURN_S)
        res = improve_by_lns(
            pre, xy, chains[i], replace(s, deadline=end, seed=s.seed + turn, on_improve=report)
        )
        steps, moved = steps + res.steps, moved + res.exchanges
        for kind, n in res.kinds.items():
            kinds[kind] = kinds.get(kind, 0) + n
        gained = len(res.chosen) < len(chains[i])
        idle_round = idle_round and not gained and deadline_left(end) > 0.05
        chains[i] = np.sort(res.chosen)
        turn += 1
        if turn == 1 and not s.over():
            other = _second_start(pre, heuristics, s.deadline)
            if other is not None and not np.array_equal(np.sort(other), chains[0]):
                chains.append(np.sort(other))
                report(chains[1])
        if turn % len(chains) == 0:
            if idle_round:
                break
            idle_round = True
    return LnsResult(min(chains, key=len), steps, gains, moved, kinds)


def _second_start(
    pre: Presolved, heuristics: Sequence[NDArray[np.int64]] | None, deadline: float
) -> NDArray[np.int64] | None:
    """The second chain's start: the warm start with its exchange moves."""
    if heuristics is None:
        return warm_start(pre, connectivity=True, deadline=deadline)
    arrays = MoveArrays.of(pre)
    return smallest([_exchanged(arrays, np.asarray(p, np.int64), deadline) for p in heuristics])
