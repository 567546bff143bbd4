"""Tests of planner.network.connectivity: exact feasibility, bottleneck overlap, unlinked groups."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from test_network import exhaustive_optimum, random_problem

from planner.network.connectivity import (
    analyse_connectivity,
    max_connectable_overlap,
    maximum_spanning_forest,
    overlap_adjacency,
)
from planner.network.problem import problem_from_matrix


def _two_corners() -> object:
    """Four pieces (walls) of 10 m; candidates see two neighbouring walls each (a square)."""
    scan = np.array(
        [
            [1, 1, 0, 0],  # corner A: walls 0, 1
            [1, 1, 0, 0],
            [0, 0, 1, 1],  # corner C: walls 2, 3
            [0, 1, 1, 0],  # corner B: walls 1, 2
        ],
        bool,
    )
    return problem_from_matrix(scan, np.full(4, 10.0), min_overlap_m=15.0)


def test_feasible_when_one_component_covers_everything() -> None:
    problem = dataclasses.replace(_two_corners(), min_overlap_m=10.0)
    rep = analyse_connectivity(problem)
    assert rep.feasible and rep.message == "" and rep.unlinked == []
    assert rep.max_connectable_overlap_m == pytest.approx(10.0)


def test_infeasible_reports_maximal_groups_and_the_bottleneck() -> None:
    rep = analyse_connectivity(_two_corners())
    assert not rep.feasible
    groups = sorted(sorted(g.tolist()) for g in rep.unlinked)
    assert groups == [[0, 1], [1, 2], [2, 3]]
    assert rep.max_connectable_overlap_m == pytest.approx(10.0)
    assert "10.00 m" in rep.message and "3 groups" in rep.message


def test_single_candidate_covering_everything_needs_no_overlap() -> None:
    scan = np.array([[1, 1, 1], [1, 0, 0]], bool)
    problem = problem_from_matrix(scan, np.ones(3), min_overlap_m=100.0)
    assert math.isinf(max_connectable_overlap(problem))
    assert analyse_connectivity(problem).feasible


def test_no_shared_wall_means_no_threshold_links() -> None:
    scan = np.array([[1, 0], [0, 1]], bool)
    problem = problem_from_matrix(scan, np.ones(2), min_overlap_m=0.5)
    assert max_connectable_overlap(problem) is None
    rep = analyse_connectivity(problem)
    assert not rep.feasible and "No positive min_overlap_m" in rep.message


def test_pins_in_separate_parts_are_infeasible() -> None:
    problem = dataclasses.replace(_two_corners(), pinned=np.array([0, 2]))
    rep = analyse_connectivity(problem)
    assert not rep.feasible and "pinned" in rep.message
    # At 10 m the walls alone can be linked, but a pin outside every useful part cannot.
    scan = np.array([[1, 1, 0], [0, 1, 1], [0, 0, 0]], bool)
    lone = problem_from_matrix(scan, np.full(3, 10.0), min_overlap_m=10.0, pinned=np.array([2]))
    rep = analyse_connectivity(lone)
    assert not rep.feasible
    assert "pinned standpoints (rows 2)" in rep.message


@pytest.mark.parametrize("seed", range(12))
def test_feasibility_and_bottleneck_match_brute_force(seed: int) -> None:
    problem = random_problem(seed, n_cand=9, n_pieces=14)
    rep = analyse_connectivity(problem)
    assert rep.feasible == (exhaustive_optimum(problem, connectivity=True) is not None)
    # The bottleneck: feasible at L*, infeasible just above (checked by enumeration).
    lstar = max_connectable_overlap(problem)
    if lstar is None or math.isinf(lstar):
        return
    at = dataclasses.replace(problem, min_overlap_m=lstar)
    above = dataclasses.replace(problem, min_overlap_m=lstar + 1e-6)
    assert exhaustive_optimum(at, connectivity=True) is not None
    assert exhaustive_optimum(above, connectivity=True) is None


@pytest.mark.parametrize("seed", range(30))
def test_bottleneck_from_a_known_feasible_overlap_is_the_same(seed: int) -> None:
    problem = random_problem(seed, n_cand=12, n_pieces=16)
    lstar = max_connectable_overlap(problem)
    if lstar is None or math.isinf(lstar):
        return
    for known in (lstar, lstar / 2, lstar / 3):  # every overlap up to L* is feasible
        assert max_connectable_overlap(problem, feasible_at_m=known) == lstar
    # a wrong claim (above L*) still gives the right answer, from every positive overlap
    assert max_connectable_overlap(problem, feasible_at_m=lstar * 2 + 1) == lstar
    _edges, weight = maximum_spanning_forest(problem, at_least_m=lstar / 2)
    assert len(weight) and weight.min() >= lstar / 2


def test_spanning_forest_has_the_thresholded_components() -> None:
    from scipy.sparse.csgraph import connected_components

    problem = random_problem(3, n_cand=12)
    edges, weight = maximum_spanning_forest(problem)
    n = problem.n_candidates
    for threshold in np.unique(weight):
        e = edges[weight >= threshold]
        forest = np.zeros((n, n), bool)
        forest[e[:, 0], e[:, 1]] = forest[e[:, 1], e[:, 0]] = True
        full = overlap_adjacency(problem, min_overlap_m=float(threshold))
        a = connected_components(forest, directed=False)[1]
        b = connected_components(full, directed=False)[1]
        same = {(x, y) for x, y in itertools.combinations(range(n), 2) if a[x] == a[y]}
        assert same == {(x, y) for x, y in itertools.combinations(range(n), 2) if b[x] == b[y]}


@pytest.mark.parametrize("seed", range(8))
def test_overlap_adjacency_is_the_thresholded_overlap(seed: int) -> None:
    """The fast CSR construction equals the definition: ``overlap >= L`` off the diagonal."""
    problem = random_problem(seed, n_cand=15, n_pieces=12)
    dense = problem.overlap_m.toarray()
    rows = np.array([0, 3, 4, 7, 11, 14])
    for threshold in (0.5, 5.0, float(np.median(dense[dense > 0]))):
        want = dense >= threshold - 1e-9
        np.fill_diagonal(want, False)
        got = overlap_adjacency(problem, min_overlap_m=threshold)
        assert got.dtype == bool and got.has_sorted_indices
        np.testing.assert_array_equal(got.toarray(), want)
        sub = overlap_adjacency(problem, min_overlap_m=threshold, rows=rows)
        np.testing.assert_array_equal(sub.toarray(), want[np.ix_(rows, rows)])


@pytest.mark.parametrize("seed", range(6))
def test_precomputed_matrices_give_the_same_report(seed: int) -> None:
    from planner.network.connectivity import target_matrix

    problem = random_problem(seed, n_cand=10, n_pieces=14)
    a = analyse_connectivity(problem)
    b = analyse_connectivity(
        problem, cover=target_matrix(problem), adjacency=overlap_adjacency(problem)
    )
    assert a.feasible == b.feasible and a.max_connectable_overlap_m == b.max_connectable_overlap_m
    np.testing.assert_array_equal(a.component, b.component)
    np.testing.assert_array_equal(a.feasible_components, b.feasible_components)
