"""Tests of planner.network.greedy: valid plans, never better than the optimum, repair and
pruning."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from test_network import exhaustive_optimum, random_problem, unscanned_target_problem

from planner.errors import InfeasibleError, ParameterError
from planner.network.connectivity import overlap_adjacency, target_matrix
from planner.network.greedy import (
    best_connected_heuristic,
    cover_then_repair,
    greedy_cover,
    grow_connected,
    improve_connected,
    is_connected,
    prune,
    shortest_link,
)
from planner.network.milp import check_solution
from planner.network.problem import CoverProblem, problem_from_matrix


@pytest.mark.parametrize("seed", range(15))
@pytest.mark.parametrize("connectivity", [False, True])
def test_greedy_is_valid_and_not_better_than_the_optimum(seed: int, connectivity: bool) -> None:
    problem = random_problem(seed, pinned=seed % 3 == 0)
    best = exhaustive_optimum(problem, connectivity=connectivity)
    if best is None:
        with pytest.raises(InfeasibleError):
            greedy_cover(problem, connectivity=connectivity)
        return
    chosen = greedy_cover(problem, connectivity=connectivity)
    assert chosen.dtype == np.int64 and np.all(np.diff(chosen) > 0)
    assert check_solution(problem, chosen, connectivity=connectivity) == []
    assert len(chosen) >= best


def test_greedy_takes_the_largest_uncovered_length_first_then_prunes() -> None:
    # Candidate 2 scans the most (12 m) and is taken first; 0 and 1 are then needed for the end
    # pieces and make 2 redundant, so pruning removes it.
    scan = np.array(
        [
            [1, 1, 1, 0, 0, 0],
            [0, 0, 0, 1, 1, 1],
            [0, 1, 1, 1, 1, 0],
        ],
        bool,
    )
    problem = problem_from_matrix(scan, np.array([1.0, 3.0, 3.0, 3.0, 3.0, 1.0]))
    assert greedy_cover(problem, connectivity=False).tolist() == [0, 1]
    assert exhaustive_optimum(problem, connectivity=False) == 2


def test_repair_links_two_far_standpoints() -> None:
    # Pieces 0 and 1 are only scanned by candidates 0 and 3; 1 and 2 relay between them.
    scan = np.array(
        [
            [1, 0, 1, 0, 0],
            [0, 0, 1, 1, 0],
            [0, 0, 0, 1, 1],
            [0, 1, 0, 0, 1],
        ],
        bool,
    )
    target = np.array([True, True, False, False, False])
    problem = problem_from_matrix(scan, np.full(5, 5.0), target=target, min_overlap_m=5.0)
    plain = greedy_cover(problem, connectivity=False)
    assert plain.tolist() == [0, 3]
    linked = greedy_cover(problem, connectivity=True)
    assert linked.tolist() == [0, 1, 2, 3]
    assert check_solution(problem, linked) == []


def test_shortest_link_and_is_connected() -> None:
    path = sp.diags([np.ones(4), np.ones(4)], [1, -1], shape=(5, 5), format="csr").astype(bool)
    src = np.zeros(5, bool)
    src[0] = True
    goal = np.zeros(5, bool)
    goal[4] = True
    assert shortest_link(path, src, goal).tolist() == [1, 2, 3, 4]
    assert is_connected(path, np.array([1, 2, 3]))
    assert not is_connected(path, np.array([0, 2]))
    cut = path.tolil()
    cut[2, 3] = cut[3, 2] = False
    assert shortest_link(cut.tocsr(), src, goal) is None


def test_prune_removes_redundant_standpoints() -> None:
    cover = sp.csr_matrix(np.array([[1, 1, 0], [0, 1, 1], [1, 1, 1]], bool))
    weight = np.ones(3)
    forced = np.zeros(3, bool)
    assert prune(cover, weight, None, np.array([0, 1, 2]), forced).tolist() == [2]
    forced[0] = True
    assert prune(cover, weight, None, np.array([0, 1, 2]), forced).tolist() == [0, 2]


def _arrays(problem: CoverProblem):
    n = problem.n_candidates
    forced = np.zeros(n, bool)
    forced[problem.pinned] = True
    w = problem.piece_target_length_m[problem.targets]
    return target_matrix(problem), w, overlap_adjacency(problem), forced


@pytest.mark.parametrize("seed", range(10))
def test_connected_heuristics_are_valid(seed: int) -> None:
    problem = random_problem(seed, min_overlap_m=1.0)
    best = exhaustive_optimum(problem, connectivity=True)
    cover, w, adj, forced = _arrays(problem)
    got = best_connected_heuristic(cover, w, adj, forced)
    if best is None:
        assert got is None or check_solution(problem, got) != []
        return
    if got is not None:
        assert check_solution(problem, got) == []
        assert len(got) >= best
    seed_node = int(np.flatnonzero(np.diff(cover.indptr) > 0)[0])
    grown = grow_connected(cover, w, adj, forced, seed=seed_node)
    if grown is not None:
        assert check_solution(problem, grown) == []
    baseline = cover_then_repair(cover, w, None, forced)
    assert check_solution(problem, baseline, connectivity=False) == []


def test_unscanned_target_is_rejected() -> None:
    bad = unscanned_target_problem(0)
    with pytest.raises(ParameterError):
        greedy_cover(bad, connectivity=False)


@pytest.mark.parametrize("seed", range(8))
def test_local_search_keeps_a_valid_connected_cover(seed: int) -> None:
    for attempt in range(20):  # the first instance from this seed with a connected cover
        problem = random_problem(seed + 1000 * attempt, n_cand=11, min_overlap_m=1.0)
        cover, w, adj, forced = _arrays(problem)
        start = best_connected_heuristic(cover, w, adj, forced)
        if start is not None and check_solution(problem, start) == []:
            break
    else:
        raise AssertionError("no instance with a connected cover")
    # A deliberately bad start: every candidate of the start's component.
    comp = connected_components(adj, directed=False)[1]
    bloated = np.flatnonzero(comp == comp[start[0]])
    assert check_solution(problem, bloated) == []
    got = improve_connected(cover, w, adj, forced, bloated, max_tries=100)
    assert check_solution(problem, got) == []
    assert len(got) <= len(bloated)
    assert len(got) >= exhaustive_optimum(problem, connectivity=True)
    # The result is pruned: no single standpoint can be left out.
    for u in got:
        if not forced[u]:
            assert check_solution(problem, got[got != u]) != []
