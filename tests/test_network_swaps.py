"""The weighted swap search of :mod:`planner.network.swaps`.

Every plan it returns or reports is a connected cover (re-checked by ``check_solution`` on the
original problem), never larger than its start and never below the exhaustive optimum; from the
whole component (the worst start) it reaches the exhaustive optimum on small random instances
and on relay chains, whose connected optimum is up to 6 above the plain one. Also: the same
seed and step budget give the same plan, a stop request returns the start, and bad input is a
``ParameterError``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from test_network import exhaustive_optimum, presolved_connected, random_problem, relay_problem

from planner.errors import ParameterError
from planner.network.check import check_solution
from planner.network.lns import LnsSettings, warm_start
from planner.network.moves import MoveArrays
from planner.network.presolve import Presolved
from planner.network.problem import CoverProblem
from planner.network.swaps import improve_by_swaps

STEPS = 20_000


def _whole_component(pre: Presolved) -> np.ndarray:
    """Every candidate of the overlap-graph component holding a warm start: a connected cover."""
    plan = warm_start(pre, connectivity=True, deadline=time.perf_counter() + 10)
    assert plan is not None
    _, label = connected_components(pre.graph(), directed=False)
    return np.flatnonzero(label == label[plan[0]]).astype(np.int64)


def _reaches_optimum(problem: CoverProblem, seed: int, enabled: bool) -> None:
    expected = exhaustive_optimum(problem, connectivity=True)
    pre = presolved_connected(problem, enabled=enabled)
    if expected is None or pre is None or expected == 0:
        return
    start = _whole_component(pre)
    seen: list[int] = []

    def reported(plan: np.ndarray) -> None:
        assert check_solution(problem, pre.rows[plan], connectivity=True) == []
        seen.append(len(plan))

    res = improve_by_swaps(
        MoveArrays.of(pre),
        start,
        deadline=time.perf_counter() + 60,
        seed=seed,
        max_steps=STEPS,
        on_improve=reported,
    )
    assert check_solution(problem, pre.rows[res.chosen], connectivity=True) == []
    assert expected <= len(res.chosen) <= len(start)
    assert len(res.chosen) == expected
    assert seen == sorted(seen, reverse=True) and len(set(seen)) == len(seen)
    assert res.improvements == len(seen)
    if seen:
        assert seen[-1] == len(res.chosen)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 100_000),
    n_cand=st.integers(4, 12),
    pinned=st.booleans(),
    enabled=st.booleans(),
)
def test_reaches_the_exhaustive_optimum_on_random_instances(
    seed: int, n_cand: int, pinned: bool, enabled: bool
) -> None:
    _reaches_optimum(random_problem(seed, n_cand=n_cand, pinned=pinned), seed, enabled)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 100_000),
    n_cand=st.integers(8, 14),
    window=st.integers(2, 4),
    enabled=st.booleans(),
)
def test_reaches_the_exhaustive_optimum_on_relay_chains(
    seed: int, n_cand: int, window: int, enabled: bool
) -> None:
    _reaches_optimum(relay_problem(seed, n_cand, 24, window), seed, enabled)


def _relay() -> tuple[CoverProblem, Presolved]:
    problem = relay_problem(6, 14, 24, 3)  # connected optimum 9, plain 3 (exhaustive search)
    pre = presolved_connected(problem, enabled=False)
    assert pre is not None
    return problem, pre


def test_same_seed_and_steps_give_the_same_plan() -> None:
    _, pre = _relay()
    start = _whole_component(pre)
    arrays = MoveArrays.of(pre)
    runs = [
        improve_by_swaps(arrays, start, deadline=time.perf_counter() + 60, seed=7, max_steps=3000)
        for _ in range(2)
    ]
    assert np.array_equal(runs[0].chosen, runs[1].chosen)
    assert runs[0].steps == runs[1].steps == 3000


def test_a_stop_request_returns_the_start() -> None:
    _, pre = _relay()
    start = _whole_component(pre)
    res = improve_by_swaps(
        MoveArrays.of(pre), start, deadline=time.perf_counter() + 60, should_stop=lambda: True
    )
    assert np.array_equal(res.chosen, np.sort(start)) and res.steps == 0


def test_a_passed_deadline_returns_the_start() -> None:
    _, pre = _relay()
    start = _whole_component(pre)
    res = improve_by_swaps(MoveArrays.of(pre), start, deadline=time.perf_counter() - 1)
    assert np.array_equal(res.chosen, np.sort(start)) and res.steps == 0


def test_bad_starts_and_options_are_parameter_errors() -> None:
    _, pre = _relay()
    arrays = MoveArrays.of(pre)
    start = _whole_component(pre)
    later = time.perf_counter() + 10
    with pytest.raises(ParameterError, match="connected cover"):
        improve_by_swaps(arrays, start[:1], deadline=later)  # covers too little
    with pytest.raises(ParameterError, match="connected cover"):
        improve_by_swaps(arrays, np.array([], np.int64), deadline=later)
    with pytest.raises(ParameterError, match="connected cover"):
        improve_by_swaps(arrays, np.array([pre.n_candidates + 3]), deadline=later)
    with pytest.raises(ParameterError, match="noise"):
        improve_by_swaps(arrays, start, deadline=later, noise=1.5)
    with pytest.raises(ParameterError, match="swap_s"):
        LnsSettings(deadline=later, swap_s=-1.0)


def test_a_disconnected_start_is_a_parameter_error() -> None:
    problem, pre = _relay()
    arrays = MoveArrays.of(pre)
    start = _whole_component(pre)
    # Drop a cut vertex of the chain (the chain is a path-like graph): what is left is
    # disconnected but still covers the targets when the chain is long enough.
    for v in start:
        rest = start[start != v]
        covers = check_solution(problem, pre.rows[rest], connectivity=False) == []
        if covers and check_solution(problem, pre.rows[rest], connectivity=True) != []:
            with pytest.raises(ParameterError, match="connected cover"):
                improve_by_swaps(arrays, rest, deadline=time.perf_counter() + 10)
            return
    pytest.fail("the relay chain has no cut vertex whose removal keeps the cover")
