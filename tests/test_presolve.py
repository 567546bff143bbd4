"""Tests of planner.network.presolve: every reduction keeps the optimum (checked by enumeration)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from test_network import exhaustive_optimum, random_problem

import planner.network.presolve as presolve_module
from planner.errors import ParameterError
from planner.network.presolve import Presolved, containment_pairs, minimal_pieces, presolve
from planner.network.problem import problem_from_matrix


def reduced_optimum(pre: Presolved, *, connectivity: bool) -> int | None:
    """Enumerate the reduced problem: subsets of kept rows with all forced rows."""
    cover = pre.cover.tocsr()
    forced = np.flatnonzero(pre.forced)
    free = np.flatnonzero(~pre.forced)
    q = cover.shape[1]
    for k in range(len(free) + 1):
        for extra in itertools.combinations(free.tolist(), k):
            rows = np.concatenate([forced, np.array(extra, np.int64)]).astype(np.int64)
            hit = np.zeros(q, bool)
            if len(rows):
                hit[cover[rows].indices] = True
            if not hit.all():
                continue
            if connectivity and len(rows) > 1:
                sub = pre.adjacency[rows][:, rows]
                if connected_components(sub, directed=False)[0] != 1:
                    continue
            return len(rows)
    return None


@pytest.mark.parametrize("seed", range(25))
@pytest.mark.parametrize("connectivity", [False, True])
def test_presolve_keeps_the_optimum(seed: int, connectivity: bool) -> None:
    overlap = float(seed % 3) if connectivity else 0.0
    for attempt in range(20):  # the first feasible instance from this seed
        problem = random_problem(
            seed + 1000 * attempt, n_cand=12, min_overlap_m=overlap, pinned=seed % 5 == 0
        )
        expected = exhaustive_optimum(problem, connectivity=connectivity)
        if expected is not None:
            break
    assert expected is not None
    allowed = None
    if connectivity:
        from planner.network.connectivity import analyse_connectivity

        rep = analyse_connectivity(problem)
        allowed = np.isin(rep.component, rep.feasible_components)
    pre = presolve(problem, connectivity=connectivity, allowed=allowed)
    assert reduced_optimum(pre, connectivity=connectivity) == expected
    # Kept rows, targets and the forced flags are consistent with the original problem.
    assert np.all(np.diff(pre.rows) > 0)
    assert set(problem.pinned.tolist()) <= set(pre.rows[pre.forced].tolist())
    assert np.isin(pre.targets, problem.targets).all()
    sub = sp.csr_matrix(problem.scan[pre.rows][:, pre.targets])
    assert (sub != pre.cover).nnz == 0


def test_disabled_presolve_is_the_identity() -> None:
    problem = random_problem(3)
    pre = presolve(problem, connectivity=True, enabled=False)
    assert np.array_equal(pre.rows, np.arange(problem.n_candidates))
    assert np.array_equal(pre.targets, problem.targets)
    assert pre.stats["candidates_after"] == pre.stats["candidates_before"]
    assert pre.stats["edges_after"] == len(problem.edges())


def test_sole_scanner_is_forced_and_its_pieces_dropped() -> None:
    # Piece 0 is scanned only by candidate 2; candidate 2 also scans piece 1.
    scan = np.array([[0, 1, 1], [0, 0, 1], [1, 1, 0]], bool)
    problem = problem_from_matrix(scan, np.ones(3))
    pre = presolve(problem, connectivity=False)
    forced_rows = pre.rows[pre.forced]
    assert 2 in forced_rows
    assert 0 not in pre.targets and 1 not in pre.targets


def test_identical_and_dominated_pieces() -> None:
    # Piece 1 has the same scanners as piece 0 and piece 2 a superset of them: both are implied
    # by piece 0. Piece 3 is scanned by candidate 2 only and stays.
    scan = np.array([[1, 1, 1, 0], [1, 1, 1, 0], [0, 0, 1, 1]], bool)
    keep = minimal_pieces(sp.csr_matrix(scan))
    assert keep.tolist() == [True, False, False, True]


def test_dominated_candidate_dropped_without_connectivity_only_if_no_connector() -> None:
    # Candidate 1 scans nothing but links 0 and 2 (overlap via a non-target piece 3).
    scan = np.array([[1, 0, 0, 1, 0], [0, 0, 0, 1, 1], [0, 1, 0, 0, 1], [1, 1, 1, 0, 0]], bool)
    target = np.array([True, True, False, False, False])
    problem = problem_from_matrix(scan, np.full(5, 4.0), target=target, min_overlap_m=3.0)
    plain = presolve(problem, connectivity=False)
    assert 1 not in plain.rows  # scans no target
    conn = presolve(problem, connectivity=True)
    assert exhaustive_optimum(problem, connectivity=True) == reduced_optimum(
        conn, connectivity=True
    )


def test_neighbourhood_dominance_keeps_the_witness() -> None:
    # A path 0 - 1 - 2 - 3 where 1 and 2 have the same targets; a non-transitive chain must
    # not drop a node together with its only witness.
    scan = np.array(
        [
            [1, 0, 0, 1, 0, 0],
            [0, 1, 0, 1, 1, 0],
            [0, 1, 0, 0, 1, 1],
            [0, 0, 1, 0, 0, 1],
        ],
        bool,
    )
    target = np.array([True, True, True, False, False, False])
    problem = problem_from_matrix(scan, np.full(6, 3.0), target=target, min_overlap_m=3.0)
    pre = presolve(problem, connectivity=True)
    assert reduced_optimum(pre, connectivity=True) == exhaustive_optimum(problem, connectivity=True)


@pytest.mark.parametrize("seed", range(5))
def test_minimal_pieces_matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    dense = rng.random((9, 40)) < 0.35
    dense[rng.integers(0, 9, 40), np.arange(40)] = True  # every piece has a scanner
    keep = minimal_pieces(sp.csr_matrix(dense))
    sets = [frozenset(np.flatnonzero(dense[:, j])) for j in range(40)]
    for j in range(40):
        implied = any(
            (sets[i] < sets[j]) or (sets[i] == sets[j] and i < j) for i in range(40) if i != j
        )
        assert keep[j] == (not implied), j


@settings(max_examples=80, deadline=None)
@given(
    st.integers(0, 10_000), st.integers(1, 40), st.integers(1, 40), st.integers(1, 30),
    st.floats(0.02, 0.8), st.booleans(),
)  # fmt: skip
def test_containment_pairs_dense_and_sparse_equal_brute_force(seed, m, p, k, density, same):
    rng = np.random.default_rng(seed)
    a = presolve_module._bool_csr(sp.csr_matrix(rng.random((m, k)) < density))
    if same:
        b = a
    else:  # some rows of b are supersets of rows of a, so that pairs exist
        dense_b = rng.random((p, k)) < density
        dense_b[: min(m, p)] |= a.toarray()[: min(m, p)]
        b = presolve_module._bool_csr(sp.csr_matrix(dense_b))
    rows_a = [set(np.flatnonzero(a[i].toarray())) for i in range(a.shape[0])]
    rows_b = [set(np.flatnonzero(b[j].toarray())) for j in range(b.shape[0])]
    brute = sorted(
        (i, j)
        for i in range(a.shape[0])
        for j in range(b.shape[0])
        if not (same and i == j) and rows_a[i] and rows_a[i] <= rows_b[j]
    )
    key = lambda pr: sorted(zip(pr[0].tolist(), pr[1].tolist()))  # noqa: E731
    for dense in (True, False):
        got = containment_pairs(a, b, same=same, dense=dense)
        assert got is not None and key(got) == brute


def test_containment_search_over_its_budget_returns_none(monkeypatch: pytest.MonkeyPatch) -> None:
    a = presolve_module._bool_csr(sp.csr_matrix(np.ones((5, 3), bool)))
    assert containment_pairs(a, a, same=True, dense=False) is not None
    monkeypatch.setattr(presolve_module, "SPARSE_WORK", 24)  # 5 rows x 5 tested, 25 > 24
    assert containment_pairs(a, a, same=True, dense=False) is None


def test_stats_report_sizes_before_and_after() -> None:
    problem = random_problem(4, n_cand=12, min_overlap_m=0.0)
    pre = presolve(problem, connectivity=False)
    for key in ("candidates", "pieces", "edges"):
        assert pre.stats[f"{key}_before"] >= pre.stats[f"{key}_after"]
    assert pre.stats["candidates_after"] == pre.n_candidates
    assert pre.stats["pieces_after"] == len(pre.targets)
    assert pre.stats["fixed"] == int(pre.forced.sum())


def test_bad_allowed_mask_is_rejected() -> None:
    problem = random_problem(4)
    with pytest.raises(ParameterError):
        presolve(problem, connectivity=False, allowed=np.ones(3, bool))


# --------------------------------------------------------------------------------------------
# Copy-free helpers of the rounds (session 6): identical to the CSC forms they replace
# --------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 30), st.integers(1, 30), st.floats(0.0, 0.7))
def test_column_counts_and_sole_rows_equal_the_csc_forms(seed, m, q, density):
    rng = np.random.default_rng(seed)
    mat = presolve_module._bool_csr(sp.csr_matrix(rng.random((m, q)) < density))
    csc = mat.tocsc()
    counts = presolve_module._column_counts(mat)
    assert counts.dtype == np.int64 and np.array_equal(counts, np.diff(csc.indptr))
    sole = np.flatnonzero(counts == 1)
    assert np.array_equal(presolve_module._sole_rows(mat, sole), csc[:, sole].indices)


def test_restrict_shares_the_whole_matrix_and_copies_a_part():
    mat = presolve_module._bool_csr(sp.csr_matrix(np.eye(4, 5, dtype=bool)))
    every_row, every_col = np.arange(4), np.arange(5)
    assert presolve_module._restrict(mat, every_row, every_col) is mat
    part = presolve_module._restrict(mat, np.array([1, 3]), np.array([0, 1, 3]))
    assert np.array_equal(part.toarray(), mat.toarray()[[1, 3]][:, [0, 1, 3]])
