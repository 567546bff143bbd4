"""Pieces, merged groups, coverage matrix, overlap and dominance against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from conftest import SAMPLES
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import box

from planner.coverage.grid import build_candidates
from planner.coverage.overlap import dominated_viewers, pairwise_overlap
from planner.coverage.pieces import build_coverage, cover_problem, merge_runs, subtract_intervals
from planner.errors import ParameterError
from planner.network.problem import scanned_columns
from planner.params import PlanParameters
from planner.plan.evaluate import evaluate_standpoints
from planner.site.model import load_site, site_from_metric

PAPER = PlanParameters()


def brute_membership(cov) -> np.ndarray:
    """Dense viewers x raw pieces: does the viewer's interval contain the piece midpoint?"""
    vis = cov.visibility
    mid = 0.5 * (cov.piece_t0 + cov.piece_t1)
    out = np.zeros((vis.n_viewers, len(mid)), bool)
    for k in range(len(vis.wall)):
        on = (cov.piece_wall == vis.wall[k]) & (mid > vis.t0[k]) & (mid < vis.t1[k])
        out[vis.viewer[k], on] = True
    return out


def small_site(seed: int):
    rng = np.random.default_rng(seed)
    polys = []
    for _ in range(3):
        c = rng.uniform(-15, 15, 2)
        w, h = rng.uniform(3, 10, 2)
        polys.append(
            affinity.rotate(box(c[0] - w, c[1] - h, c[0] + w, c[1] + h), rng.uniform(0, 90))
        )
    return site_from_metric(polys, boundary=box(-40, -40, 40, 40))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_groups_equal_brute_force_sets(seed):
    site = small_site(seed)
    params = PAPER.replace(grid_step_m=4.0, max_range_m=35.0)
    cands = build_candidates(site, params)
    cov = build_coverage(site, params, cands)
    brute = brute_membership(cov)
    scan = cov.scan.toarray()
    scanned = cov.piece_count > 0
    # every scanned piece's set is exactly its group's column
    assert np.array_equal(brute[:, scanned], scan[:, cov.piece_group[scanned]])
    assert np.array_equal(brute.sum(axis=0), cov.piece_count)
    assert (cov.piece_group[~scanned] == -1).all()
    # groups are distinct sets (merging is complete) and lengths add up
    assert len({tuple(col) for col in scan.T}) == scan.shape[1]
    lengths = cov.piece_t1 - cov.piece_t0
    assert np.allclose(np.bincount(cov.piece_group[scanned], lengths[scanned]), cov.group_length_m)
    # pieces tile every wall exactly
    for w in range(len(site.walls)):
        on = cov.piece_wall == w
        assert lengths[on].sum() == pytest.approx(site.walls.length[w], abs=1e-5)


@pytest.mark.parametrize("dense_max", [0, 3000])  # the sparse and the dense summation paths
@pytest.mark.parametrize("seed", [0, 3])
def test_overlap_and_dominance_against_dense_reference(seed, dense_max, monkeypatch):
    import planner.coverage.overlap

    monkeypatch.setattr(planner.coverage.overlap, "DENSE_MAX", dense_max)
    site = small_site(seed)
    params = PAPER.replace(grid_step_m=4.0, max_range_m=35.0)
    cands = build_candidates(site, params)
    cov = build_coverage(site, params, cands)
    s = cov.scan.toarray().astype(float)
    dense = s @ np.diag(cov.group_length_m) @ s.T
    ov = pairwise_overlap(cov.visibility).toarray()
    assert np.allclose(ov, dense, atol=1e-5)
    dom = dominated_viewers(cov.visibility, len(site.walls))
    sb = cov.scan.toarray()
    total = sb @ cov.group_length_m
    for u in range(len(sb)):
        if not sb[u].any():
            assert dom[u]
            continue
        supersets = [
            v
            for v in range(len(sb))
            if v != u
            and not (sb[u] & ~sb[v]).any()
            and (total[v] > total[u] + 1e-6 or (abs(total[v] - total[u]) <= 1e-6 and v < u))
        ]
        # the interval test is conservative (an interval covered by two touching intervals of v
        # is not recognised), so dominated => superset exists; and it finds the common case
        if dom[u]:
            assert supersets, f"viewer {u} marked dominated without a superset"
    assert dom.sum() > 0


