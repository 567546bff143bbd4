"""Tests of the LNS's neighbourhoods and the exchange moves of :mod:`planner.network.moves`.

Also: each LNS call opens with the swap search of :mod:`planner.network.swaps` within its share.

Hand-worked: a 2-for-1 exchange that must fire (and that dropping one standpoint cannot
find), and a 3-for-2. Property tests on small random instances: every move keeps a valid
connected cover (:func:`~planner.network.check.check_solution` on the original problem), never
goes below the exhaustive optimum, and leaves no 2-for-1 move that brute force finds.
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_network import exhaustive_optimum, presolved_connected, random_problem, relay_problem

from planner.network.check import check_solution
from planner.network.connectivity import analyse_connectivity
from planner.network.greedy import is_connected
from planner.network.lns import (
    LnsSettings,
    _exchanged,
    _sub_problem,
    heuristic_plans,
    improve_by_lns,
    relay_standpoints,
    warm_start,
)
from planner.network.moves import MoveArrays, improve_by_exchanges
from planner.network.presolve import Presolved, presolve
from planner.network.problem import CoverProblem, problem_from_matrix


def _unreduced(problem: CoverProblem) -> Presolved:
    """The problem as a :class:`Presolved` without reductions (every candidate kept)."""
    return presolve(problem, connectivity=True, enabled=False)


def _far() -> float:
    return time.perf_counter() + 60.0


def two_for_one_instance() -> CoverProblem:
    """Targets t0..t4; A = 0 scans t0, t1; B = 1 scans t2, t3; C = 2 scans t0..t3; D = 3
    scans t4. Link pieces (5 m, not targets): A–B, B–D, C–D. With ``min_overlap_m = 5`` the
    edges are A–B, B–D, C–D (A and C share only 2 m of targets). ``{A, B, D}`` is a connected
    cover where A and B each scan a piece nobody else in it scans, so no single standpoint can
    go; the 2-for-1 drops A, B and adds C: ``{C, D}`` (the optimum, 2)."""
    scan = np.zeros((4, 8), bool)
    scan[0, [0, 1, 5]] = True
    scan[1, [2, 3, 5, 6]] = True
    scan[2, [0, 1, 2, 3, 7]] = True
    scan[3, [4, 6, 7]] = True
    lengths = np.r_[np.ones(5), np.full(3, 5.0)]
    target = np.r_[np.ones(5, bool), np.zeros(3, bool)]
    return problem_from_matrix(scan, lengths, target=target, min_overlap_m=5.0)


def three_for_two_instance() -> CoverProblem:
    """A chain A–B–E of three standpoints (0, 1, 2) scanning t0, t1, t2 and linked to D = 5
    (scans t3, forced by it); C = 3 scans t0, t1 and D' = 4 scans t1, t2, C–D' and D'–D linked.
    No candidate scans two of A, B, E's pieces and t0..t2 both (so no 2-for-1), but C + D'
    replace A, B, E: ``{C, D', D}``."""
    #       t0 t1 t2 t3 | AB BE ED CD' D'D
    scan = np.zeros((6, 9), bool)
    scan[0, [0, 4]] = True  # A
    scan[1, [1, 4, 5]] = True  # B
    scan[2, [2, 5, 6]] = True  # E
    scan[3, [0, 1, 7]] = True  # C
    scan[4, [1, 2, 7, 8]] = True  # D'
    scan[5, [3, 6, 8]] = True  # D
    lengths = np.r_[np.ones(4), np.full(5, 5.0)]
    target = np.r_[np.ones(4, bool), np.zeros(5, bool)]
    return problem_from_matrix(scan, lengths, target=target, min_overlap_m=5.0)


def test_two_for_one_fires_by_hand() -> None:
    problem = two_for_one_instance()
    pre = _unreduced(problem)
    start = np.array([0, 1, 3])
    assert check_solution(problem, start) == []
    res = improve_by_exchanges(MoveArrays.of(pre), start, deadline=_far(), three_for_two=False)
    assert res.chosen.tolist() == [2, 3]
    assert res.two_for_one == 1 and res.three_for_two == 0
    assert check_solution(problem, res.chosen) == []
    assert exhaustive_optimum(problem, connectivity=True) == 2


def test_three_for_two_fires_by_hand() -> None:
    problem = three_for_two_instance()
    pre = _unreduced(problem)
    start = np.array([0, 1, 2, 5])
    assert check_solution(problem, start) == []
    only21 = improve_by_exchanges(MoveArrays.of(pre), start, deadline=_far(), three_for_two=False)
    assert only21.chosen.tolist() == [0, 1, 2, 5]  # no 2-for-1 exists
    res = improve_by_exchanges(MoveArrays.of(pre), start, deadline=_far())
    assert res.chosen.tolist() == [3, 4, 5]
    assert res.three_for_two == 1
    assert check_solution(problem, res.chosen) == []
    assert exhaustive_optimum(problem, connectivity=True) == 3


def test_relays_are_the_standpoints_without_an_own_piece() -> None:
    problem = three_for_two_instance()
    pre = _unreduced(problem)
    # {A, B, E, D} plus C: C scans t0, t1 which A and B scan too; A, B also lose their own
    chosen = np.array([0, 1, 2, 3, 5])
    relays = relay_standpoints(pre, chosen)
    assert relays.tolist() == [0, 1, 3]  # t0 by A and C, t1 by B and C: all three link


def _brute_two_for_one(problem: CoverProblem, chosen: np.ndarray) -> np.ndarray | None:
    """A smaller connected cover ``S ∖ {a, b} ∪ {c}`` or ``S ∖ {a, b}``, by enumeration."""
    n = problem.n_candidates
    s = set(chosen.tolist())
    pins = set(problem.pinned.tolist())
    for a, b in itertools.combinations(sorted(s - pins), 2):
        rest = s - {a, b}
        for c in [None, *range(n)]:
            if c is not None and c in rest:
                continue
            new = np.array(sorted(rest | ({c} if c is not None else set())), np.int64)
            if len(new) and not check_solution(problem, new):
                return new
    return None


def _start(problem: CoverProblem) -> np.ndarray | None:
    """A connected cover: every candidate of a feasible component of the overlap graph."""
    report = analyse_connectivity(problem)
    if not report.feasible:
        return None
    comp = report.feasible_components[0]
    return np.flatnonzero(report.component == comp).astype(np.int64)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), pinned=st.booleans(), m32=st.booleans())
