"""Tests of planner.network.survey_time: the joint standpoint + route objective.

Known answers worked out by hand, the exact model against exhaustive search on tiny random
instances, the local search and the lower bound against the same reference, and the pipeline.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.errors import ParameterError
from planner.network.problem import CoverProblem, problem_from_matrix
from planner.network.survey_exact import refine_in_pool, solve_survey_time_exact
from planner.network.survey_time import (
    SurveyTimeOptions,
    improve_survey_time,
    is_feasible,
    survey_time_lower_bound,
)


def _euclid(xy: np.ndarray) -> np.ndarray:
    return np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))


def _far_pair_site() -> tuple[CoverProblem, np.ndarray]:
    """Pieces a, b, c. X scans a and b but stands 200 m from everything else; Y scans c.
    U, V, W scan one piece each and stand within 10 m of each other.

    Two-station covers ({X, Y}, {X, W}) walk a 400 m loop; {U, V, W} walks 5 + 5√2 + 5 ≈ 17.07 m.
    """
    scan = np.array([[1, 1, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]], bool)
    xy = np.array([[0, 0], [200, 0], [200, 10], [205, 10], [200, 15]], float)
    return problem_from_matrix(scan, np.ones(3), xy=xy), _euclid(xy)


def test_one_more_station_saves_the_walk_around() -> None:
    prob, d = _far_pair_site()
    opts = SurveyTimeOptions(scan_time_s=120, walk_speed_mps=1.0, connectivity=False)
    res = solve_survey_time_exact(prob, d, opts, hint=np.array([0, 1]))
    assert res.chosen.tolist() == [2, 3, 4]
    assert res.status == "optimal"
    # 3 * 120 s + (5 + 5 + 5√2) m / 1 m/s, by hand
    assert res.total_s == pytest.approx(360 + 10 + 5 * math.sqrt(2), abs=1e-6)


def test_huge_scan_time_reduces_to_minimum_count_then_shortest_route() -> None:
    prob, d = _far_pair_site()
    opts = SurveyTimeOptions(scan_time_s=1e6, connectivity=False)
    res = solve_survey_time_exact(prob, d, opts)
    assert len(res.chosen) == 2  # the minimum count
    # among 2-covers {X, Y} (400 m) and {X, W} (2 * 200.56 m), the shorter loop
    assert res.chosen.tolist() == [0, 1]
    assert res.length_m == pytest.approx(400.0)


def test_tiny_scan_time_gives_the_shortest_route_cover() -> None:
    prob, d = _far_pair_site()
    opts = SurveyTimeOptions(scan_time_s=1e-6, connectivity=False)
    res = solve_survey_time_exact(prob, d, opts)
    assert res.chosen.tolist() == [2, 3, 4]
    assert res.length_m == pytest.approx(10 + 5 * math.sqrt(2))


def test_local_search_finds_the_split_move() -> None:
    prob, d = _far_pair_site()
    opts = SurveyTimeOptions(scan_time_s=120, connectivity=False)
    bound = survey_time_lower_bound(prob, opts, count_bound=2)
    res = improve_survey_time(
        prob, np.array([0, 1]), opts, distance=lambda r: d[np.ix_(r, r)], bound_s=bound
    )
    assert res.chosen.tolist() == [2, 3, 4]
    assert res.moves >= 1
    assert res.bound_s <= res.total_s


def test_single_station_plan_is_found() -> None:
    scan = np.array([[1, 1], [1, 0], [0, 1]], bool)
    xy = np.array([[0, 0], [50, 0], [0, 50]], float)
    prob = problem_from_matrix(scan, np.ones(2), xy=xy)
    res = solve_survey_time_exact(prob, _euclid(xy), SurveyTimeOptions(connectivity=False))
    assert res.chosen.tolist() == [0]
    assert res.total_s == pytest.approx(120.0)
    assert res.method == "single"


def test_infeasible_start_is_refused() -> None:
    prob, d = _far_pair_site()
    with pytest.raises(ParameterError, match="not feasible"):
        improve_survey_time(
            prob, np.array([0]), SurveyTimeOptions(connectivity=False),
            distance=lambda r: d[np.ix_(r, r)], bound_s=0.0,
        )  # fmt: skip


def test_options_are_validated() -> None:
    with pytest.raises(ParameterError):
        SurveyTimeOptions(scan_time_s=0)
    with pytest.raises(ParameterError):
        SurveyTimeOptions(walk_speed_mps=float("nan"))


# --------------------------------------------------------------------------------------------
# Exhaustive reference on tiny random instances
# --------------------------------------------------------------------------------------------


def _tour_brute(d: np.ndarray, closed: bool) -> float:
    k = len(d)
    if k <= 1:
        return 0.0
    best = math.inf
    for perm in itertools.permutations(range(1, k)) if closed else itertools.permutations(range(k)):
        seq = (0, *perm) if closed else perm
        length = sum(d[seq[i], seq[i + 1]] for i in range(len(seq) - 1))
        if closed:
            length += d[seq[-1], seq[0]]
        best = min(best, length)
    return best


def _exhaustive(prob: CoverProblem, d: np.ndarray, opts: SurveyTimeOptions) -> float:
    from planner.network.survey_time import overlap_adjacency

    adj = overlap_adjacency(prob)
    n = prob.n_candidates
    best = math.inf
    for k in range(1, n + 1):
        for s in itertools.combinations(range(n), k):
            s_arr = np.array(s)
            if not is_feasible(prob, s_arr, connectivity=opts.connectivity, adj=adj):
                continue
            best = min(best, opts.seconds(k, _tour_brute(d[np.ix_(s_arr, s_arr)], opts.closed)))
    return best


@st.composite
def _instances(draw: st.DrawFn) -> tuple[CoverProblem, np.ndarray, SurveyTimeOptions]:
    n = draw(st.integers(3, 7))
    g = draw(st.integers(2, 5))
    rng = np.random.default_rng(draw(st.integers(0, 10_000)))
    scan = rng.random((n, g)) < 0.45
    scan[rng.integers(0, n, g), np.arange(g)] = True  # every piece has a scanner
    xy = rng.uniform(0, 100, (n, 2))
    overlap = draw(st.sampled_from([0.0, 1.0, 2.0]))
    prob = problem_from_matrix(scan, rng.uniform(0.5, 2.0, g), xy=xy, min_overlap_m=overlap)
    opts = SurveyTimeOptions(
        scan_time_s=draw(st.sampled_from([1.0, 30.0, 120.0])),
        walk_speed_mps=1.0,
        closed=draw(st.booleans()),
        connectivity=draw(st.booleans()),
        time_limit_s=20.0,
    )
    return prob, _euclid(xy), opts


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_instances())
def test_exact_model_agrees_with_exhaustive_search(inst) -> None:  # type: ignore[no-untyped-def]
    prob, d, opts = inst
    ref = _exhaustive(prob, d, opts)
    if not math.isfinite(ref):
        return  # no connected cover: the count stage reports infeasibility before this
    res = solve_survey_time_exact(prob, d, opts)
    assert res.status == "optimal"
    assert res.total_s == pytest.approx(ref, rel=1e-6, abs=1e-6)
    assert survey_time_lower_bound(prob, opts, count_bound=1) <= ref + 1e-6


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_instances())
def test_local_search_is_feasible_and_never_worse_than_its_start(inst) -> None:  # type: ignore[no-untyped-def]
    prob, d, opts = inst
    ref = _exhaustive(prob, d, opts)
    if not math.isfinite(ref):
        return
    start = np.arange(prob.n_candidates)  # every candidate: feasible whenever anything is
    from planner.network.survey_time import heuristic_tour, overlap_adjacency

    if not is_feasible(prob, start, connectivity=opts.connectivity, adj=overlap_adjacency(prob)):
        return
    start_cost = opts.seconds(len(start), heuristic_tour(d, closed=opts.closed)[1])
    bound = survey_time_lower_bound(prob, opts, count_bound=1)
    res = improve_survey_time(prob, start, opts, distance=lambda r: d[np.ix_(r, r)], bound_s=bound)
    assert is_feasible(
        prob, res.chosen, connectivity=opts.connectivity, adj=overlap_adjacency(prob)
    )
    assert res.total_s <= start_cost + 1e-6
    assert res.total_s >= ref - 1e-6
    assert res.bound_s <= ref + 1e-6


@pytest.mark.parametrize("closed", [True, False])
def test_two_clusters_are_joined_into_one_route(closed: bool) -> None:
    """Four pieces, each scanned by one candidate only, in two pairs 100 m apart: the route must
    join the pairs (constraints (4)); two back-and-forth walks of 2 m would be shorter but are
    not one route."""
    scan = np.eye(4, dtype=bool)
    xy = np.array([[0, 0], [1, 0], [100, 0], [101, 0]], float)
    prob = problem_from_matrix(scan, np.ones(4), xy=xy)
    opts = SurveyTimeOptions(scan_time_s=10, connectivity=False, closed=closed)
    res = solve_survey_time_exact(prob, _euclid(xy), opts)
    assert res.chosen.tolist() == [0, 1, 2, 3]
    assert res.total_s == pytest.approx(40 + (202 if closed else 101))


def test_connectivity_adds_a_linking_station() -> None:
    """Two scanners of disjoint walls share no wall (no overlap edge); a third that shares wall
    with both must join them when connectivity is required (constraints (5))."""
    scan = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 1]], bool)
    length = np.array([1.0, 1.0, 5.0, 5.0])
    target = np.array([True, True, False, False])
    xy = np.array([[0, 0], [10, 0], [5, 0]], float)
    prob = problem_from_matrix(scan, length, xy=xy, target=target, min_overlap_m=5.0)
    plain = solve_survey_time_exact(prob, _euclid(xy), SurveyTimeOptions(connectivity=False))
    conn = solve_survey_time_exact(prob, _euclid(xy), SurveyTimeOptions(connectivity=True))
    assert plain.chosen.tolist() == [0, 1]
    assert conn.chosen.tolist() == [0, 1, 2]


# --------------------------------------------------------------------------------------------
# The pipeline and the CLI
# --------------------------------------------------------------------------------------------


def _square_plans(**changes: object) -> tuple[dict, dict]:
    from conftest import SAMPLES

    from planner.params import PlanParameters
    from planner.pipeline import make_plan, prepare
    from planner.site.model import load_site

    site = load_site(SAMPLES / "square.geojson")
    base = PlanParameters(min_overlap_m=10.0, **changes)  # type: ignore[arg-type]
    prep = prepare(site, base)
    count = make_plan(site, base, prepared=prep, time_limit_s=20).plan
    timed = make_plan(
        site, base.replace(objective="survey-time"), prepared=prep, time_limit_s=8
    ).plan
    return count, timed


def test_every_plan_reports_its_survey_time_and_survey_time_never_loses() -> None:
    count, timed = _square_plans(scan_time_s=60.0, walk_speed_mps=0.5)
    for plan in (count, timed):
        st_ = plan["survey_time_s"]
        n = len(plan["standpoints"])
        assert st_["scans"] == pytest.approx(60.0 * n)
        assert st_["walking"] == pytest.approx(plan["route"]["length_m"] / 0.5, abs=0.1)
        assert st_["total"] == pytest.approx(st_["scans"] + st_["walking"], abs=0.1)
    assert timed["survey_time_s"]["total"] <= count["survey_time_s"]["total"] + 0.1
    sv = timed["solver"]["survey_time"]
    assert sv["bound_s"] <= timed["survey_time_s"]["total"] + 0.1
    assert sv["count_plan_stations"] == len(count["standpoints"])
    assert timed["coverage"]["uncovered"] == [] and timed["network"]["connected"]
    assert timed["parameters"]["objective"] == "survey-time"


def test_huge_scan_time_keeps_the_minimum_count() -> None:
    count, timed = _square_plans(scan_time_s=1e6)
    assert len(timed["standpoints"]) == len(count["standpoints"]) == 3


def test_cli_objective_flags(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from conftest import SAMPLES

    from planner.cli.main import main

    out = tmp_path / "plan.json"
    rc = main(["plan", str(SAMPLES / "square.geojson"), "--min-overlap-m", "10",
               "--objective", "survey-time", "--scan-time-s", "90", "--walk-speed-mps", "0.8",
               "--time-limit-s", "8",
               "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "survey time:" in text and "survey-time objective:" in text
    import json

    plan = json.loads(out.read_text())
    assert plan["parameters"]["scan_time_s"] == 90.0
    assert plan["parameters"]["walk_speed_mps"] == 0.8
    assert main(["plan", str(SAMPLES / "square.geojson"), "--objective", "fastest"]) == 2
    assert "invalid choice: 'fastest'" in capsys.readouterr().err
    assert main(["plan", str(SAMPLES / "square.geojson"), "--objective", "survey-time",
                 "--start", "0", "--quiet"]) == 2  # fmt: skip


def test_pool_refinement_keeps_a_feasible_plan_of_the_whole_problem() -> None:
    """From the every-candidate plan of the far-pair site, the pool MILP finds {U, V, W}; the
    status and bound stay those of the search (the pool is not the whole problem)."""
    from planner.network.survey_time import SurveyTimeResult, heuristic_tour

    prob, d = _far_pair_site()
    opts = SurveyTimeOptions(scan_time_s=120, connectivity=False)
    rows = np.arange(5)
    order, length = heuristic_tour(d, closed=True)
    cur = SurveyTimeResult(rows, order, length, opts.seconds(5, length), 300.0, "feasible",
                           "local-search", 0.0)  # fmt: skip
    res = refine_in_pool(prob, cur, opts, distance=lambda r: d[np.ix_(r, r)], per_station=2)
    assert res.chosen.tolist() == [2, 3, 4]
    assert res.status == "feasible" and res.bound_s == 300.0
    assert res.total_s == pytest.approx(370 + 5 * math.sqrt(2))
    assert sorted(res.order.tolist()) == [0, 1, 2]
