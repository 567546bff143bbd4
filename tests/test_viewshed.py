"""Tests of planner.coverage.viewshed: the display visibility polygon of a standpoint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import box

from planner.coverage.viewshed import occluder_index, viewshed, viewsheds
from planner.errors import ParameterError
from planner.site.model import load_site, site_from_metric


@pytest.fixture(scope="module")
def square_site():
    # one 20 m x 20 m building at the origin of a UTM zone, plus a 2 m x 2 m pillar
    return site_from_metric(
        [box(0, 0, 20, 20)], obstacles=[box(30, 9, 32, 11)], boundary=box(-60, -60, 80, 80)
    )


def _brute_visible(site, p, pts, rmin, rmax):
    """Reference: sample points are visible when the segment p->q crosses no occluder."""
    d = np.hypot(*(pts - p).T)
    lines = shapely.linestrings(np.stack([np.broadcast_to(p, pts.shape), pts], axis=1))
    edges = shapely.boundary(site.blocked())
    blocked = shapely.intersects(lines, edges) | shapely.contains_xy(
        site.blocked(), pts[:, 0], pts[:, 1]
    )
    return (d >= rmin) & (d <= rmax) & ~blocked


def test_open_field_is_the_range_annulus(square_site):
    p = np.array([-50.0, -50.0])  # 30+ m from every occluder: sees the full disk of 20 m
    v = viewshed(square_site, p, max_range_m=20.0, min_range_m=2.0)
    expected = math.pi * (20.0**2 - 2.0**2)
    assert v.area == pytest.approx(expected, rel=2e-3)
    assert not v.contains(shapely.Point(p))  # the min-range hole
    assert v.contains(shapely.Point(p + [3.0, 0.0]))


def test_shadow_of_the_building_matches_ray_sampling(square_site):
    p = np.array([-10.0, 10.0])  # west of the building, facing its west wall
    v = viewshed(square_site, p, max_range_m=50.0, min_range_m=1.0)
    rng = np.random.default_rng(1)
    pts = p + rng.uniform(-50, 50, size=(6000, 2))
    ref = _brute_visible(square_site, p, pts, 1.0, 50.0)
    got = shapely.contains_xy(v, pts[:, 0], pts[:, 1])
    # disagreement only within the 1-degree chords of the range circle (and on edges)
    assert (ref != got).mean() < 2e-3
    # the point right behind the building is hidden, the west wall's foot is visible
    assert not v.contains(shapely.Point(25.0, 10.0))
    assert v.contains(shapely.Point(-0.5, 10.0))


def test_shadow_edges_are_exact_at_building_corners(square_site):
    # From (-10, 10), the shadow behind the building starts at the corners (0, 0) and (0, 20):
    # points just outside the corner ray are visible, just inside are hidden.
    p = np.array([-10.0, 10.0])
    v = viewshed(square_site, p, max_range_m=50.0)
    corner = np.array([0.0, 20.0])
    u = (corner - p) / np.linalg.norm(corner - p)
    n = np.array([-u[1], u[0]])  # left of the ray = away from the building
    far = corner + u * 15.0
    assert v.contains(shapely.Point(far + n * 0.01))
    assert not v.contains(shapely.Point(far - n * 0.01))


def test_pillar_casts_a_shadow_and_restricted_areas_do_not(square_site):
    site = site_from_metric(
        [box(0, 0, 20, 20)],
        obstacles=[box(30, 9, 32, 11)],
        restricted=[box(40, -10, 50, 0)],
        boundary=box(-60, -60, 80, 80),
    )
    p = np.array([25.0, 10.0])
    v = viewshed(site, p, max_range_m=40.0)
    assert not v.contains(shapely.Point(40.0, 10.0))  # behind the pillar
    assert v.contains(shapely.Point(45.0, -5.0))  # inside the restricted area: still seen


def test_viewer_inside_a_building_sees_nothing(square_site):
    assert viewshed(square_site, (10.0, 10.0), max_range_m=50.0).is_empty


def test_viewer_on_a_wall_gives_a_valid_polygon(square_site):
    # standing on the west wall: the half-plane west of it is seen, the building is not
    v = viewshed(square_site, (0.0, 10.0), max_range_m=30.0)
    assert v.is_valid
    assert v.area == pytest.approx(math.pi * 30.0**2 / 2, rel=3e-3)
    assert v.contains(shapely.Point(-5.0, 10.0))
    assert not v.contains(shapely.Point(5.0, 10.0))
    # and on a corner: three quarters of the disk
    v = viewshed(square_site, (0.0, 0.0), max_range_m=10.0)
    assert v.area == pytest.approx(math.pi * 10.0**2 * 0.75, rel=3e-3)


def test_viewsheds_and_index_agree(square_site):
    idx = occluder_index(square_site)
    pts = np.array([[-10.0, 5.0], [40.0, 40.0], [10.0, -5.0]])
    many = viewsheds(square_site, pts, max_range_m=30.0, min_range_m=1.0, index=idx)
    for q, v in zip(pts, many, strict=True):
        w = viewshed(square_site, q, max_range_m=30.0, min_range_m=1.0)
        assert v.symmetric_difference(w).area < 1e-6


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_range_m": 0.0},
        {"max_range_m": 10.0, "min_range_m": 10.0},
        {"max_range_m": 10.0, "min_range_m": -1.0},
        {"max_range_m": 10.0, "arc_step_deg": 0.0},
        {"max_range_m": float("nan")},
    ],
)
def test_bad_parameters_raise(square_site, kwargs):
    with pytest.raises(ParameterError):
        viewshed(square_site, (-10.0, 0.0), **kwargs)


def test_bad_point_raises(square_site):
    with pytest.raises(ParameterError, match="one finite"):
        viewshed(square_site, (np.nan, 0.0), max_range_m=10.0)


@settings(max_examples=25, deadline=None)
@given(
    x=st.floats(-40, 60),
    y=st.floats(-40, 60),
    rmax=st.floats(5, 60),
)
def test_random_viewers_agree_with_ray_sampling(square_site, x, y, rmax):
    p = np.array([x, y])
    # the sampling reference counts a touch at the viewer as a block: keep off the edges
    assume(shapely.distance(shapely.boundary(square_site.blocked()), shapely.Point(p)) > 1e-3)
    v = viewshed(square_site, p, max_range_m=rmax, min_range_m=1.0)
    rng = np.random.default_rng(0)
    pts = p + rng.uniform(-rmax, rmax, size=(1500, 2))
    ref = _brute_visible(square_site, p, pts, 1.0, rmax)
    got = shapely.contains_xy(v, pts[:, 0], pts[:, 1]) if not v.is_empty else np.zeros(len(pts))
    assert (ref != got).mean() < 5e-3


def test_campus_sample(samples):
    site = load_site(samples / "campus.geojson")
    idx = occluder_index(site)
    c = site.boundary.centroid
    v = viewshed(site, (c.x, c.y), max_range_m=50.0, min_range_m=1.0, index=idx)
    assert v.is_valid
    assert 0 < v.area < math.pi * 50.0**2
