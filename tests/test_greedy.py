"""Tests of planner.network.greedy: valid plans, never better than the optimum, repair and
pruning."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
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
    row_sums,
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


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 25), st.floats(0.0, 0.4), st.integers(1, 12))
def test_is_connected_equals_the_components_of_the_sliced_graph(seed, n, density, k):
    rng = np.random.default_rng(seed)
    upper = np.triu(rng.random((n, n)) < density, 1)
    adj = sp.csr_matrix(upper | upper.T)
    chosen = rng.integers(0, n, k)  # repeats allowed
    rows = np.unique(chosen)
    expected = len(rows) <= 1 or connected_components(adj[rows][:, rows], directed=False)[0] == 1
    assert is_connected(adj, chosen) == expected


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


# --------------------------------------------------------------------------------------------
# Memory-lean kernels of the greedy (session 6): identical to the scipy/bincount forms
# --------------------------------------------------------------------------------------------


def _random_bool_csr(seed: int, m: int, q: int, density: float, int64: bool) -> sp.csr_matrix:
    rng = np.random.default_rng(seed)
    mat = sp.random(m, q, density=density, format="csr", random_state=rng, dtype=float)
    mat.data = rng.random(mat.nnz) < 0.8  # some explicitly stored False entries
    out = sp.csr_matrix((mat.data, mat.indices, mat.indptr), shape=(m, q))
    if int64:
        out.indices = out.indices.astype(np.int64)
        out.indptr = out.indptr.astype(np.int64)
    return out


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 40),
    st.integers(1, 40),
    st.floats(0.0, 0.6),
    st.booleans(),
)
def test_row_sums_equal_the_dense_product(seed, m, q, density, int64):
    mat = _random_bool_csr(seed, m, q, density, int64)
    values = np.random.default_rng(seed + 1).integers(-(10**12), 10**12, q)
    expected = mat.toarray().astype(np.int64) @ values  # stored False entries add nothing
    got = row_sums(mat, values)
    assert got.dtype == np.int64 and np.array_equal(got, expected)
    with pytest.raises(ParameterError, match="shape"):
        row_sums(mat, values[:-1])


def _old_cover_then_repair(cover, weight, forced):
    """The greedy loop as it was before session 6 (scipy product, bincount update)."""
    chosen = np.flatnonzero(forced).astype(np.int64)
    counts = np.zeros(cover.shape[1], np.int64)
    if len(chosen):
        np.add.at(counts, cover[chosen].indices, 1)
    uncovered = counts == 0
    w_um = np.rint(np.asarray(weight, float) * 1e6).astype(np.int64)
    key = w_um * (cover.shape[1] + 1) + 1
    gain = cover @ np.where(uncovered, key, 0)
    scanners = cover.tocsc()
    while uncovered.any():
        best = int(np.argmax(gain))
        chosen = np.append(chosen, best)
        cols = cover.indices[cover.indptr[best] : cover.indptr[best + 1]]
        new = cols[uncovered[cols]]
        uncovered[new] = False
        if len(new):
            starts = scanners.indptr[new]
            lens = scanners.indptr[new + 1] - starts
            offset = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
            who = scanners.indices[offset + np.arange(int(lens.sum()))]
            drop = np.repeat(key[new], lens).astype(np.float64)
            gain -= np.rint(np.bincount(who, drop, len(gain))).astype(np.int64)
    return prune(cover, weight, None, chosen, forced)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 30), st.integers(1, 40), st.booleans())
def test_greedy_cover_is_the_old_greedy(seed, m, q, pin):
    rng = np.random.default_rng(seed)
    dense = rng.random((m, q)) < 0.25
    dense[rng.integers(0, m, q), np.arange(q)] = True  # every piece has a scanner
    cover = sp.csr_matrix(dense)
    weight = rng.choice([0.5, 1.0, 2.5, 7.25], q) * rng.integers(1, 4, q)  # many ties
    forced = np.zeros(m, bool)
    if pin:
        forced[rng.integers(0, m)] = True
    got = cover_then_repair(cover, weight, None, forced)
    assert np.array_equal(got, _old_cover_then_repair(cover, weight, forced))
