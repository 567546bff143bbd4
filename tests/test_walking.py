"""Walking distances and leg paths: the free-space model (default) and the octilinear grid."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString
from walk_sites import CLEARANCE, TOL  # fixtures square, block: conftest plugin

from planner.coverage.grid import Candidates
from planner.coverage.reference import shortest_walk, shortest_walks
from planner.errors import ParameterError, UnreachableError
from planner.route.walking import (
    astar_distance,
    astar_matrix,
    polyline_length,
    simplify_collinear,
    walking_distances,
    walking_graph,
)
from planner.site.model import Site


def nearest_candidate(c: Candidates, xy: tuple[float, float]) -> np.ndarray:
    return c.xy[int(np.argmin(np.hypot(*(c.xy - np.asarray(xy)).T)))]


def centre(site: Site) -> np.ndarray:
    return np.asarray(site.buildings[0].centroid.coords[0])


def assert_walkable(site: Site, c: Candidates, poly: np.ndarray) -> None:
    line = LineString(poly)
    grown = shapely.buffer(site.blocked(), CLEARANCE - TOL)
    assert not line.intersects(grown), "the path comes closer than clearance to a building"
    assert shapely.buffer(c.free, TOL).covers(line), "the path leaves the free space"


@pytest.mark.parametrize("model", ["grid", "free"])
def test_path_around_a_building_is_longer_than_the_straight_line(
    square: tuple[Site, Candidates], model: str
) -> None:
    site, c = square
    cx, cy = centre(site)
    west = nearest_candidate(c, (cx - 20, cy))
    east = nearest_candidate(c, (cx + 20, cy))
    wd = walking_distances(c, np.array([west, east]), walk_model=model)
    straight = float(np.hypot(*(east - west)))
    exact = shortest_walk(c.free, west, east)
    if model == "grid":
        # Around a 22 m x 22 m box (building + clearance): at least 14.2 + 22 + 14.2 m.
        assert wd.matrix[0, 1] > 50.0 > straight
        assert wd.matrix[0, 1] < 50.5 * 1.09  # octilinear moves: at most ~8 % longer
    else:
        # Hand check: from (-20, 0) to (20, 0) around the rounded corners (radius 1) of
        # [-10, 10]^2: 2 * sqrt(200 - 1) + 20 + 2 * 0.856 = 49.93 m; the grid points are
        # within 0.75 m of those ends, so compare with the brute-force shortest path.
        assert wd.matrix[0, 1] == pytest.approx(exact, abs=1e-6)
        assert straight < wd.matrix[0, 1] < 51.0
    path = wd.path(0, 1)
    assert np.array_equal(path[0], west) and np.array_equal(path[-1], east)
    assert polyline_length(path) == pytest.approx(wd.matrix[0, 1], abs=1e-9)
    assert LineString(path).intersects(site.buildings[0]) is False
    assert_walkable(site, c, path)
    back = wd.path(1, 0)
    assert polyline_length(back) == pytest.approx(wd.matrix[0, 1], abs=1e-9)


def test_free_walk_around_a_rounded_corner_is_the_hand_derived_length() -> None:
    """(-20, 0) -> (20, 0) around [-10, 10]^2 grown by 1 m: two tangents sqrt(14.142^2 - 1),
    the top side 20 m and two arcs of 49.05 degrees (radius 1), on the 64-gon buffer."""
    from planner.coverage.grid import build_candidates
    from planner.params import PlanParameters
    from planner.site.model import site_from_metric

    site = site_from_metric([shapely.box(-10, -10, 10, 10)], boundary=shapely.box(-30, -30, 30, 30))
    c = build_candidates(site, PlanParameters(grid_step_m=1.0))
    wd = walking_distances(c, np.array([[-20.0, 0.0], [20.0, 0.0]]))
    d = np.hypot(10, 10)
    arc = np.radians(45) + np.arcsin(1 / d)
    hand = 2 * np.sqrt(d**2 - 1) + 20 + 2 * arc
    assert wd.matrix[0, 1] == pytest.approx(hand, abs=2e-3)  # chords vs arcs: < 2 mm
    assert wd.matrix[0, 1] == pytest.approx(shortest_walk(c.free, *wd.points_xy), abs=1e-6)


@pytest.mark.parametrize("model", ["grid", "free"])
def test_matrix_is_symmetric_metric_and_equals_astar(
    block: tuple[Site, Candidates], model: str
) -> None:
    site, c = block
    rng = np.random.default_rng(0)
    pts = c.xy[rng.choice(np.flatnonzero(c.reachable), 7, replace=False)]
    pts = np.vstack([pts, pts[0] + [0.4, 0.3]])  # one off-grid point
    wd = walking_distances(c, pts, walk_model=model)
    m = wd.matrix
    assert np.array_equal(m, m.T) and np.all(np.diag(m) == 0)
    # triangle inequality m[a, c] <= m[a, b] + m[b, c], indexed [a, b, c]
    assert np.all(m[:, None, :] <= m[:, :, None] + m[None, :, :] + 1e-9)
    euclid = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert np.all(m >= euclid - 1e-9)
    assert np.allclose(astar_matrix(c, pts, walk_model=model), m, atol=1e-9)
    if model == "free":  # the reduced graph loses no shortest path
        assert np.allclose(m, shortest_walks(c.free, pts), atol=1e-6)
    for a in range(len(pts)):
        for b in range(len(pts)):
            if a != b:
                leg = wd.path(a, b)
                assert polyline_length(leg) == pytest.approx(m[a, b], abs=1e-9)
                assert_walkable(site, c, leg)


@pytest.mark.parametrize("model", ["grid", "free"])
def test_off_grid_point_is_joined_with_straight_moves(
    square: tuple[Site, Candidates], model: str
) -> None:
    site, c = square
    cx, cy = centre(site)
    on = nearest_candidate(c, (cx - 20, cy))
    off = on + np.array([0.37, -0.52])
    wd = walking_distances(c, np.array([on, off]), walk_model=model)
    assert wd.off_grid.tolist() == [False, True]
    assert wd.matrix[0, 1] == pytest.approx(np.hypot(0.37, 0.52), abs=1e-9)
    path = wd.path(1, 0)
    assert np.array_equal(path[0], off) and np.array_equal(path[-1], on)
    graph, gxy, node, _ = walking_graph(c, np.array([on, off]), walk_model=model)
    assert np.array_equal(gxy[node[1]], off)
    if model == "grid":
        assert node[1] == len(c)
    length, nodes = astar_distance(graph, gxy, int(node[0]), int(node[1]))
    assert length == pytest.approx(wd.matrix[0, 1]) and nodes[0] == node[0]


def test_coinciding_points_have_distance_zero(square: tuple[Site, Candidates]) -> None:
    _, c = square
    p = c.xy[c.reachable][0]
    wd = walking_distances(c, np.array([p, p, p + 0.25, p + 0.25]))
    assert wd.matrix[0, 1] == 0 and wd.matrix[2, 3] == 0
    assert wd.path(0, 1).shape == (2, 2)


def test_point_inside_a_building_is_a_clear_error(square: tuple[Site, Candidates]) -> None:
    site, c = square
    cx, cy = centre(site)
    good = nearest_candidate(c, (cx - 20, cy))
    with pytest.raises(UnreachableError, match=r"1 at \("):
        walking_distances(c, np.array([good, [cx, cy]]))
    with pytest.raises(UnreachableError, match="free space"):
        walking_distances(c, np.array([[cx + 10.5, cy]]))  # inside the clearance


def test_closed_courtyard_is_unreachable(block: tuple[Site, Candidates]) -> None:
    _, c = block
    pocket = c.xy[~c.reachable][0]
    outside = c.xy[c.reachable][:2]
    wd = walking_distances(c, np.vstack([outside, pocket]))
    assert np.isinf(wd.matrix[0, 2]) and np.isinf(wd.matrix[2, 1])
    assert np.isfinite(wd.matrix[0, 1])
    groups = wd.groups()
    assert [g.tolist() for g in groups] == [[0, 1], [2]]
    with pytest.raises(UnreachableError, match="No walk joins point 0"):
        wd.path(0, 2)


def test_bad_points_are_rejected(square: tuple[Site, Candidates]) -> None:
    _, c = square
    with pytest.raises(ParameterError):
        walking_distances(c, np.zeros((0, 2)))
    with pytest.raises(ParameterError):
        walking_distances(c, np.array([[np.nan, 1.0]]))


def test_simplify_collinear_keeps_shape_and_length() -> None:
    xy = np.array([[0, 0], [1, 0], [2, 0], [2, 0], [3, 1], [4, 2], [4, 3], [4, 4.0]])
    s = simplify_collinear(xy)
    assert s.tolist() == [[0, 0], [2, 0], [4, 2], [4, 4]]
    assert polyline_length(s) == pytest.approx(polyline_length(xy))
    back = np.array([[0, 0], [2, 0], [1, 0.0]])  # a U-turn is not straight
    assert len(simplify_collinear(back)) == 3