def test_exchanges_keep_a_connected_cover_and_leave_no_two_for_one(
    seed: int, pinned: bool, m32: bool
) -> None:
    problem = random_problem(seed, n_cand=9, n_pieces=14, pinned=pinned)
    start = _start(problem)
    if start is None:
        return
    pre = _unreduced(problem)
    res = improve_by_exchanges(
        MoveArrays.of(pre), start, deadline=_far(), seed=seed, three_for_two=m32, work=10**12
    )
    assert len(res.chosen) <= len(start)
    assert check_solution(problem, res.chosen) == []
    opt = exhaustive_optimum(problem, connectivity=True)
    assert opt is not None and len(res.chosen) >= opt
    assert _brute_two_for_one(problem, res.chosen) is None  # M1 is searched completely


@pytest.mark.parametrize("seed", range(6))
def test_exchanges_on_presolved_problems(seed: int) -> None:
    """On the reduced problem (forced candidates, dropped pieces) the result maps back to a
    valid plan of the original problem."""
    problem = random_problem(seed, n_cand=10, n_pieces=20, pinned=seed % 2 == 0)
    pre = presolved_connected(problem)
    if pre is None:
        return
    start = warm_start(pre, connectivity=True, deadline=_far())
    if start is None:
        return
    start = np.union1d(start, np.arange(pre.n_candidates)[: max(0, 8 - len(start))])
    if not is_connected(pre.graph(), start):
        return
    res = improve_by_exchanges(MoveArrays.of(pre), start, deadline=_far(), work=10**12)
    assert check_solution(problem, pre.rows[res.chosen]) == []
    opt = exhaustive_optimum(problem, connectivity=True)
    assert opt is not None and len(start) >= len(res.chosen) >= opt


@pytest.mark.parametrize("seed", range(4))
def test_lns_with_moves_and_relay_centres_stays_valid(seed: int) -> None:
    problem = random_problem(seed + 100, n_cand=11, n_pieces=24)
    pre = presolved_connected(problem)
    if pre is None:
        return
    start = np.arange(pre.n_candidates, dtype=np.int64)  # all: a poor start for the LNS
    if not len(start) or not is_connected(pre.graph(), start):
        return
    res = improve_by_lns(
        pre, problem.xy[pre.rows], start, LnsSettings(deadline=time.perf_counter() + 3, seed=seed)
    )
    assert len(res.chosen) <= len(start)
    assert check_solution(problem, pre.rows[res.chosen]) == []
    opt = exhaustive_optimum(problem, connectivity=True)
    assert opt is not None and len(res.chosen) >= opt
    assert res.steps == sum(res.kinds.values())