def test_square_site_totals_and_reduction():
    site = load_site(SAMPLES / "square.geojson")
    cands = build_candidates(site, PAPER)
    cov = build_coverage(site, PAPER, cands)
    assert cov.wall_length_m == pytest.approx(80.0, abs=0.01)
    assert cov.unobservable_length_m == pytest.approx(0.0)
    assert cov.unreachable_length_m == pytest.approx(0.0)
    prob = cover_problem(cov, PAPER, n_walls=len(site.walls))
    # every undominated candidate scans two full walls (40 m): one per corner direction
    assert np.allclose(prob.overlap_m.diagonal(), 40.0, atol=0.01)
    assert prob.n_candidates == 4


def test_block_courtyard_is_unreachable():
    site = load_site(SAMPLES / "block.geojson")
    cands = build_candidates(site, PAPER)
    cov = build_coverage(site, PAPER, cands)
    # the courtyard measures 11 m x 8 m: its 38 m of walls are seen only from the pocket
    assert cov.unreachable_length_m == pytest.approx(38.0, abs=0.05)
    assert (~cands.reachable).sum() > 0
    prob = cover_problem(cov, PAPER, n_walls=len(site.walls))
    assert cands.reachable[prob.candidate].all()


def test_pins_and_forbid():
    site = load_site(SAMPLES / "square.geojson")
    cands = build_candidates(site, PAPER)
    pin = site.walls.start[0] + np.array([10.0, -5.0])  # 5 m in front of a wall, off the grid
    cov = build_coverage(site, PAPER, cands, extra_xy=pin[None])
    assert cov.candidate[-1] == -1 and cov.reachable[-1]
    n = len(cands)
    prob = cover_problem(cov, PAPER, n_walls=len(site.walls), pinned=np.array([n]))
    assert prob.candidate[prob.pinned[0]] == n
    # forbidding everything but a corner region keeps only candidates there
    allowed = shapely.Point(site.walls.start[0]).buffer(40)
    forbid = site.boundary.difference(allowed)
    prob2 = cover_problem(cov, PAPER, n_walls=len(site.walls), forbid=forbid)
    assert shapely.contains_xy(allowed, prob2.xy[:, 0], prob2.xy[:, 1]).all()


def test_interval_set_operations():
    w = np.array([0, 0, 0, 1])
    a = np.array([0.0, 1.0, 5.0, 0.0])
    b = np.array([2.0, 3.0, 6.0, 1.0])
    mw, m0, m1 = merge_runs(w, a, b)
    assert mw.tolist() == [0, 0, 1] and m0.tolist() == [0, 5, 0] and m1.tolist() == [3, 6, 1]
    dw, d0, d1 = subtract_intervals((mw, m0, m1), (np.array([0]), np.array([1.0]), np.array([5.5])))
    assert dw.tolist() == [0, 0, 1]
    assert d0.tolist() == [0.0, 5.5, 0.0] and d1.tolist() == [1.0, 6.0, 1.0]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000))
def test_cover_problem_scan_matches_coverage(seed):
    site = small_site(seed)
    params = PAPER.replace(grid_step_m=5.0, max_range_m=30.0, min_gap_m=0.0)  # every piece
    cands = build_candidates(site, params)
    cov = build_coverage(site, params, cands)
    prob = cover_problem(cov, params, n_walls=len(site.walls))
    assert sp.issparse(prob.scan)
    assert np.array_equal(prob.scan.toarray(), cov.scan[prob.candidate].toarray())
    # reduction is exact for the cover: every target group scanned by a reachable viewer is
    # scanned by a kept one
    reach_groups = np.asarray(cov.scan[cov.reachable].sum(axis=0)).ravel() > 0
    tgt = reach_groups & (cov.group_target_length_m > 0)
    assert set(prob.targets.tolist()) == set(np.flatnonzero(tgt).tolist())


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 30), st.integers(1, 30), st.floats(0.0, 0.6))
def test_scanned_columns_equal_the_summed_rows(seed, n, g, density):
    rng = np.random.default_rng(seed)
    mat = sp.random(n, g, density=density, format="csr", random_state=rng)
    mat.data[rng.random(mat.nnz) < 0.2] = 0.0  # stored zeros count as absent
    rows = rng.random(n) < 0.5
    ref = np.asarray(abs(mat[rows]).sum(axis=0)).ravel() > 0
    assert np.array_equal(scanned_columns(mat, rows), ref)
    assert np.array_equal(scanned_columns(mat), np.asarray(abs(mat).sum(axis=0)).ravel() > 0)
    with pytest.raises(ParameterError, match="shape"):
        scanned_columns(mat, rows[:-1])


