"""Incumbents for the network MILP: the warm start and a large-neighbourhood search (LNS).

:func:`warm_start` runs the greedy heuristics of :mod:`planner.network.greedy` on the reduced
problem (weighting pieces by length and by count) and improves each by drop-and-repair local
search.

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
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.network.greedy import best_connected_heuristic, cover_then_repair, improve_connected
from planner.network.lp import build_cuts_model
from planner.network.presolve import Presolved
from planner.network.scip import MilpSettings, deadline_left, solve_milp

#: Repairs the local search of the warm start may try (drop one standpoint, repair, prune).
LOCAL_SEARCH_TRIES = 200
#: Standpoints freed per LNS step: start, smallest, largest.
LNS_K = (4, 3, 16)
#: Time limit of one LNS sub-problem, seconds.
LNS_STEP_S = 4.0
#: A sub-problem proven optimal faster than this grows the region.
LNS_FAST_S = 1.0


def warm_start(pre: Presolved, *, connectivity: bool, deadline: float) -> NDArray[np.int64] | None:
    """Smallest heuristic solution of the reduced problem (local indices), or ``None``."""
    q = pre.cover.shape[1]
    tries: list[NDArray[np.int64]] = []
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
        else:
            got = cover_then_repair(pre.cover, weight, None, pre.forced)
        if got is not None:
            tries.append(np.asarray(got, np.int64))
    return min(tries, key=len) if tries else None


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
    """

    deadline: float
    seed: int = 0
    neighbour_rows: bool = True
    should_stop: Callable[[], bool] | None = None
    on_improve: Callable[[NDArray[np.int64]], None] | None = None


@dataclass(frozen=True, slots=True)
class LnsResult:
    """Best solution (local indices), steps run, steps that improved strictly."""

    chosen: NDArray[np.int64]
    steps: int
    improvements: int


def _sub_problem(pre: Presolved, fixed: NDArray[np.int64], free: NDArray[np.int64]) -> Presolved:
    """The problem with ``fixed`` forced and only ``free`` (and ``fixed``) as candidates."""
    sub = np.union1d(fixed, free)
    forced = pre.forced[sub] | np.isin(sub, fixed)
    cover = pre.cover[sub]
    covered = np.zeros(cover.shape[1], bool)
    covered[cover[np.flatnonzero(forced)].indices] = True
    cols = np.flatnonzero(~covered)
    return Presolved(
        rows=sub,
        forced=forced,
        targets=pre.targets[cols],
        cover=cover[:, cols].tocsr(),
        weight_m=pre.weight_m[cols],
        adjacency=pre.graph()[sub][:, sub].tocsr(),
        connectivity=True,
        stats={},
        excess=None if pre.excess is None else pre.excess.restrict(sub),  # (12) still holds
    )


def _step(
    pre: Presolved, xy: NDArray[np.float64], best: NDArray[np.int64], c: int, k: int, s: LnsSettings
) -> tuple[NDArray[np.int64] | None, bool, float]:
    """One LNS step around standpoint ``c``: (new solution or None, proven optimal, seconds)."""
    t = time.perf_counter()
    d_best = np.linalg.norm(xy[best] - xy[c], axis=1)
    radius = np.sort(d_best)[min(k, len(best)) - 1] + 1e-6
    inside = np.linalg.norm(xy - xy[c], axis=1) <= radius
    fixed = best[~inside[best]]
    sub = _sub_problem(pre, fixed, np.flatnonzero(inside))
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
    rng = np.random.default_rng(s.seed)
    best = np.sort(np.asarray(start, np.int64))
    k, k_min, k_max = LNS_K
    steps = gains = 0
    centres: list[int] = []
    idle = 0  # centres tried since the last gain at the current k
    while deadline_left(s.deadline) > 0.05 and not (s.should_stop and s.should_stop()):
        if not centres:
            centres = list(rng.permutation(best))
        c = int(centres.pop())
        if c not in best:
            continue
        got, optimal, secs = _step(pre, xy, best, c, k, s)
        steps += 1
        if got is not None and len(got) < len(best):
            best, idle, gains = np.sort(got), 0, gains + 1
            centres = []
            if s.on_improve is not None:
                s.on_improve(best)
        else:
            if got is not None and len(got) == len(best):
                best = np.sort(got)
            idle += 1
        if optimal and secs < LNS_FAST_S and k < k_max:
            k, idle = min(k_max, k + 1), 0
        elif not optimal and k > k_min:
            k = max(k_min, k - 1)
        if idle > len(best) and k >= min(k_max, len(best)):
            break
    return LnsResult(best, steps, gains)
