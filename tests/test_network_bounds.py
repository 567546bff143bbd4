"""Tests of the excess-length inequality (12) (planner.network.bounds.excess_row/excess_bound).

Known answers: the cycle of ``n`` candidates (hand-worked LP values below). Validity: the row
holds for every connected cover of small random instances, enumerated (also on the reduced
problem); the optimum and every reported bound agree with exhaustive search with (12) on,
including instances whose connected optimum is well above the plain one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from test_network import bitmasks, exhaustive_optimum, random_problem
from test_network_scale import FAR_SEEDS, _far_above, _presolved, strip_problem

import planner.network.milp as milp
from planner.network.bounds import (
    cover_bound,
    cover_lp_dual,
    cover_upper,
    excess_bound,
    excess_row,
    presolved_cover_dual,
)
from planner.network.milp import NetworkOptions, solve_network
from planner.network.presolve import ExcessRow, Presolved, presolve
from planner.network.problem import CoverProblem, problem_from_matrix


def cycle(n: int, piece_m: float = 4.0) -> CoverProblem:
    """``n`` candidates on a cycle; candidate ``i`` scans target pieces ``i`` and ``i + 1 mod n``.

    Every piece is ``piece_m`` long and ``min_overlap_m = piece_m``, so the overlap graph is the
    cycle itself (neighbours share exactly one piece, ``L``).
    """
    scan = np.zeros((n, n), bool)
    for i in range(n):
        scan[i, i] = scan[i, (i + 1) % n] = True
    return problem_from_matrix(scan, np.full(n, piece_m), min_overlap_m=piece_m)


def root_lp(pre: Presolved, row: ExcessRow | None) -> float:
    """LP of every cover row (2) with the forced bounds (3), and (12) when ``row`` is given."""
    m, q = pre.cover.shape
    a = -sp.csr_matrix(pre.cover.T, dtype=float)
    b = -np.ones(q)
    if row is not None:
        a = sp.vstack([a, sp.csr_matrix(-row.coef_m[None])]).tocsr()
        b = np.r_[b, -row.rhs_m]
    bounds = np.stack([pre.forced.astype(float), np.ones(m)], 1)
    res = linprog(np.ones(m), A_ub=a, b_ub=b, bounds=bounds, method="highs")
    assert res.status == 0
    return float(res.fun)


def connected_cover_masks(problem: CoverProblem) -> list[np.ndarray]:
    """Every connected cover (pins included) as a sorted row array, by enumeration (n <= 12).

    Bit masks over the candidates: targets scanned, overlap-graph neighbours, and a flood fill
    for connectivity (written here, independent of the planner's checks).
    """
    n = problem.n_candidates
    cover, full, nb, pins = bitmasks(problem)
    out = []
    for mask in range(1, 1 << n):
        if mask & pins != pins:
            continue
        members = [i for i in range(n) if mask >> i & 1]
        got = 0
        for i in members:
            got |= cover[i]
        if got != full:
            continue
        seen = frontier = mask & -mask
        while frontier:
            new = 0
            for i in range(n):
                if frontier >> i & 1:
                    new |= nb[i]
            frontier = new & mask & ~seen
            seen |= frontier
        if seen == mask:
            out.append(np.array(members, np.int64))
    return out


# ---------------------------------------------------------------------------------------------
# Known answers
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 7, 8])
def test_cycle_lp_bound_rises_to_the_connected_optimum(n: int) -> None:
    """The cycle of ``n`` candidates, pieces of length ``ℓ = L``.

    Plain cover: each piece is scanned by two candidates, so ``x_i = 1/2`` satisfies every
    cover row (2) and the LP optimum is ``n / 2`` (summing the ``n`` rows gives
    ``2 Σ x >= n``). Connected covers are paths of the cycle; a path of ``k`` nodes scans
    ``k + 1`` pieces, so the connected optimum is ``n − 1``. (12): ``s_i = 2ℓ``, ``L' = ℓ``,
    ``W = nℓ``, so ``Σ (2ℓ − ℓ) x_i >= nℓ − ℓ``, i.e. ``Σ x >= n − 1``; ``x_i = (n − 1)/n``
    satisfies the cover rows (``2(n − 1)/n >= 1``), so the LP with (12) is exactly ``n − 1``,
    the connected optimum, and (12) alone already gives the bound ``n − 1``.
    """
    problem = cycle(n)
    pre = _presolved(problem)
    assert pre.n_candidates == n and not pre.forced.any()
    row = excess_row(problem, pre)
    np.testing.assert_allclose(row.coef_m, 4.0)
    assert row.overlap_m == 4.0
    assert row.rhs_m == pytest.approx(4.0 * (n - 1))
    assert root_lp(pre, None) == pytest.approx(n / 2)
    assert root_lp(pre, row) == pytest.approx(n - 1, abs=1e-5)
    assert excess_bound(row, pre.forced) == n - 1
    assert exhaustive_optimum(problem, connectivity=True) == n - 1
    res = solve_network(problem, NetworkOptions(time_limit_s=20, exact_search=False))
    assert res.status == "optimal" and res.objective == n - 1 == res.bound
    assert res.model_size["excess_bound"] == n - 1
    off = solve_network(problem, NetworkOptions(time_limit_s=20, excess_cut="none"))
    assert off.objective == n - 1 and "excess_bound" not in off.model_size


def test_inflated_overlap_does_not_inflate_the_row() -> None:
    # overlap_m written by hand twice the shared piece length: the edges pass min_overlap_m = 8,
    # but a tree edge is only guaranteed the 4 m the pieces share, so L' = 4.
    base = cycle(6)
    problem = dataclasses.replace(base, overlap_m=(2.0 * base.overlap_m).tocsr(), min_overlap_m=8.0)
    pre = _presolved(problem)
    row = excess_row(problem, pre)
    assert row.overlap_m == 4.0
    assert excess_bound(row, pre.forced) == 5 == exhaustive_optimum(problem, connectivity=True)


def test_wall_every_solution_scans_counts_in_w(monkeypatch: pytest.MonkeyPatch) -> None:
    # The cycle of 6 (4 m pieces) plus two non-target pieces: P (2 m) scanned by 0 and 1, the
    # only scanners of target piece 1, so every solution scans P; Q (3 m) scanned by 0 and 2,
    # which no target's scanners all see. W = 6 * 4 + 2 = 26, L' = 4.
    n = 6
    scan = np.zeros((n, n + 2), bool)
    for i in range(n):
        scan[i, i] = scan[i, (i + 1) % n] = True
    scan[[0, 1], n] = True
    scan[[0, 2], n + 1] = True
    target = np.r_[np.ones(n, bool), False, False]
    lengths = np.r_[np.full(n, 4.0), 2.0, 3.0]
    problem = problem_from_matrix(scan, lengths, target=target, min_overlap_m=4.0)
    pre = _presolved(problem)
    assert pre.n_candidates == n
    row = excess_row(problem, pre)
    assert row.rhs_m == pytest.approx(26.0 - 4.0)
    np.testing.assert_allclose(row.coef_m, [4.0 + 2 + 3, 4.0 + 2, 4.0 + 3, 4.0, 4.0, 4.0])
    assert _row_holds(problem, pre, row) > 0
    monkeypatch.setattr("planner.network.bounds.EXCESS_MUST_WORK", -1.0)  # no budget: W only
    assert excess_row(problem, pre).rhs_m == pytest.approx(24.0 - 4.0)


def test_excess_bound_by_hand() -> None:
    row = ExcessRow(coef_m=np.array([5.0, 1.0, 3.0, -2.0, 2.0]), rhs_m=9.0, overlap_m=1.0)
    none = np.zeros(5, bool)
    assert excess_bound(row, none) == 3  # 5 + 3 = 8 < 9, + 2 = 10
    forced = none.copy()
    forced[3] = True  # forced with a negative coefficient: need 11 from the others
    assert excess_bound(row, forced) == 1 + 4  # 5 + 3 + 2 + 1 = 11
    forced[:] = False
    forced[[0, 2]] = True
    assert excess_bound(row, forced) == 3  # 8 forced, + 2
    assert excess_bound(ExcessRow(np.array([1.0]), 5.0, 1.0), np.zeros(1, bool)) == 1


# ---------------------------------------------------------------------------------------------
# Validity against enumeration and exhaustive search
# ---------------------------------------------------------------------------------------------


def _row_holds(problem: CoverProblem, pre: Presolved, row: ExcessRow) -> int:
    """Check (12) on every connected cover that is a solution of ``pre``; returns how many."""
    pos = np.full(problem.n_candidates, -1, np.int64)
    pos[pre.rows] = np.arange(pre.n_candidates)
    checked = 0
    for rows in connected_cover_masks(problem):
        local = pos[rows]
        if np.any(local < 0) or not np.all(np.isin(np.flatnonzero(pre.forced), local)):
            continue  # not a solution of the reduced problem
        assert row.coef_m[local].sum() >= row.rhs_m - 1e-9, rows
        checked += 1
    return checked


def _feasible(problem: CoverProblem) -> bool:
    return exhaustive_optimum(problem, connectivity=True) is not None


#: Random geometric instances (``random_problem``, min overlap 2 m) with a connected cover.
RANDOM_SEEDS = [s for s in range(40) if _feasible(random_problem(s, min_overlap_m=2.0))][:4]
#: Strip instances (relays needed) with a connected cover.
STRIP_SEEDS = [s for s in range(30) if _feasible(strip_problem(s))][:6]


def _validity_instances() -> list[CoverProblem]:
    out = [random_problem(s, min_overlap_m=2.0, pinned=s % 2 == 0) for s in RANDOM_SEEDS]
    return out + [strip_problem(s) for s in STRIP_SEEDS]


def test_there_are_enough_validity_instances() -> None:
    assert len(RANDOM_SEEDS) >= 3 and len(STRIP_SEEDS) >= 5


@pytest.mark.parametrize("k", range(10))
def test_row_holds_for_every_connected_cover(k: int) -> None:
    instances = _validity_instances()
    if k >= len(instances):
        pytest.skip("fewer instances")
    problem = instances[k]
    if not _feasible(problem):
        pytest.skip("the pin makes it infeasible")
    full = presolve(problem, connectivity=True, enabled=False)
    assert _row_holds(problem, full, excess_row(problem, full)) > 0
    pre = _presolved(problem)  # reduced: forced rows, dropped pieces and candidates
    assert _row_holds(problem, pre, excess_row(problem, pre)) > 0


@pytest.mark.parametrize("seed", FAR_SEEDS[:4])
def test_row_holds_far_above_the_plain_optimum(seed: int) -> None:
    problem = _far_above(seed)
    assert problem is not None
    pre = _presolved(problem)
    assert _row_holds(problem, pre, excess_row(problem, pre)) > 0


def _instances() -> list[CoverProblem]:
    return _validity_instances() + [strip_problem(s) for s in FAR_SEEDS[:4]]


def _instance(k: int) -> tuple[CoverProblem, int]:
    """Instance ``k`` of :func:`_instances` and its connected optimum (skips when absent)."""
    instances = _instances()
    if k >= len(instances):
        pytest.skip("fewer instances")
    problem = instances[k]
    expected = exhaustive_optimum(problem, connectivity=True)
    if expected is None:
        pytest.skip("the pin makes it infeasible")
    return problem, expected


@pytest.mark.parametrize("mode", ["bound", "model", "auto"])
@pytest.mark.parametrize("k", range(14))
def test_optimum_and_bounds_match_exhaustive_search_with_the_row(k: int, mode: str) -> None:
    problem, expected = _instance(k)
    opts = NetworkOptions(time_limit_s=30, excess_cut=mode, exact_search=False)
    res = solve_network(problem, opts)  # the MILP with the row proves it, not stage 3a
    assert res.status == "optimal" and res.objective == expected == res.bound
    size = res.model_size
    assert size.get("excess_bound", 0) <= expected  # absent when the greedy was proven at once
    assert size.get("cover_bound") is None or size["cover_bound"] <= expected
    quick = solve_network(problem, NetworkOptions(time_limit_s=0.05, excess_cut=mode))  # what ran
    assert quick.bound <= expected <= quick.objective


@pytest.mark.parametrize("k", range(14))
def test_cover_upper_and_a_stalled_cover_bound_bracket_the_relaxation(k: int) -> None:
    """``cover_upper`` >= the relaxation's optimum >= the bound of a solve stopped at once."""
    problem, expected = _instance(k)
    pre = _presolved(problem)
    pre = dataclasses.replace(pre, excess=excess_row(problem, pre))
    hint = np.zeros(0, np.int64)
    exact, chosen = cover_bound(pre, pre.n_candidates, hint, time_limit_s=30, seed=0)
    assert chosen is not None  # proven: the relaxation's optimum
    assert exact <= expected  # a relaxation of the connected problem
    assert cover_upper(pre) >= exact
    quick, _ = cover_bound(pre, pre.n_candidates, hint, time_limit_s=30, seed=0, stall_s=0.0)
    assert quick <= exact


def test_cover_bound_stage_is_skipped_when_a_plain_cover_meets_the_bound(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Strip 2: packing bound 2 = a plain cover of 2, so SCIP's plain cover is never run."""
    problem = strip_problem(2)

    def never(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("cover_bound ran although it could not raise the bound")

    monkeypatch.setattr(milp, "cover_bound", never)
    res = solve_network(problem, NetworkOptions(time_limit_s=30, exact_search=False))
    size = res.model_size
    assert size["cover_upper"] == 2 <= size["packing_bound"]
    assert "cover_bound" not in size
    assert res.status == "optimal"
    assert res.objective == exhaustive_optimum(problem, connectivity=True) == 3


@pytest.mark.parametrize("seed", FAR_SEEDS[:3])
def test_flow_model_with_the_row_matches_exhaustive_search(seed: int) -> None:
    problem = _far_above(seed)
    assert problem is not None
    expected = exhaustive_optimum(problem, connectivity=True)
    opts = NetworkOptions(
        time_limit_s=30, connectivity_model="flow", excess_cut="model", exact_search=False
    )
    res = solve_network(problem, opts)
    assert res.status == "optimal" and res.objective == expected == res.bound


# --- LP duals of the plain cover (cover_lp_dual, presolved_cover_dual) ----------------------


def _full_lp(cover: sp.csr_matrix) -> float:
    res = linprog(np.ones(cover.shape[0]), A_ub=-sp.csr_matrix(cover.T, dtype=float),
                  b_ub=-np.ones(cover.shape[1]), bounds=(0, None), method="highs")  # fmt: skip
    assert res.status == 0
    return float(res.fun)


def test_presolved_dual_on_the_cycle_by_hand() -> None:
    """Odd cycle of 5: LP optimum 5/2 (every x = 1/2; dual y = 1/2 on every piece). Sole
    scanners: a sixth candidate that alone scans a sixth piece is forced, adding 1."""
    scan = np.zeros((6, 6), bool)
    for i in range(5):
        scan[i, i] = scan[i, (i + 1) % 5] = True
    scan[5, 5] = True
    problem = problem_from_matrix(scan, np.ones(6))
    cover = problem.scan[:, problem.targets].tocsr()
    pre = presolve(problem, connectivity=False)
    y = presolved_cover_dual(cover, problem.targets, pre, time_limit_s=10)
    assert y.sum() == pytest.approx(3.5) and y[5] == pytest.approx(1.0)
    assert (cover.astype(float) @ y).max() <= 1 + 1e-9


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 9), st.integers(1, 10), st.integers(0, 2**31 - 1))
def test_presolved_dual_is_feasible_for_every_row(n: int, g: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    scan = rng.random((n, g)) < 0.35
    scan[rng.integers(0, n, g), np.arange(g)] = True  # every piece has a scanner
    problem = problem_from_matrix(scan, np.ones(g))
    cover = problem.scan[:, problem.targets].tocsr()
    pre = presolve(problem, connectivity=False)
    y = presolved_cover_dual(cover, problem.targets, pre, time_limit_s=10)
    lp = _full_lp(cover)
    assert (y >= 0).all() and (cover.astype(float) @ y).max() <= 1 + 1e-9  # every row
    assert y.sum() <= lp + 1e-6
    full = cover_lp_dual(cover)
    assert full.sum() == pytest.approx(lp, abs=1e-6)
    assert (cover.astype(float) @ full).max() <= 1 + 1e-9


@pytest.mark.parametrize(
    ("mode", "plan", "expected"),
    [("auto", 6, False), ("auto", 10, False), ("auto", 11, True), ("auto", 40, True),
     ("model", 4, True), ("bound", 40, False), ("none", 40, False)],
)  # fmt: skip
def test_the_excess_row_enters_the_milp_only_for_large_plans(mode, plan, expected) -> None:
    from types import SimpleNamespace

    from planner.network.milp import _excess_in_model
    from planner.network.options import EXCESS_MODEL_MIN_K

    assert EXCESS_MODEL_MIN_K == 10
    run = SimpleNamespace(o=NetworkOptions(excess_cut=mode), ub=lambda: plan)
    assert _excess_in_model(run) is expected