def test_coverage_without_matrices_evaluates_alike_and_refuses_a_problem():
    site = load_site(SAMPLES / "square.geojson")
    params = PAPER.replace(connectivity=False)
    cov = build_coverage(site, params, build_candidates(site, params))
    slim = cov.without_matrices()
    assert cov.has_matrices and not slim.has_matrices
    assert slim.scan.nnz == 0 and len(slim.visibility.wall) == 0
    assert slim.observable_length_m == cov.observable_length_m
    xy = cov.xy[cov.reachable][:4]
    a = evaluate_standpoints(site, params, cov, xy)
    b = evaluate_standpoints(site, params, slim, xy)
    assert a.covered_length_m == b.covered_length_m and np.array_equal(a.uncovered, b.uncovered)
    with pytest.raises(ParameterError, match="without its matrices"):
        cover_problem(slim, params, n_walls=len(site.walls))


def _old_symmetric_overlap(vis, keep_from):
    """``A + A^T + diag`` as the transpose-and-merge build before session 6 summed it (same
    additions in the same order), as a dict ``(u, v) -> metres``."""
    from planner.coverage.overlap import _forward_rows, _two_pass

    n = vis.n_viewers
    order = np.lexsort((vis.t0, vis.wall))
    pos = np.empty(len(order), np.int64)
    pos[order] = np.arange(len(order))
    ptr, col, dat = _two_pass(
        _forward_rows, n, vis.ptr, pos, vis.wall[order], vis.t0[order], vis.t1[order],
        vis.viewer[order],
    )  # fmt: skip
    a = {(u, int(col[k])): dat[k] for u in range(n) for k in range(ptr[u], ptr[u + 1])}
    out = {}
    diag = vis.scanned_length()
    for u, v in set(a) | {(v, u) for u, v in a}:
        val = 0.0
        if (u, v) in a:
            val += a[u, v]
        if (v, u) in a:
            val += a[v, u]
        if val >= keep_from:
            out[u, v] = val
    for u in range(n):
        out[u, u] = 0.0 + diag[u]
    return out


@pytest.mark.parametrize("keep_from", [0.0, 2.0])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_sparse_overlap_is_bit_identical_to_the_transpose_build(seed, keep_from):
    from planner.coverage.overlap import _sparse_overlap

    site = small_site(seed)
    params = PAPER.replace(grid_step_m=4.0, max_range_m=35.0)
    cov = build_coverage(site, params, build_candidates(site, params))
    got = _sparse_overlap(cov.visibility, keep_from)
    assert got.has_sorted_indices
    coo = got.tocoo()
    mine = {(int(u), int(v)): x for u, v, x in zip(coo.row, coo.col, coo.data, strict=True)}
    ref = _old_symmetric_overlap(cov.visibility, keep_from)
    assert len(ref) > cov.visibility.n_viewers  # some pairs overlap
    assert mine.keys() == ref.keys()
    assert all(mine[k] == ref[k] for k in ref)  # exact, not approximate


def test_cover_problem_without_pairs_keeps_the_diagonal_and_everything_else():
    site = load_site(SAMPLES / "square.geojson")
    params = PAPER.replace(connectivity=False)
    cov = build_coverage(site, params, build_candidates(site, params))
    full = cover_problem(cov, params, n_walls=len(site.walls))
    lean = cover_problem(cov, params, n_walls=len(site.walls), overlap=False)
    assert full.overlap_m.nnz > full.n_candidates  # the full one has pairs
    assert np.array_equal(lean.overlap_m.toarray(), np.diag(full.overlap_m.diagonal()))
    assert np.array_equal(lean.scan.toarray(), full.scan.toarray())
    for name in ("xy", "candidate", "targets", "piece_length_m", "pinned"):
        assert np.array_equal(getattr(lean, name), getattr(full, name))
