"""Walking distances and leg paths on the octilinear candidate grid."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString
from walk_sites import CLEARANCE, TOL  # fixtures square, block: conftest plugin

from planner.coverage.grid import Candidates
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


def test_path_around_a_building_is_longer_than_the_straight_line(
    square: tuple[Site, Candidates],
) -> None:
    site, c = square
    cx, cy = centre(site)
    west = nearest_candidate(c, (cx - 20, cy))
    east = nearest_candidate(c, (cx + 20, cy))
    wd = walking_distances(c, np.array([west, east]))
    straight = float(np.hypot(*(east - west)))
    # Around a 22 m x 22 m box (building + clearance): at least 14.2 + 22 + 14.2 m.
    assert wd.matrix[0, 1] > 50.0 > straight
    assert wd.matrix[0, 1] < 50.5 * 1.09  # octilinear moves: at most ~8 % longer
    path = wd.path(0, 1)
    assert np.array_equal(path[0], west) and np.array_equal(path[-1], east)
    assert polyline_length(path) == pytest.approx(wd.matrix[0, 1], abs=1e-9)
    assert LineString(path).intersects(site.buildings[0]) is False
    assert_walkable(site, c, path)
    back = wd.path(1, 0)
    assert polyline_length(back) == pytest.approx(wd.matrix[0, 1], abs=1e-9)


def test_matrix_is_symmetric_metric_and_equals_astar(block: tuple[Site, Candidates]) -> None:
    site, c = block
    rng = np.random.default_rng(0)
    pts = c.xy[rng.choice(np.flatnonzero(c.reachable), 7, replace=False)]
    pts = np.vstack([pts, pts[0] + [0.4, 0.3]])  # one off-grid point
    wd = walking_distances(c, pts)
    m = wd.matrix
    assert np.array_equal(m, m.T) and np.all(np.diag(m) == 0)
    # triangle inequality m[a, c] <= m[a, b] + m[b, c], indexed [a, b, c]
    assert np.all(m[:, None, :] <= m[:, :, None] + m[None, :, :] + 1e-9)
    euclid = np.hypot(*(pts[:, None] - pts[None]).transpose(2, 0, 1))
    assert np.all(m >= euclid - 1e-9)
    assert np.allclose(astar_matrix(c, pts), m, atol=1e-9)
    for a in range(len(pts)):
        for b in range(len(pts)):
            if a != b:
                leg = wd.path(a, b)
                assert polyline_length(leg) == pytest.approx(m[a, b], abs=1e-9)
                assert_walkable(site, c, leg)


def test_off_grid_point_is_joined_with_straight_moves(square: tuple[Site, Candidates]) -> None:
    site, c = square
    cx, cy = centre(site)
    on = nearest_candidate(c, (cx - 20, cy))
    off = on + np.array([0.37, -0.52])
    wd = walking_distances(c, np.array([on, off]))
    assert wd.off_grid.tolist() == [False, True]
    assert wd.matrix[0, 1] == pytest.approx(np.hypot(0.37, 0.52), abs=1e-9)
    path = wd.path(1, 0)
    assert np.array_equal(path[0], off) and np.array_equal(path[-1], on)
    graph, gxy, node, _ = walking_graph(c, np.array([on, off]))
    assert node[1] == len(c) and np.array_equal(gxy[node[1]], off)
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
