"""Exact TSP (DFJ with lazy subtour cuts) against brute force, plus baselines and the checker."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

from planner.errors import ParameterError
from planner.route.tsp import (
    check_tour,
    improve_tour,
    mincut_subtours,
    nearest_neighbour_tour,
    ortools_routing_tour,
    solve_tsp,
    tour_length,
    violated_subtours,
)

VARIANTS = [  # (closed, start, end)
    (True, None, None),
    (True, 1, None),
    (False, None, None),
    (False, 1, None),
    (False, None, 0),
    (False, 1, 0),
]


def walking_matrix(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random walking-distance matrix: shortest paths on a random sparse planar-ish graph.

    Points in a 100 m square, edges between near neighbours with detour factors 1..2 (walls
    in the way), closed under shortest paths, so it is metric but not Euclidean.
    """
    p = rng.uniform(0, 100, (n, 2))
    e = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    w = e * rng.uniform(1.0, 2.0, e.shape)
    w = np.minimum(w, w.T)
    keep = rng.uniform(size=w.shape) < 0.6
    keep = keep | keep.T
    np.fill_diagonal(keep, False)
    # a Hamiltonian chain keeps the graph connected
    chain = rng.permutation(n)
    keep[chain[:-1], chain[1:]] = keep[chain[1:], chain[:-1]] = True
    g = np.where(keep, w, 0.0)
    return shortest_path(g, directed=False)


def brute_force(d: np.ndarray, closed: bool, start: int | None, end: int | None) -> float:
    """Shortest tour/path by enumerating every permutation (vectorised)."""
    n = len(d)
    if n == 1:
        return 0.0
    if closed:
        first = 0 if start is None else start
        rest = [v for v in range(n) if v != first]
        perms = np.array(list(itertools.permutations(rest)), dtype=np.int64).reshape(-1, n - 1)
        tours = np.concatenate([np.full((len(perms), 1), first), perms], axis=1)
        return float(d[tours, np.roll(tours, -1, axis=1)].sum(axis=1).min())
    perms = np.array(list(itertools.permutations(range(n))), dtype=np.int64)
    if start is not None:
        perms = perms[perms[:, 0] == start]
    if end is not None:
        perms = perms[perms[:, -1] == end]
    return float(d[perms[:, :-1], perms[:, 1:]].sum(axis=1).min())


@pytest.mark.parametrize("n", range(1, 9))
def test_exact_tour_equals_brute_force(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    for trial in range(3):
        d = walking_matrix(n, rng) if trial < 2 else np.round(rng.uniform(1, 50, (n, n)), 1)
        d = np.minimum(d, d.T)  # the last trial: a random, non-metric symmetric matrix
        np.fill_diagonal(d, 0)
        for closed, start, end in VARIANTS:
            if n < 2 and (start is not None or end is not None):
                continue
            if not closed and start is not None and end is not None and start == end:
                continue
            res = solve_tsp(d, closed=closed, start=start, end=end)
            best = brute_force(d, closed, start, end)
            assert res.status == "optimal"
            assert res.length == pytest.approx(best, abs=1e-6), (n, trial, closed, start, end)
            assert res.gap == 0.0 and res.bound == pytest.approx(best, abs=1e-6)
            assert (
                check_tour(
                    d,
                    res.order,
                    closed=closed,
                    start=start,
                    end=None if closed else end,
                    length=res.length,
                )
                == []
            )


def test_root_cuts_and_fixing_keep_the_optimum() -> None:
    """Reduced-cost fixing and root cuts are exact: same optimum as the plain lazy model."""
    rng = np.random.default_rng(7)
    for n in (12, 25):
        d = walking_matrix(n, rng)
        for closed, start, end in VARIANTS:
            with_fixing = solve_tsp(d, closed=closed, start=start, end=end)
            plain = solve_tsp(d, closed=closed, start=start, end=end, root_cuts=False)
            assert with_fixing.status == plain.status == "optimal"
            assert with_fixing.length == pytest.approx(plain.length, abs=1e-6)
            assert plain.edges_fixed == 0
        assert with_fixing.edges_fixed > 0  # the fixing did something on these instances


def test_open_path_is_solved_exactly_not_by_dropping_the_longest_leg() -> None:
    rng = np.random.default_rng(3)
    strictly_better = 0
    for _ in range(8):
        d = walking_matrix(8, rng)
        loop = solve_tsp(d, closed=True)
        legs = d[loop.order, np.roll(loop.order, -1)]
        path = solve_tsp(d, closed=False)
        assert path.length <= loop.length - legs.max() + 1e-9
        assert path.length == pytest.approx(brute_force(d, False, None, None), abs=1e-6)
        strictly_better += path.length < loop.length - legs.max() - 1e-6
    assert strictly_better > 0


def test_points_on_a_line() -> None:
    """Four points on a line: the open path walks it once, the loop twice."""
    x = np.array([0.0, 30.0, 10.0, 20.0])
    d = np.abs(x[:, None] - x[None])
    path = solve_tsp(d, closed=False)
    assert path.length == pytest.approx(30.0)
    assert path.order.tolist() in ([0, 2, 3, 1], [1, 3, 2, 0])
    assert solve_tsp(d, closed=True).length == pytest.approx(60.0)
    fixed = solve_tsp(d, closed=False, start=2)
    assert fixed.order[0] == 2 and fixed.length == pytest.approx(40.0)
    both = solve_tsp(d, closed=False, start=2, end=3)
    assert both.order.tolist() == [2, 0, 1, 3] and both.length == pytest.approx(50.0)


def test_fixed_start_and_end() -> None:
    rng = np.random.default_rng(11)
    d = walking_matrix(7, rng)
    for s in range(7):
        loop = solve_tsp(d, closed=True, start=s)
        assert loop.order[0] == s
        assert loop.length == pytest.approx(solve_tsp(d, closed=True).length)
        only_end = solve_tsp(d, closed=False, end=s)
        assert only_end.order[-1] == s
        assert only_end.length == pytest.approx(brute_force(d, False, None, s))
    assert solve_tsp(d, closed=True, end=4).order[0] == 4  # a loop ends where it starts


def test_baselines_are_valid_and_never_shorter() -> None:
    rng = np.random.default_rng(5)
    d = walking_matrix(30, rng)
    for closed, start, end in VARIANTS:
        exact = solve_tsp(d, closed=closed, start=start, end=end)
        nn = nearest_neighbour_tour(d, closed=closed, start=start, end=end)
        ort = ortools_routing_tour(d, closed=closed, start=start, end=end, time_limit_s=0.2)
        for tour in (nn, ort):
            assert tour.status == "feasible"
            assert (
                check_tour(
                    d,
                    tour.order,
                    closed=closed,
                    start=start,
                    end=None if closed else end,
                    length=tour.length,
                )
                == []
            )
            assert exact.length <= tour.length + 1e-6


def test_time_limit_returns_a_valid_tour_with_an_honest_gap() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 300, (90, 2))
    d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
    res = solve_tsp(d, closed=True, time_limit_s=0.05)
    assert check_tour(d, res.order, closed=True, length=res.length) == []
    assert res.status in ("feasible", "optimal")
    assert 0.0 <= res.bound <= res.length + 1e-9
    assert res.gap == pytest.approx((res.length - res.bound) / res.length)
    if res.status == "optimal":
        assert res.gap == 0.0


