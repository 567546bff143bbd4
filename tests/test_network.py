"""Tests of planner.network.milp: optimality, both connectivity models, statuses, the teaching case.

The helpers ``random_problem`` and ``exhaustive_optimum`` are also used by the presolve and
greedy tests.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from planner.errors import ParameterError, SolverError
from planner.network.connectivity import analyse_connectivity
from planner.network.milp import (
    CONNECTIVITY_MODELS,
    DEFAULT_CONNECTIVITY_MODEL,
    NetworkOptions,
    check_solution,
    solve_network,
)
from planner.network.presolve import Presolved, presolve
from planner.network.problem import CoverProblem, problem_from_matrix

SAMPLES = Path(__file__).resolve().parents[1] / "sample_sites"


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def random_problem(
    seed: int,
    *,
    n_cand: int = 11,
    n_pieces: int = 24,
    min_overlap_m: float | None = None,
    pinned: bool = False,
) -> CoverProblem:
    """A small random geometric instance: wall pieces on a few segments, candidates around.

    A candidate scans a piece within 25 m, on the piece's outer side, at most 70 degrees off the
    normal, unless a random "occlusion" (probability 0.25) hides it.
    """
    rng = np.random.default_rng(seed)
    walls = rng.uniform(0, 40, size=(4, 2))
    normal_angle = rng.uniform(0, 2 * np.pi, size=4)
    wall = rng.integers(0, 4, n_pieces)
    mid = walls[wall] + rng.normal(0, 4, size=(n_pieces, 2))
    normal = np.stack([np.cos(normal_angle[wall]), np.sin(normal_angle[wall])], 1)
    cand = rng.uniform(-5, 45, size=(n_cand, 2))
    v = cand[:, None] - mid[None]
    dist = np.linalg.norm(v, axis=2)
    cos = (v * normal[None]).sum(2) / np.maximum(dist, 1e-9)
    scan = (dist <= 25) & (dist >= 1) & (cos >= np.cos(np.radians(70)))
    scan &= rng.random(scan.shape) > 0.25
    length = rng.uniform(0.5, 3.0, n_pieces)
    if min_overlap_m is None:
        min_overlap_m = float(rng.choice([0.0, 2.0, 5.0, 8.0]))
    pins = np.array([int(rng.integers(n_cand))]) if pinned else None
    return problem_from_matrix(scan, length, xy=cand, min_overlap_m=min_overlap_m, pinned=pins)


def relay_problem(seed: int, n_cand: int, n_pieces: int, window: int) -> CoverProblem:
    """Candidates spread along a wall of ``n_pieces`` unit pieces; candidate ``i`` scans the pieces
    within ``window`` of its position (some dropped at random); the targets are 2-4 pieces far
    apart, the rest of the wall only carries the overlaps (``min_overlap_m`` = 2 pieces)."""
    rng = np.random.default_rng(seed)
    step = n_pieces / n_cand
    pos = np.sort((np.arange(n_cand) + 0.5 + rng.uniform(-0.5, 0.5, n_cand)) * step)
    piece = np.arange(n_pieces) + 0.5
    scan = np.abs(pos[:, None] - piece[None]) <= window
    scan &= rng.random(scan.shape) > 0.15
    k = int(rng.integers(2, 5))
    target = np.zeros(n_pieces, bool)
    target[np.linspace(0, n_pieces - 1, k).round().astype(int)] = True
    xy = np.stack([pos, np.zeros(n_cand)], 1)
    return problem_from_matrix(scan, np.ones(n_pieces), xy=xy, target=target, min_overlap_m=2.0)


def presolved_connected(problem: CoverProblem, *, enabled: bool = True) -> Presolved | None:
    """The connected problem presolved as ``solve_network`` presolves it (on its feasible
    components; ``enabled=False``: unreduced); ``None`` if no connected cover exists."""
    report = analyse_connectivity(problem, with_lstar=False)
    if not report.feasible:
        return None
    allowed = np.isin(report.component, report.feasible_components)
    return presolve(problem, connectivity=True, enabled=enabled, allowed=allowed)


def bitmasks(problem: CoverProblem) -> tuple[list[int], int, list[int], int]:
    """The problem as bit masks for enumeration (written here, independent of the planner):
    the targets each candidate scans, all targets, each candidate's overlap-graph
    neighbours, the pinned candidates."""
    n = problem.n_candidates
    scan = sp.csr_matrix(problem.scan)[:, problem.targets]
    cover = [sum(1 << int(j) for j in scan[i].indices) for i in range(n)]
    full = (1 << len(problem.targets)) - 1
    nb = [0] * n
    for a, b in problem.edges():
        nb[a] |= 1 << int(b)
        nb[b] |= 1 << int(a)
    pins = 0
    for p in problem.pinned:
        pins |= 1 << int(p)
    return cover, full, nb, pins


def exhaustive_optimum(problem: CoverProblem, *, connectivity: bool) -> int | None:
    """Fewest standpoints by enumerating subsets in increasing size (``None``: infeasible)."""
    n = problem.n_candidates
    cover, full, nb, pins = bitmasks(problem)

    def connected(mask: int) -> bool:
        seen = frontier = mask & -mask
        while frontier:
            new = 0
            f = frontier
            while f:
                low = f & -f
                new |= nb[low.bit_length() - 1]
                f ^= low
            frontier = new & mask & ~seen
            seen |= frontier
        return seen == mask

    for k in range(n + 1):
        for combo in itertools.combinations(range(n), k):
            mask = sum(1 << i for i in combo)
            if mask & pins != pins:
                continue
            got = 0
            for i in combo:
                got |= cover[i]
            if got != full:
                continue
            if connectivity and mask and not connected(mask):
                continue
            return k
    return None


def relay_gaps(seeds: range, n_cand: int, n_pieces: int, window: int) -> list[int]:
    """Connected minus plain optimum of each :func:`relay_problem` with a connected cover."""
    gaps = []
    for seed in seeds:
        problem = relay_problem(seed, n_cand, n_pieces, window)
        plain = exhaustive_optimum(problem, connectivity=False)
        connected = exhaustive_optimum(problem, connectivity=True)
        if plain is not None and connected is not None:
            gaps.append(connected - plain)
    return gaps


def _sample_problem(name: str, **params: float):
    from planner.coverage.pieces import cover_problem
    from planner.params import PlanParameters
    from planner.pipeline import prepare
    from planner.site.model import load_site

    site = load_site(SAMPLES / f"{name}.geojson")
    par = PlanParameters(**params)
    prep = prepare(site, par)
    return cover_problem(prep.coverage, par, n_walls=len(site.walls))


# ---------------------------------------------------------------------------------------------
# The teaching case and the sample sites
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def square_problem() -> CoverProblem:
    return _sample_problem("square", min_overlap_m=10.0)


def test_square_needs_two_without_connectivity(square_problem: CoverProblem) -> None:
    res = solve_network(square_problem, NetworkOptions(connectivity=False, time_limit_s=30))
    assert res.status == "optimal"
    assert res.objective == 2 and len(res.chosen) == 2
    assert res.bound == 2.0 and res.gap == 0.0
    assert check_solution(square_problem, res.chosen, connectivity=False) == []


@pytest.mark.parametrize("model", CONNECTIVITY_MODELS)
def test_square_needs_three_with_connectivity(square_problem: CoverProblem, model: str) -> None:
    opts = NetworkOptions(connectivity_model=model, time_limit_s=30, exact_search=False)
    res = solve_network(square_problem, opts)
    assert res.status == "optimal" and res.objective == 3
    assert check_solution(square_problem, res.chosen) == []
    assert res.greedy_count >= res.objective
    # Neighbouring standpoints share one full 20 m wall at most.
    assert 19.0 <= res.max_connectable_overlap_m <= 20.0 + 1e-6


def test_square_is_infeasible_at_25_m(square_problem: CoverProblem) -> None:
    import dataclasses

    problem = dataclasses.replace(square_problem, min_overlap_m=25.0)
    res = solve_network(problem, NetworkOptions(time_limit_s=30))
    assert res.status == "infeasible"
    assert res.objective is None and len(res.chosen) == 0
    assert math.isinf(res.bound)
    assert 19.0 <= res.max_connectable_overlap_m <= 20.0 + 1e-6
    assert "infeasible" in res.message and "min_overlap_m" in res.message
    assert f"{res.max_connectable_overlap_m:.2f}" in res.message
    # Each group is the target walls one registrable network can scan (two walls of a corner);
    # together the groups cover every target and none contains another.
    assert len(res.unlinked) >= 2
    union = np.unique(np.concatenate(res.unlinked))
    assert np.array_equal(union, np.sort(problem.targets))
    sets = [set(g.tolist()) for g in res.unlinked]
    assert not any(a <= b for a, b in itertools.permutations(sets, 2))


def test_flow_and_cuts_agree_on_campus() -> None:
    # min_gap_m=0: every piece a target (with the 0.05 m default the flow model needs ~100 s)
    problem = _sample_problem("campus", grid_step_m=3.0, min_overlap_m=30.0, min_gap_m=0.0)
    got = {
        m: solve_network(
            problem, NetworkOptions(connectivity_model=m, time_limit_s=60, exact_search=False)
        )
        for m in CONNECTIVITY_MODELS
    }
    assert all(r.status == "optimal" for r in got.values())
    assert got["flow"].objective == got["cuts"].objective
    for r in got.values():
        assert check_solution(problem, r.chosen) == []
        assert r.greedy_count >= r.objective


def test_flow_and_cuts_agree_on_block() -> None:
    problem = _sample_problem("block", grid_step_m=8.0, min_overlap_m=10.0)
    got = {
        m: solve_network(
            problem, NetworkOptions(connectivity_model=m, time_limit_s=120, exact_search=False)
        )
        for m in CONNECTIVITY_MODELS
    }
    assert all(r.status == "optimal" for r in got.values()), {m: r.status for m, r in got.items()}
    assert got["flow"].objective == got["cuts"].objective
    for r in got.values():
        assert check_solution(problem, r.chosen) == []


def test_campus_with_paper_parameters_is_connected_and_optimal() -> None:
    problem = _sample_problem("campus")  # grid 1.5 m, range 1-50 m, 70 deg, overlap 50 m
    res = solve_network(problem, NetworkOptions(time_limit_s=60))
    assert res.status == "optimal"
    assert check_solution(problem, res.chosen) == []
    assert res.max_connectable_overlap_m >= 50.0
    assert res.greedy_count >= res.objective
    size = res.model_size
    assert size["candidates_after"] < size["candidates_before"]
    assert size["pieces_after"] < size["pieces_before"]


# ---------------------------------------------------------------------------------------------
# Optimality against exhaustive search
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("connectivity", [False, True])
def test_matches_exhaustive_search(seed: int, connectivity: bool) -> None:
    problem = random_problem(seed, pinned=seed % 4 == 3)
    expected = exhaustive_optimum(problem, connectivity=connectivity)
    # the MILP models proving it alone (exact_search=False), and the default path
    variants = [("cuts", True, False), ("cuts", False, False), ("cuts", True, True)]
    if connectivity:
        variants += [("flow", True, False), ("flow", False, False)]
    for model, with_presolve, exact in variants:
        res = solve_network(
            problem,
            NetworkOptions(
                connectivity=connectivity,
                connectivity_model=model,
                presolve=with_presolve,
                exact_search=exact,
                time_limit_s=30,
            ),
        )
        if expected is None:
            assert res.status == "infeasible", (model, with_presolve)
            assert len(res.unlinked) > 0 and res.message
            continue
        assert res.status == "optimal", (model, with_presolve, res.message)
        assert res.objective == expected, (model, with_presolve)
        assert res.bound == expected and res.gap == 0.0
        assert check_solution(problem, res.chosen, connectivity=connectivity) == []
        assert res.greedy_count >= expected
        assert set(problem.pinned.tolist()) <= set(res.chosen.tolist())


def test_pinned_standpoints_are_kept() -> None:
    problem = random_problem(5, n_cand=10)
    free = solve_network(problem, NetworkOptions(connectivity=False, time_limit_s=30))
    outsider = int(np.setdiff1d(np.arange(problem.n_candidates), free.chosen)[0])
    pinned = problem_from_matrix(problem.scan, problem.piece_length_m, pinned=np.array([outsider]))
    res = solve_network(pinned, NetworkOptions(connectivity=False, time_limit_s=30))
    assert outsider in res.chosen
    assert res.objective == exhaustive_optimum(pinned, connectivity=False)


# ---------------------------------------------------------------------------------------------
# Time limit, options, errors, independent check
# ---------------------------------------------------------------------------------------------


def test_time_limit_returns_a_valid_plan_with_a_correct_gap() -> None:
    problem = _sample_problem("block", grid_step_m=4.0, min_overlap_m=10.0)
    quick = solve_network(problem, NetworkOptions(connectivity=False, time_limit_s=0.5))
    full = solve_network(problem, NetworkOptions(connectivity=False, time_limit_s=120))
    assert full.status == "optimal" and full.gap == 0.0
    # 0.5 s is far from enough on these 2-core machines (the full solve takes seconds).
    assert quick.status == "feasible"
    assert quick.seconds < 0.5 + 2.0
    assert check_solution(problem, quick.chosen, connectivity=False) == []
    assert quick.bound <= full.objective <= quick.objective  # a proven bound, a valid plan
    assert quick.bound == int(quick.bound) >= 1
    assert quick.gap == pytest.approx((quick.objective - quick.bound) / quick.objective)
    assert quick.gap > 0 and "time limit" in quick.message
    assert quick.objective <= quick.greedy_count


def test_default_model_is_valid() -> None:
    assert DEFAULT_CONNECTIVITY_MODEL in CONNECTIVITY_MODELS
    assert NetworkOptions().connectivity_model == DEFAULT_CONNECTIVITY_MODEL


@pytest.mark.parametrize(
    "kwargs",
    [
        {"connectivity_model": "magic"},
        {"time_limit_s": 0},
        {"time_limit_s": float("nan")},
        {"seed": -1},
        {"seed": 1.5},
        {"connectivity": "yes"},
        {"progress": 3},
        {"on_progress": "no"},
        {"stop": 1},
        {"lns": "yes"},
        {"fractional_cuts": "some"},
        {"fractional_cuts": True},
        {"excess_cut": True},
        {"excess_cut": "all"},
    ],
)
def test_options_are_validated(kwargs: dict) -> None:
    with pytest.raises(ParameterError):
        NetworkOptions(**kwargs)


def test_options_are_keyword_only() -> None:
    with pytest.raises(TypeError):
        NetworkOptions(True)  # type: ignore[misc]


def unscanned_target_problem(seed: int) -> CoverProblem:
    """A problem whose only target piece no candidate scans (malformed input)."""
    good = random_problem(seed)
    return CoverProblem(
        xy=good.xy,
        candidate=good.candidate,
        scan=sp.csr_matrix((good.n_candidates, 1), dtype=bool),
        piece_length_m=np.ones(1),
        piece_target_length_m=np.ones(1),
        targets=np.array([0]),
        overlap_m=sp.csr_matrix((good.n_candidates, good.n_candidates)),
        min_overlap_m=0.0,
        pinned=np.zeros(0, np.int64),
    )


def test_unscanned_target_is_a_parameter_error() -> None:
    bad = unscanned_target_problem(1)
    with pytest.raises(ParameterError, match="no candidate"):
        solve_network(bad, NetworkOptions())


def test_backend_failure_is_a_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.network.scip as network

    def broken(*args, **kwargs):
        try:
            raise RuntimeError("the real cause")
        except RuntimeError:
            raise AttributeError("'StatusNotOk' object has no attribute 'canonical_code'")  # noqa: B904

    monkeypatch.setattr(network.mathopt, "solve", broken)
    problem = _sample_problem("block", grid_step_m=6.0, min_overlap_m=10.0)
    with pytest.raises(SolverError, match="the real cause"):
        solve_network(problem, NetworkOptions(connectivity=False, time_limit_s=10))


def test_progress_is_reported() -> None:
    seen: list[str] = []
    problem = random_problem(2)
    solve_network(problem, NetworkOptions(progress=lambda msg, frac: seen.append(msg)))
    assert seen and seen[-1].startswith("done")


def test_check_solution_finds_problems() -> None:
    # Two pieces; candidate 0 scans piece 0, candidate 1 scans piece 1, candidate 2 both.
    scan = np.array([[1, 0], [0, 1], [1, 1]], bool)
    problem = problem_from_matrix(scan, np.array([5.0, 5.0]), min_overlap_m=4.0, pinned=[0])
    assert check_solution(problem, np.array([0, 2])) == []
    assert any("not scanned" in e for e in check_solution(problem, np.array([0])))
    # 0 and 1 share nothing: disconnected.
    assert any("not connected" in e for e in check_solution(problem, np.array([0, 1])))
    assert check_solution(problem, np.array([0, 1]), connectivity=False) == []
    assert any("pinned" in e for e in check_solution(problem, np.array([1, 2])))
    assert any("outside" in e for e in check_solution(problem, np.array([0, 7])))
    assert any("more than once" in e for e in check_solution(problem, np.array([0, 2, 2])))
