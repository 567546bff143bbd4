"""The walkable route: exact tour on walking distances, polyline around buildings, endpoints."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point
from walk_sites import CLEARANCE, SAMPLES, TOL  # fixtures square, block: conftest plugin

from planner.coverage.grid import Candidates, build_candidates
from planner.errors import ParameterError, UnreachableError
from planner.params import PlanParameters
from planner.route.route import Route, plan_route, resolve_endpoint
from planner.route.walking import polyline_length, walking_distances
from planner.site.model import Site, load_site


def near(c: Candidates, xy: tuple[float, float]) -> np.ndarray:
    return c.xy[int(np.argmin(np.hypot(*(c.xy - np.asarray(xy)).T)))]


def sample(c: Candidates, k: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return c.xy[rng.choice(np.flatnonzero(c.reachable), k, replace=False)]


def assert_route_is_walkable(site: Site, c: Candidates, route: Route, pts: np.ndarray) -> None:
    line = LineString(route.polyline)
    assert not line.intersects(shapely.buffer(site.blocked(), CLEARANCE - TOL))
    for r in site.restricted:
        assert not line.intersects(shapely.buffer(r, -TOL))
    assert shapely.buffer(site.boundary, TOL).covers(line)
    # it starts at the first standpoint, passes all in order, and closes the loop if closed
    assert np.allclose(route.polyline[0], pts[route.order[0]])
    end = route.order[0] if route.closed else route.order[-1]
    assert np.allclose(route.polyline[-1], pts[end])
    cur = 0
    for i in route.order:
        hit = np.flatnonzero(np.hypot(*(route.polyline[cur:] - pts[i]).T) < 1e-9)
        assert len(hit), f"standpoint {i} is not on the polyline after vertex {cur}"
        cur += int(hit[0])
    assert route.length_m == pytest.approx(polyline_length(route.polyline), abs=1e-9)
    assert route.leg_length_m.sum() == pytest.approx(route.length_m)
    k = len(route.order)
    assert len(route.leg_length_m) == (k if route.closed else k - 1)


def test_route_around_a_building_never_enters_it(square: tuple[Site, Candidates]) -> None:
    site, c = square
    cx, cy = np.asarray(site.buildings[0].centroid.coords[0])
    pts = np.array([near(c, (cx - 20, cy)), near(c, (cx + 20, cy))])
    route = plan_route(c, pts)
    straight = 2 * float(np.hypot(*(pts[1] - pts[0])))
    assert route.length_m > straight + 15  # around the building both ways
    assert route.status == "optimal"
    assert_route_is_walkable(site, c, route, pts)
    assert not LineString(route.polyline).intersects(site.buildings[0])
    # a loop through the four sides goes round the building: it encloses its centre
    four = np.array(
        [near(c, (cx + dx, cy + dy)) for dx, dy in ((-20, 0), (0, 20), (20, 0), (0, -20))]
    )
    loop = plan_route(c, four)
    assert_route_is_walkable(site, c, loop, four)
    assert shapely.Polygon(loop.polyline).contains(Point(cx, cy))


def test_route_is_the_exact_tour_of_the_walking_distances(block: tuple[Site, Candidates]) -> None:
    site, c = block
    pts = sample(c, 7, seed=1)
    wd = walking_distances(c, pts)
    for closed in (True, False):
        route = plan_route(c, pts, closed=closed)
        perms = np.array(list(itertools.permutations(range(7))))
        m = wd.matrix
        lengths = m[perms[:, :-1], perms[:, 1:]].sum(axis=1)
        if closed:
            lengths = lengths + m[perms[:, -1], perms[:, 0]]
        assert route.length_m == pytest.approx(lengths.min(), abs=1e-6)
        assert_route_is_walkable(site, c, route, pts)


def test_open_versus_closed(block: tuple[Site, Candidates]) -> None:
    site, c = block
    pts = sample(c, 9, seed=2)
    loop = plan_route(c, pts, closed=True)
    path = plan_route(c, pts, closed=False)
    assert loop.closed and not path.closed
    assert path.length_m <= loop.length_m - loop.leg_length_m.max() + 1e-6
    assert np.allclose(loop.polyline[0], loop.polyline[-1])
    assert not np.allclose(path.polyline[0], path.polyline[-1])
    for r in (loop, path):
        assert sorted(r.order.tolist()) == list(range(9))
        assert_route_is_walkable(site, c, r, pts)


def test_fixed_start_and_end(block: tuple[Site, Candidates]) -> None:
    site, c = block
    pts = sample(c, 8, seed=3)
    free = plan_route(c, pts, closed=False)
    for s in (0, 5):
        loop = plan_route(c, pts, closed=True, start=s)
        assert loop.order[0] == s
        path = plan_route(c, pts, closed=False, start=s)
        assert path.order[0] == s and path.length_m >= free.length_m - 1e-9
        assert_route_is_walkable(site, c, path, pts)
    both = plan_route(c, pts, closed=False, start=2, end=6)
    assert both.order[0] == 2 and both.order[-1] == 6
    with pytest.raises(ParameterError, match="closed route ends where it starts"):
        plan_route(c, pts, closed=True, start=2, end=6)
    with pytest.raises(ParameterError, match="standpoint index"):
        plan_route(c, pts, start=8)


def test_unreachable_standpoint_is_named(block: tuple[Site, Candidates]) -> None:
    site, c = block
    pocket = c.xy[~c.reachable][0]
    pts = np.vstack([sample(c, 4, seed=4), pocket])
    with pytest.raises(UnreachableError, match=rf"4 at \({pocket[0]:.2f}, {pocket[1]:.2f}\)"):
        plan_route(c, pts)
    routes = plan_route(c, pts, split_unreachable=True)
    assert isinstance(routes, list) and len(routes) == 2
    assert sorted(routes[0].order.tolist()) == [0, 1, 2, 3]
    assert routes[1].order.tolist() == [4] and routes[1].length_m == 0.0
    assert_route_is_walkable(site, c, routes[0], pts)
    # a start in the pocket: the others are the unreachable ones
    with pytest.raises(UnreachableError, match=r"4 standpoint\(s\) cannot be reached"):
        plan_route(c, pts, start=4)


def test_to_json_is_the_spec_route_object(block: tuple[Site, Candidates]) -> None:
    _, c = block
    pts = sample(c, 5, seed=5)
    route = plan_route(c, pts, closed=True)
    data = json.loads(json.dumps(route.to_json()))
    assert {"order", "closed", "length_m", "polyline"} <= set(data)
    assert data["closed"] is True and sorted(data["order"]) == list(range(5))
    poly = np.array(data["polyline"])
    assert poly.shape[1] == 2
    assert data["length_m"] == pytest.approx(polyline_length(poly), abs=0.01)
    assert data["status"] == "optimal" and data["gap"] == 0.0
    ids = [10, 11, 12, 13, 14]
    assert route.to_json(ids)["order"] == [ids[i] for i in route.order]


def test_single_standpoint() -> None:
    site = load_site(SAMPLES / "square.geojson")
    c = build_candidates(site, PlanParameters())
    p = c.xy[c.reachable][:1]
    for closed in (True, False):
        r = plan_route(c, p, closed=closed)
        assert r.order.tolist() == [0] and r.length_m == 0.0 and r.status == "optimal"


def test_resolve_endpoint() -> None:
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]])
    assert resolve_endpoint(None, pts) is None
    assert resolve_endpoint("2", pts) == 2
    assert resolve_endpoint("7", pts, ids=[5, 7, 9]) == 1
    assert resolve_endpoint("18,4", pts) == 2
    assert resolve_endpoint(" 9.0 , 1 ", pts) == 1
    with pytest.raises(ParameterError, match="no standpoint with id 3"):
        resolve_endpoint("3", pts)
    with pytest.raises(ParameterError, match="Cannot read"):
        resolve_endpoint("north", pts)
    with pytest.raises(ParameterError, match="Cannot read"):
        resolve_endpoint("1,2,3", pts)
