"""The standpoint network against the issue's known answers and exhaustive search.

Hand-worked cases on the square teaching site, exhaustive search over every subset on tiny
random instances (plain and connected covers), greedy >= MILP, flow == cuts, and the time-limit
behaviour. Solutions are re-checked with an independent brute-force checker written here.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import SAMPLES
from scipy.sparse.csgraph import connected_components

from planner.coverage.pieces import cover_problem
from planner.network.greedy import greedy_cover
from planner.network.milp import NetworkOptions, solve_network
from planner.network.problem import CoverProblem, problem_from_matrix
from planner.params import PlanParameters
from planner.pipeline import prepare
from planner.site.model import load_site


def is_connected_cover(problem: CoverProblem, chosen) -> bool:
    chosen = np.asarray(sorted(chosen), np.int64)
    if len(chosen) == 0:
        return False
    scan = problem.scan.toarray()
    if not scan[chosen][:, problem.targets].any(axis=0).all():
        return False
    ov = problem.overlap_m.toarray()[np.ix_(chosen, chosen)]
    adj = (ov >= problem.min_overlap_m - 1e-9) & ~np.eye(len(chosen), dtype=bool)
    n, _ = connected_components(sp.csr_matrix(adj), directed=False)
    return n == 1


def is_cover(problem: CoverProblem, chosen) -> bool:
    chosen = np.asarray(sorted(chosen), np.int64)
    scan = problem.scan.toarray()
    return bool(scan[chosen][:, problem.targets].any(axis=0).all())


def brute_force_optimum(problem: CoverProblem, connectivity: bool) -> int | None:
    n = problem.n_candidates
    check = is_connected_cover if connectivity else is_cover
    for k in range(1, n + 1):
        for sub in itertools.combinations(range(n), k):
            if check(problem, sub):
                return k
    return None


def random_geometric_problem(seed: int, n: int = 9, pieces: int = 14) -> CoverProblem:
    """Candidates on a line of walls, each scanning a contiguous run of pieces (geometric)."""
    rng = np.random.default_rng(seed)
    scan = np.zeros((n, pieces), bool)
    for i in range(n):
        a = rng.integers(0, pieces)
        length = rng.integers(2, 6)
        scan[i, a : a + length] = True
        if rng.random() < 0.3:  # a second wall
            b = rng.integers(0, pieces)
            scan[i, b : b + 2] = True
    lengths = rng.uniform(1.0, 6.0, pieces)
    return problem_from_matrix(scan, lengths, min_overlap_m=float(rng.uniform(1.0, 4.0)))


@pytest.fixture(scope="module")
def square():
    site = load_site(SAMPLES / "square.geojson")
    return site, prepare(site, PlanParameters())


def square_problem(square, min_overlap_m: float) -> CoverProblem:
    site, prep = square
    params = PlanParameters(min_overlap_m=min_overlap_m)
    return cover_problem(prep.coverage, params, n_walls=len(site.walls))


def test_square_needs_two_without_connectivity(square):
    res = solve_network(square_problem(square, 50.0), NetworkOptions(connectivity=False))
    assert res.status == "optimal" and res.objective == 2 and res.bound == 2


@pytest.mark.parametrize("model", ["flow", "cuts"])
def test_square_needs_three_with_connectivity_at_10m(square, model):
    prob = square_problem(square, 10.0)
    res = solve_network(prob, NetworkOptions(connectivity_model=model))
    assert res.status == "optimal" and res.objective == 3 and res.gap == 0
    assert is_connected_cover(prob, res.chosen)


def test_square_is_infeasible_at_25m_and_says_so(square):
    res = solve_network(square_problem(square, 25.0), NetworkOptions())
    assert res.status == "infeasible" and len(res.chosen) == 0
    assert "25" in res.message and "min_overlap_m" in res.message
    assert res.max_connectable_overlap_m == pytest.approx(20.0, abs=0.01)
    assert len(res.unlinked) == 4


@pytest.mark.parametrize("seed", range(12))
def test_optimal_equals_exhaustive_search(seed):
    prob = random_geometric_problem(seed)
    for connectivity in (False, True):
        best = brute_force_optimum(prob, connectivity)
        res = solve_network(prob, NetworkOptions(connectivity=connectivity, time_limit_s=20))
        if best is None:
            assert res.status == "infeasible"
            continue
        assert res.status == "optimal", res.message
        assert res.objective == best == len(res.chosen)
        ok = is_connected_cover if connectivity else is_cover
        assert ok(prob, res.chosen)
        greedy = greedy_cover(prob, connectivity=connectivity)
        assert ok(prob, greedy)
        assert len(greedy) >= res.objective


@pytest.mark.parametrize("seed", range(6))
def test_flow_and_cuts_agree(seed):
    prob = random_geometric_problem(100 + seed, n=12, pieces=18)
    a = solve_network(prob, NetworkOptions(connectivity_model="flow", time_limit_s=20))
    b = solve_network(prob, NetworkOptions(connectivity_model="cuts", time_limit_s=20))
    assert a.status == b.status
    if a.status == "optimal":
        assert a.objective == b.objective


def test_pinned_rows_are_chosen():
    prob = random_geometric_problem(3)
    base = solve_network(prob, NetworkOptions(connectivity=False))
    extra = int(np.setdiff1d(np.arange(prob.n_candidates), base.chosen)[0])
    pinned = problem_from_matrix(
        prob.scan, prob.piece_length_m, min_overlap_m=prob.min_overlap_m, pinned=np.array([extra])
    )
    res = solve_network(pinned, NetworkOptions(connectivity=False))
    assert extra in res.chosen and res.objective >= base.objective


def test_time_limit_returns_a_valid_plan_with_an_honest_gap():
    # the campus at the paper's parameters with an absurdly short limit
    campus = load_site(SAMPLES / "campus.geojson")
    cprep = prepare(campus, PlanParameters())
    prob = cover_problem(cprep.coverage, PlanParameters(), n_walls=len(campus.walls))
    res = solve_network(prob, NetworkOptions(time_limit_s=0.5))
    assert res.status in ("feasible", "optimal")
    assert is_connected_cover(prob, res.chosen)
    assert res.objective == len(res.chosen)
    assert res.bound <= res.objective
    assert res.gap == pytest.approx((res.objective - res.bound) / res.objective)
    if res.status == "feasible":
        assert res.gap > 0
    else:
        assert res.gap == 0