def test_checker_catches_bad_tours() -> None:
    d = walking_matrix(5, np.random.default_rng(1))
    good = np.array([0, 1, 2, 3, 4])
    assert check_tour(d, good, closed=True) == []
    assert check_tour(d, np.array([0, 1, 2, 3]), closed=True)
    assert check_tour(d, np.array([0, 1, 2, 3, 3]), closed=True)
    assert check_tour(d, good, closed=False, start=1)
    assert check_tour(d, good, closed=False, end=0)
    assert check_tour(d, good, closed=True, length=tour_length(d, good, closed=True) + 1)
    assert check_tour(d, good, closed=False, length=tour_length(d, good, closed=False)) == []


def test_separation_finds_subtours_and_min_cuts() -> None:
    n = 6
    iu, iv = np.triu_indices(n, 1)
    val = np.zeros(len(iu))

    def put(u: int, v: int, x: float) -> None:
        val[np.flatnonzero((iu == min(u, v)) & (iv == max(u, v)))[0]] = x

    for u, v in ((0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3)):  # two triangles
        put(u, v, 1.0)
    found = violated_subtours(val, iu, iv, n)
    assert sorted(rhs for _, rhs in found) == [2, 2]
    # Connected but with a weak cut: the triangles joined by two edges of 0.25.
    put(0, 3, 0.25)
    put(1, 4, 0.25)
    put(0, 1, 0.75)
    put(3, 4, 0.75)
    assert violated_subtours(val, iu, iv, n, thresholds=(1e-6,)) == []
    cuts = mincut_subtours(val, iu, iv, n)
    assert len(cuts) >= 1
    for edges, rhs in cuts:
        assert rhs == 2 and val[edges].sum() > rhs


def test_local_search_improves_and_keeps_fixed_edges() -> None:
    rng = np.random.default_rng(2)
    d = walking_matrix(25, rng)
    start = rng.permutation(25)
    better = improve_tour(d, start)
    assert sorted(better.tolist()) == list(range(25))
    assert tour_length(d, better, closed=True) < tour_length(d, start, closed=True)
    fixed = np.zeros((25, 25), dtype=bool)
    a, b = int(start[3]), int(start[4])
    fixed[a, b] = fixed[b, a] = True
    kept = improve_tour(d, start, fixed=fixed)
    pos = {v: i for i, v in enumerate(kept.tolist())}
    assert abs(pos[a] - pos[b]) in (1, 24)


@pytest.mark.parametrize(
    ("dist", "kwargs", "match"),
    [
        (np.zeros((2, 3)), {}, "square"),
        (np.array([[0.0, np.inf], [np.inf, 0.0]]), {}, "non-finite"),
        (np.array([[0.0, 1.0], [2.0, 0.0]]), {}, "symmetric"),
        (np.array([[0.0, -1.0], [-1.0, 0.0]]), {}, ">= 0"),
        (np.zeros((3, 3)), {"start": 3}, "node index"),
        (np.zeros((3, 3)), {"start": 0, "end": 1}, "closed route ends where it starts"),
        (np.zeros((3, 3)), {"closed": False, "start": 1, "end": 1}, "cannot start and end"),
        (np.zeros((3, 3)), {"time_limit_s": 0}, "time_limit_s"),
    ],
)
def test_bad_input_is_rejected_clearly(dist: np.ndarray, kwargs: dict, match: str) -> None:
    with pytest.raises(ParameterError, match=match):
        solve_tsp(dist, **kwargs)


def test_public_names_are_re_exported_from_tsp() -> None:
    from planner.route import heuristics, tour, tsp

    for mod, names in (
        (tour, ("TourResult", "check_tour", "tour_length", "LENGTH_ATOL", "LENGTH_RTOL")),
        (heuristics, ("nearest_neighbour_tour", "ortools_routing_tour", "improve_tour")),
    ):
        for name in names:
            assert getattr(tsp, name) is getattr(mod, name)
            assert name in tsp.__all__