@pytest.mark.parametrize("swap_s", [0.0, 5.0])
def test_each_lns_call_opens_with_the_swap_search_within_its_share(
    swap_s: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``swap_s > 0``: one swap search from the start, with at most ``SWAP_SHARE`` of the call's
    time, its plans reported and kept; ``swap_s = 0``: none."""
    import planner.network.lns as lns

    problem = relay_problem(6, 14, 24, 3)  # connected optimum 9 of 14 candidates
    pre = _unreduced(problem)
    start = np.arange(pre.n_candidates, dtype=np.int64)
    assert is_connected(pre.graph(), start)
    calls: list[float] = []
    real = lns.improve_by_swaps

    def spy(arrays, chosen, *, deadline, **kw):  # type: ignore[no-untyped-def]
        calls.append(deadline - time.perf_counter())
        return real(arrays, chosen, deadline=deadline, **kw)

    monkeypatch.setattr(lns, "improve_by_swaps", spy)
    seen: list[np.ndarray] = []
    res = improve_by_lns(
        pre,
        problem.xy[pre.rows],
        start,
        LnsSettings(
            deadline=time.perf_counter() + 3,
            on_improve=seen.append,
            swap_s=swap_s,
            exchanges=False,  # so that the first plans are the swap search's
        ),
    )
    if swap_s == 0:
        assert calls == []
        return
    assert len(calls) == 1 and 0 < calls[0] <= lns.SWAP_SHARE * 3 + 0.01
    assert seen and len(res.chosen) <= len(seen[-1]) < len(start)
    for plan in seen:
        assert check_solution(problem, pre.rows[plan]) == []


def _sub_optimum(sub: Presolved) -> int | None:
    """Fewest rows of a sub-problem (forced rows in, every piece scanned, connected graph),
    by enumeration."""
    m = sub.n_candidates
    forced = set(np.flatnonzero(sub.forced).tolist())
    free = [i for i in range(m) if i not in forced]
    cover = sub.cover.toarray()
    for extra in range(len(free) + 1):
        for combo in itertools.combinations(free, extra):
            rows = np.array(sorted(forced | set(combo)), np.int64)
            if len(rows) == 0:
                continue
            if cover[rows].any(axis=0).all() and is_connected(sub.graph(), rows):
                return len(rows)
    return None


def test_dominance_in_a_sub_problem_keeps_its_optimum() -> None:
    """Dropping dominated free candidates (P7 with the fixed standpoints forced) leaves the
    sub-problem's optimum unchanged and keeps the protected rows; on these instances it
    drops something (38 candidates over the 10 usable seeds when written)."""
    dropped = 0
    for seed in range(60):
        problem = random_problem(seed, n_cand=11, n_pieces=18)
        start = _start(problem)
        if start is None or len(start) < 3:
            continue
        pre = _unreduced(problem)
        rng = np.random.default_rng(seed)
        fixed = np.sort(rng.choice(start, int(rng.integers(1, len(start))), replace=False))
        free = np.setdiff1d(np.arange(pre.n_candidates), fixed)
        full = _sub_problem(pre, fixed, free)
        reduced = _sub_problem(pre, fixed, free, keep=fixed)
        assert np.all(np.isin(fixed, reduced.rows))
        assert _sub_optimum(reduced) == _sub_optimum(full), seed
        dropped += full.n_candidates - reduced.n_candidates
    assert dropped > 0


@pytest.mark.parametrize("seed", range(4))
def test_warm_start_without_exchanges_runs_no_move_and_stays_valid(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``exchanges=False`` (the LNS process does the moves) still gives a connected cover."""
    import planner.network.lns as lns

    problem = random_problem(seed + 200, n_cand=10, n_pieces=20)
    pre = presolved_connected(problem)
    if pre is None:
        return
    with_moves = warm_start(pre, connectivity=True, deadline=_far())

    def no_moves(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("exchange moves ran")

    monkeypatch.setattr(lns, "improve_by_exchanges", no_moves)
    got = warm_start(pre, connectivity=True, deadline=_far(), exchanges=False)
    assert got is not None and with_moves is not None
    assert check_solution(problem, pre.rows[got]) == []
    assert len(got) >= len(with_moves) >= exhaustive_optimum(problem, connectivity=True)


@pytest.mark.parametrize("seed", range(4))
def test_two_starts_report_one_decreasing_sequence_of_valid_plans(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """:func:`improve_from_two_starts` from a poor start: every reported plan is a connected
    cover, smaller than the one before, never below the exhaustive optimum; both chains run."""
    import planner.network.lns as lns

    monkeypatch.setattr(lns, "TURN_S", 0.3)
    problem = random_problem(seed + 300, n_cand=16, n_pieces=40)
    pre = presolved_connected(problem)
    if pre is None:
        return
    start = np.arange(pre.n_candidates, dtype=np.int64)  # all: a poor start
    if not is_connected(pre.graph(), start):
        return
    seen: list[np.ndarray] = []
    starts: list[int] = []
    real = lns.improve_by_lns

    def spy(pre_, xy_, chosen, s_):  # type: ignore[no-untyped-def]
        starts.append(len(chosen))
        return real(pre_, xy_, chosen, s_)

    monkeypatch.setattr(lns, "improve_by_lns", spy)
    xy = problem.xy[pre.rows]
    settings = LnsSettings(deadline=time.perf_counter() + 3.0, seed=seed, on_improve=seen.append)
    res = lns.improve_from_two_starts(pre, xy, start, settings)
    opt = exhaustive_optimum(problem, connectivity=True)
    sizes = [len(p) for p in seen]
    assert sizes == sorted(set(sizes), reverse=True) and all(n < len(start) for n in sizes)
    for plan in seen + [res.chosen]:
        assert check_solution(problem, pre.rows[plan]) == []
        assert opt is not None and len(plan) >= opt
    assert len(res.chosen) == (sizes[-1] if sizes else len(start))
    assert starts[0] == len(start)  # turn 0 from the given start
    assert len(starts) >= 2 and max(starts[1:]) < len(start)  # then from the chains' plans
    assert res.improvements == len(seen)


@pytest.mark.parametrize("seed", range(6))
def test_heuristic_plans_then_exchanges_equal_the_plans_with_exchanges(seed: int) -> None:
    """The LNS process's second chain starts from the parent's heuristic plans after the
    exchange moves instead of running the greedy again: the same plans as
    ``heuristic_plans(exchanges=True)``, and :func:`warm_start` is the smallest of them."""
    problem = random_problem(seed + 400, n_cand=14, n_pieces=30)
    pre = presolved_connected(problem)
    if pre is None:
        return
    bare = heuristic_plans(pre, connectivity=True, deadline=_far(), exchanges=False)
    moved = heuristic_plans(pre, connectivity=True, deadline=_far())
    assert len(bare) == len(moved) == 2  # one per weight
    arrays = MoveArrays.of(pre)
    for b, m in zip(bare, moved, strict=True):
        assert check_solution(problem, pre.rows[b]) == []
        assert np.array_equal(np.sort(_exchanged(arrays, b, _far())), np.sort(m))
    best = warm_start(pre, connectivity=True, deadline=_far())
    assert best is not None and len(best) == min(len(m) for m in moved)


def test_two_starts_take_the_given_heuristics_and_run_no_greedy(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With ``heuristics`` the second chain is the smallest of them after the exchange moves
    (a plan planted with a 2-for-1 left in it gives the optimum), and the greedy does not run
    again; the whole call still returns a valid plan."""
    import planner.network.lns as lns

    monkeypatch.setattr(lns, "TURN_S", 0.2)
    problem = two_for_one_instance()
    pre = _unreduced(problem)
    plans = heuristic_plans(pre, connectivity=True, deadline=_far(), exchanges=False)

    def no_greedy(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("the greedy ran again")

    monkeypatch.setattr(lns, "best_connected_heuristic", no_greedy)
    abd = np.array([0, 1, 3], np.int64)  # {A, B, D}: its 2-for-1 gives {C, D}
    second = lns._second_start(pre, [abd], _far())
    assert second is not None and sorted(second.tolist()) == [2, 3]
    assert lns._second_start(pre, [], _far()) is None
    settings = LnsSettings(deadline=time.perf_counter() + 1.0, seed=0)
    res = lns.improve_from_two_starts(pre, problem.xy, abd, settings, heuristics=[abd, *plans])
    assert sorted(res.chosen.tolist()) == [2, 3]
    assert check_solution(problem, pre.rows[res.chosen]) == []
