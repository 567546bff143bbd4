"""The lean (numba, no-scratch) kernels of the connected stages agree exactly with the scipy
computations they replaced (issue 10: Helsinki 300 m connected peak RSS).

Each reference below is the replaced code, kept here verbatim in spirit: the kernels must
return the same arrays (same order, same labels, same paths), not merely equivalent ones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from test_network import random_problem

from planner.network import presolve as presolve_module
from planner.network.check import check_solution
from planner.network.connectivity import (
    EDGE_TOLERANCE_M,
    component_cover,
    component_labels,
    maximum_spanning_forest,
    overlap_adjacency,
)
from planner.network.greedy import shortest_link
from planner.network.problem import CoverProblem


def _random_overlap(seed: int, n: int, density: float) -> sp.csr_matrix:
    """A symmetric overlap-like matrix with a few ties (values on a 0.5 m grid)."""
    rng = np.random.default_rng(seed)
    dense = np.round(rng.uniform(0, 20, (n, n)) * 2) / 2
    dense *= rng.random((n, n)) < density
    dense = np.triu(dense, 1)
    dense = dense + dense.T + np.diag(rng.uniform(20, 40, n))
    return sp.csr_matrix(dense)


def _with_overlap(problem: CoverProblem, overlap: sp.csr_matrix, lmin: float) -> CoverProblem:
    return dataclasses.replace(problem, overlap_m=overlap, min_overlap_m=lmin)


def _old_adjacency(ov: sp.csr_matrix, threshold: float) -> sp.csr_matrix:
    m = ov.shape[0]
    row = np.repeat(np.arange(m), np.diff(ov.indptr))
    keep = (ov.indices > row) & (ov.data >= threshold - EDGE_TOLERANCE_M)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(row[keep], minlength=m))])
    upper = sp.csr_matrix(
        (np.ones(int(keep.sum()), dtype=bool), ov.indices[keep], indptr), shape=(m, m)
    )
    adj = sp.csr_matrix(upper + upper.T)
    adj.sort_indices()
    return adj


@pytest.mark.parametrize("seed", range(6))
def test_overlap_adjacency_is_the_mirrored_upper_triangle(seed: int) -> None:
    problem = random_problem(seed, n_cand=30, n_pieces=40)
    ov = _random_overlap(seed, 30, 0.3)
    for lmin in (0.0, 5.0, 10.5, 30.0):
        got = overlap_adjacency(_with_overlap(problem, ov, lmin))
        ref = _old_adjacency(ov, lmin)
        assert np.array_equal(got.indptr, ref.indptr)
        assert np.array_equal(got.indices, ref.indices)
        assert got.data.dtype == np.bool_ and got.data.all() and got.nnz == ref.nnz
    # An asymmetric matrix: only the upper triangle decides, as before.
    asym = sp.csr_matrix(np.triu(ov.toarray()) + np.tril(ov.toarray(), -1) * 0.1)
    got = overlap_adjacency(_with_overlap(problem, asym, 5.0))
    ref = _old_adjacency(asym, 5.0)
    assert np.array_equal(got.toarray(), ref.toarray())


@pytest.mark.parametrize("seed", range(6))
def test_component_labels_equal_scipy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 60
    dense = (rng.random((n, n)) < 0.03).astype(float)  # asymmetric: undirected components
    dense[rng.integers(n), rng.integers(n)] = 0.0
    g = sp.csr_matrix(dense)
    g.data[: min(3, g.nnz)] = 0.0  # explicit zeros are edges for scipy's csgraph too
    n_ref, ref = connected_components(g, directed=False)
    n_got, got = component_labels(g)
    assert n_got == n_ref and got.dtype == np.int64 and np.array_equal(got, ref)


@pytest.mark.parametrize("seed", range(6))
def test_component_cover_equals_the_boolean_product(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, r = 50, 40
    cover = sp.csr_matrix(rng.random((n, r)) < 0.1)
    labels = rng.integers(0, 7, n).astype(np.int64)
    member = sp.csr_matrix((np.ones(n, bool), (labels, np.arange(n))), shape=(7, n))
    ref = sp.csr_matrix(member @ cover)
    ref.eliminate_zeros()
    got = component_cover(labels, 7, cover)
    assert got.has_sorted_indices and np.array_equal(got.toarray(), ref.toarray())
    assert np.array_equal(np.diff(got.indptr), np.diff(ref.indptr))


def _old_forest(problem: CoverProblem) -> tuple[np.ndarray, np.ndarray]:
    n = problem.n_candidates
    upper = sp.triu(problem.overlap_m, k=1).tocoo()
    pos = upper.data > 0
    r, c, w = upper.row[pos].astype(np.int64), upper.col[pos].astype(np.int64), upper.data[pos]
    flipped = sp.csr_matrix(((w.max() + 1.0) - w, (r, c)), shape=(n, n))
    tree = minimum_spanning_tree(flipped).tocoo()
    a = np.minimum(tree.row, tree.col).astype(np.int64)
    b = np.maximum(tree.row, tree.col).astype(np.int64)
    keys = r * n + c
    order = np.argsort(keys)
    at = order[np.searchsorted(keys[order], a * n + b)]
    return np.stack([a, b], axis=1), w[at]


@pytest.mark.parametrize("seed", range(8))
def test_maximum_spanning_forest_is_unchanged(seed: int) -> None:
    problem = random_problem(seed, n_cand=40, n_pieces=30)
    ov = _random_overlap(seed, 40, 0.15)  # ties: the same forest must come out
    for p in (problem, _with_overlap(problem, ov, 5.0)):
        edges, weight = maximum_spanning_forest(p)
        ref_edges, ref_weight = _old_forest(p)
        assert np.array_equal(edges, ref_edges) and np.array_equal(weight, ref_weight)


def _old_shortest_link(
    adjacency: sp.csr_matrix, source: np.ndarray, goal: np.ndarray
) -> np.ndarray | None:
    m = adjacency.shape[0]
    pred = np.full(m, -1, np.int64)
    visited = source.copy()
    frontier = np.flatnonzero(source).astype(np.int64)
    while len(frontier):
        rows = adjacency[frontier]
        nbr = rows.indices
        par = np.repeat(frontier, np.diff(rows.indptr))
        fresh = ~visited[nbr]
        nbr, par = nbr[fresh], par[fresh]
        nbr, first = np.unique(nbr, return_index=True)
        par = par[first]
        visited[nbr] = True
        pred[nbr] = par
        hit = nbr[goal[nbr]]
        if len(hit):
            path = [int(hit[0])]
            while not source[path[-1]]:
                path.append(int(pred[path[-1]]))
            return np.array(path[-2::-1], dtype=np.int64)
        frontier = nbr.astype(np.int64)
    return None


@pytest.mark.parametrize("seed", range(6))
def test_shortest_link_takes_the_same_path(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 80
    dense = rng.random((n, n)) < 0.04
    adj = sp.csr_matrix(dense | dense.T)
    adj.setdiag(False)
    adj.eliminate_zeros()
    for _ in range(20):
        source = np.zeros(n, bool)
        source[rng.choice(n, 2, replace=False)] = True
        goal = np.zeros(n, bool)
        goal[rng.choice(n, 4, replace=False)] = True
        goal &= ~source
        got, ref = shortest_link(adj, source, goal), _old_shortest_link(adj, source, goal)
        assert (got is None) == (ref is None)
        if ref is not None:
            assert got is not None and np.array_equal(got, ref)


@pytest.mark.parametrize("seed", range(4))
def test_restrict_and_the_shrinking_targets_equal_fancy_indexing(seed: int) -> None:
    rng = np.random.default_rng(seed)
    full = presolve_module._bool_csr(sp.csr_matrix(rng.random((40, 30)) < 0.2))
    held = presolve_module._Targets(full)
    rows, cols = np.arange(40), np.arange(30)
    for _ in range(4):
        rows = np.sort(rng.choice(rows, int(len(rows) * 0.8), replace=False))
        cols = np.sort(rng.choice(cols, int(len(cols) * 0.8), replace=False))
        ref = full[rows][:, cols]
        one = presolve_module._restrict(full, rows, cols)
        got = held.restrict(rows, cols)
        for m in (one, got):
            assert m.dtype == np.bool_ and m.has_sorted_indices
            assert np.array_equal(m.toarray(), ref.toarray())
        some = rows[::3]
        assert np.array_equal(np.sort(held.scanned(some)), np.sort(cols[ref[::3].indices]))
    with pytest.raises(ValueError, match="dropped"):
        held.restrict(np.arange(40), cols)


@pytest.mark.parametrize("seed", range(4))
def test_neighbourhoods_within_equal_the_row_products(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = 50
    dense = np.triu(rng.random((m, m)) < 0.15, 1)
    dense[:10] = False  # leaves 0..9 hang off 10..19 (then N(u) ⊆ N[v] for v = 10 + u)
    dense[np.arange(10), np.arange(10, 20)] = True
    adj = presolve_module._bool_csr(sp.csr_matrix(dense | dense.T))
    closed = presolve_module._bool_csr(adj + sp.identity(m, dtype=bool, format="csr"))
    u = np.concatenate([rng.integers(0, m, 300), np.arange(10)]).astype(np.int64)
    v = np.concatenate([rng.integers(0, m, 300), np.arange(10, 20)]).astype(np.int64)
    keep = u != v
    u, v = u[keep], v[keep]
    inter = np.asarray(adj[u].multiply(closed[v]).sum(axis=1)).ravel()
    ref = inter == np.diff(adj.indptr)[u]
    got = presolve_module._neighbourhoods_within(adj.indptr, adj.indices, u, v)
    assert np.array_equal(got, ref) and ref.any() and not ref.all()


def _old_groups(problem: CoverProblem, c: np.ndarray) -> int:
    n = problem.n_candidates
    edges = problem.edges()
    inside = np.zeros(n, bool)
    inside[c] = True
    e = edges[inside[edges[:, 0]] & inside[edges[:, 1]]]
    pos = np.full(n, -1, np.int64)
    pos[c] = np.arange(len(c))
    g = sp.coo_matrix((np.ones(len(e)), (pos[e[:, 0]], pos[e[:, 1]])), shape=(len(c),) * 2)
    return int(connected_components(g, directed=False)[0])


@pytest.mark.parametrize("seed", range(6))
def test_check_counts_the_same_groups(seed: int) -> None:
    rng = np.random.default_rng(seed)
    problem = _with_overlap(random_problem(seed, n_cand=40), _random_overlap(seed, 40, 0.1), 8.0)
    split = 0
    for _ in range(30):
        c = np.sort(rng.choice(40, int(rng.integers(2, 12)), replace=False))
        errs = check_solution(problem, c, connectivity=True)
        n_ref = _old_groups(problem, c)
        split += n_ref > 1
        assert any("separate groups" in e for e in errs) == (n_ref > 1)
        if n_ref > 1:
            assert any(f"{n_ref} separate groups" in e for e in errs)
    assert split  # the sample holds disconnected sets
