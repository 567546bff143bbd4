"""The exact small-``k`` search of :mod:`planner.network.kcover` against exhaustive search.

Known answers: on every small random instance and relay chain (connected optimum up to 6 above
the plain one) the search finds a connected cover of the optimum's size, re-checked by
``check_solution`` on the original problem, and proves that none with one standpoint fewer
exists; with presolve on and off, pinned or not. A hand-worked square, and a stop before the
first node.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_network import (
    exhaustive_optimum,
    presolved_connected,
    random_problem,
    relay_gaps,
    relay_problem,
)

from planner.network.check import check_solution
from planner.network.kcover import KCoverResult, connected_cover_at_most
from planner.network.milp import NetworkOptions, solve_network
from planner.network.problem import CoverProblem, problem_from_matrix


def _agrees(problem: CoverProblem, enabled: bool) -> None:
    expected = exhaustive_optimum(problem, connectivity=True)
    pre = presolved_connected(problem, enabled=enabled)
    if expected is None:
        assert pre is None
        return
    assert pre is not None
    if expected > 0:  # (an instance without targets needs no standpoint)
        below = connected_cover_at_most(pre, expected - 1, time_limit_s=30)
        assert below.status == "none"
    at = connected_cover_at_most(pre, expected, time_limit_s=30)
    assert at.status == "found"
    assert len(at.chosen) == expected
    assert check_solution(problem, pre.rows[at.chosen], connectivity=True) == []
    above = connected_cover_at_most(pre, expected + 2, time_limit_s=30)
    assert above.status == "found" and len(above.chosen) <= expected + 2
    assert check_solution(problem, pre.rows[above.chosen], connectivity=True) == []


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 100_000),
    n_cand=st.integers(4, 12),
    pinned=st.booleans(),
    enabled=st.booleans(),
)
def test_random_instances_agree_with_exhaustive_search(
    seed: int, n_cand: int, pinned: bool, enabled: bool
) -> None:
    _agrees(random_problem(seed, n_cand=n_cand, pinned=pinned), enabled)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 100_000), window=st.integers(3, 4), enabled=st.booleans())
def test_relay_chains_agree_with_exhaustive_search(seed: int, window: int, enabled: bool) -> None:
    problem = relay_problem(seed, 13, 24, window)
    plain = exhaustive_optimum(problem, connectivity=False)
    connected = exhaustive_optimum(problem, connectivity=True)
    assert plain is not None
    if connected is not None and enabled:
        assert connected >= plain
    _agrees(problem, enabled)


def test_relay_chains_include_optima_well_above_the_plain_cover() -> None:
    """The relay family is what the property test above is for: connected optima several
    standpoints above the plain optimum (else it would test little beyond the plain cover)."""
    gaps = relay_gaps(range(12), 13, 24, 3)
    assert len(gaps) >= 5 and max(gaps) >= 5


def square() -> CoverProblem:
    """Four walls of a square building, one candidate off each corner scanning the two walls
    at that corner; corners sharing a wall overlap, opposite corners do not. The plain optimum
    is 2 (opposite corners) but they share no wall: the connected optimum is 3."""
    scan = np.array(
        [
            [1, 1, 0, 0],
            [0, 1, 1, 0],
            [0, 0, 1, 1],
            [1, 0, 0, 1],
        ],
        bool,
    )
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    return problem_from_matrix(scan, np.full(4, 10.0), xy=xy, min_overlap_m=5.0)


def test_square_by_hand() -> None:
    problem = square()
    assert exhaustive_optimum(problem, connectivity=False) == 2
    pre = presolved_connected(problem, enabled=False)
    assert pre is not None
    assert connected_cover_at_most(pre, 2, time_limit_s=5).status == "none"
    out = connected_cover_at_most(pre, 3, time_limit_s=5)
    assert out.status == "found" and len(out.chosen) == 3
    assert check_solution(problem, pre.rows[out.chosen], connectivity=True) == []


def test_a_stop_flag_set_before_the_start_stops_or_answers_correctly() -> None:
    """The flag is polled every few hundred nodes: the answer is "stopped", or, on a search
    that ends sooner, the exact answer."""
    for seed in range(6):
        problem = relay_problem(seed, 13, 24, 3)
        expected = exhaustive_optimum(problem, connectivity=True)
        pre = presolved_connected(problem, enabled=False)
        if expected is None or pre is None:
            continue
        out = connected_cover_at_most(pre, expected - 1, time_limit_s=30, stop=np.ones(1, np.int8))
        assert out.status in ("stopped", "none")


def test_k_below_the_forced_count_is_none() -> None:
    checked = 0
    for seed in range(40):
        pre = presolved_connected(random_problem(seed, n_cand=8, pinned=True), enabled=True)
        if pre is None or not pre.forced.any():
            continue
        forced = int(pre.forced.sum())
        assert connected_cover_at_most(pre, forced - 1, time_limit_s=5).status == "none"
        checked += 1
    assert checked >= 5


# ---------------------------------------------------------------------------------------------
# Inside solve_network (stage 3a)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [3, 6, 7, 8, 9, 10])
def test_solve_network_proves_relay_chains_with_the_exact_search(seed: int) -> None:
    problem = relay_problem(seed, 13, 24, 3)
    expected = exhaustive_optimum(problem, connectivity=True)
    assert expected is not None
    res = solve_network(problem, NetworkOptions(time_limit_s=30, lns_process=False))
    assert res.status == "optimal" and res.objective == expected == res.bound
    assert check_solution(problem, res.chosen) == []
    assert res.model_size["kcover_nodes"] > 0
    assert "variables" not in res.model_size  # no MILP was built


def test_a_search_cut_short_leaves_the_proof_to_the_milp(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.network.milp as milp

    calls = []

    def stopped(*_args: object, **_kwargs: object) -> KCoverResult:
        calls.append(1)
        return KCoverResult(status="stopped", chosen=np.zeros(0, np.int64), nodes=256)

    monkeypatch.setattr(milp, "connected_cover_at_most", stopped)  # as at its time limit
    problem = relay_problem(9, 13, 24, 3)
    expected = exhaustive_optimum(problem, connectivity=True)
    res = solve_network(problem, NetworkOptions(time_limit_s=30, lns_process=False))
    assert calls == [1]  # asked once, then the MILP
    assert res.status == "optimal" and res.objective == expected == res.bound
    assert res.model_size["variables"] > 0
    assert check_solution(problem, res.chosen) == []


def test_a_stop_request_reaches_the_search() -> None:
    problem = relay_problem(9, 13, 24, 3)
    expected = exhaustive_optimum(problem, connectivity=True)
    pre = presolved_connected(problem, enabled=False)
    assert expected is not None and pre is not None
    out = connected_cover_at_most(pre, expected - 1, time_limit_s=30, should_stop=lambda: True)
    assert out.status in ("stopped", "none")
    res = solve_network(problem, NetworkOptions(time_limit_s=30, stop=lambda: True))
    assert res.status == "feasible" and check_solution(problem, res.chosen) == []


def test_exact_search_off_runs_no_search() -> None:
    problem = relay_problem(9, 13, 24, 3)
    res = solve_network(problem, NetworkOptions(time_limit_s=30, exact_search=False))
    assert "kcover_nodes" not in res.model_size
    assert res.status == "optimal"
