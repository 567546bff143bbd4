"""Exact visibility: hand-worked answers and property tests against the brute-force reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import Polygon, box

from planner.coverage.reference import sampled_visibility
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.site.model import site_from_metric

PAPER = PlanParameters()


def intervals_on(vis, viewer: int, wall: int) -> list[tuple[float, float]]:
    w, t0, t1 = vis.of(viewer)
    return [(float(a), float(b)) for ww, a, b in zip(w, t0, t1, strict=True) if ww == wall]


def flat(intervals) -> list[float]:
    return [x for ab in intervals for x in ab]


def wall_index(site, start, end) -> int:
    s = np.asarray(start, float)
    e = np.asarray(end, float)
    d = np.hypot(*(site.walls.start - s).T) + np.hypot(*(site.walls.end - e).T)
    i = int(np.argmin(d))
    assert d[i] < 1e-6, "wall not found"
    return i


def test_incidence_cone_on_a_long_wall():
    # A 200 m long wall (bottom edge of a thin building); viewer 10 m in front at x = 100.
    site = site_from_metric([box(0, 0, 200, 5)])
    w = wall_index(site, (0, 0), (200, 0))
    d = 10.0
    vis = compute_visibility(site, np.array([[100.0, -d]]), PAPER)
    half = d * math.tan(math.radians(70))
    assert flat(intervals_on(vis, 0, w)) == pytest.approx(
        flat([(100 - half, 100 + half)]), abs=1e-5
    )


def test_range_clips_the_cone():
    site = site_from_metric([box(0, 0, 200, 5)])
    w = wall_index(site, (0, 0), (200, 0))
    params = PAPER.replace(max_range_m=20.0)
    vis = compute_visibility(site, np.array([[100.0, -10.0]]), params)
    half = math.sqrt(20.0**2 - 10.0**2)  # 17.32 < 10 tan 70 = 27.47
    assert flat(intervals_on(vis, 0, w)) == pytest.approx(
        flat([(100 - half, 100 + half)]), abs=1e-5
    )


def test_min_range_cuts_a_hole():
    site = site_from_metric([box(0, 0, 200, 5)])
    w = wall_index(site, (0, 0), (200, 0))
    params = PAPER.replace(min_range_m=3.0)
    vis = compute_visibility(site, np.array([[100.0, -2.0]]), params)
    half = 2.0 * math.tan(math.radians(70))
    hole = math.sqrt(9.0 - 4.0)
    expected = [(100 - half, 100 - hole), (100 + hole, 100 + half)]
    assert flat(intervals_on(vis, 0, w)) == pytest.approx(flat(expected), abs=1e-5)


def test_clipped_to_the_wall_and_back_side_unseen():
    site = site_from_metric([box(0, 0, 20, 20)])
    bottom = wall_index(site, (0, 0), (20, 0))
    top = wall_index(site, (20, 20), (0, 20))
    vis = compute_visibility(site, np.array([[10.0, -10.0]]), PAPER)
    assert flat(intervals_on(vis, 0, bottom)) == pytest.approx(flat([(0.0, 20.0)]))
    assert intervals_on(vis, 0, top) == []
    # a viewer diagonal to a corner sees exactly its two walls
    vis = compute_visibility(site, np.array([[-20.0, -20.0]]), PAPER)
    w, _, _ = vis.of(0)
    assert len(set(w.tolist())) == 2
    assert vis.scanned_length()[0] == pytest.approx(40.0)


def test_second_building_occludes_exactly_its_shadow():
    # Wall y = 0 of a long building; a 2 m wide occluder at y in [-6, -5], x in [99, 101];
    # viewer at (100, -10): shadow of the occluder's near edge (y = -6, 4 m from the viewer)
    # and far edge (y = -5) projected to y = 0 from the viewer.
    site = site_from_metric([box(0, 0, 200, 5), box(99, -6, 101, -5)])
    w = wall_index(site, (0, 0), (200, 0))
    vis = compute_visibility(site, np.array([[100.0, -10.0]]), PAPER)
    # the widest projection comes from the near corners (x = 99, 101 at y = -6): 1 * 10 / 4
    s = 1.0 * 10.0 / 4.0
    half = 10 * math.tan(math.radians(70))
    expected = [(100 - half, 100 - s), (100 + s, 100 + half)]
    assert flat(intervals_on(vis, 0, w)) == pytest.approx(flat(expected), abs=1e-5)


def test_courtyard_walls_only_from_inside():
    ring = box(0, 0, 40, 40).difference(box(10, 10, 30, 30))
    site = site_from_metric([ring])
    inner = [i for i in range(len(site.walls)) if site.walls.ring[i] != site.walls.ring[0]]
    assert len(inner) == 4
    vis = compute_visibility(site, np.array([[20.0, 20.0], [-10.0, 20.0], [20.0, 50.0]]), PAPER)
    w_in, _, _ = vis.of(0)
    assert set(w_in.tolist()) <= set(inner) and len(set(w_in.tolist())) == 4
    for outside in (1, 2):
        w_out, _, _ = vis.of(outside)
        assert not set(w_out.tolist()) & set(inner)


def test_shared_wall_of_touching_buildings_is_not_a_target():
    site = site_from_metric([box(0, 0, 10, 10), box(10, 0, 20, 10)])
    assert len(site.walls) == 4  # one 20 x 10 rectangle
    assert site.walls.length.sum() == pytest.approx(60.0)
    mid = 0.5 * (site.walls.start + site.walls.end)
    assert not np.any(np.isclose(mid[:, 0], 10.0) & np.isclose(mid[:, 1], 5.0))


# ---------------------------------------------------------------------------------------------
# Property test against dense ray sampling
# ---------------------------------------------------------------------------------------------


@st.composite
def random_scene(draw):
    n = draw(st.integers(2, 5))
    polys = []
    for _ in range(n):
        cx = draw(st.floats(-20, 20))
        cy = draw(st.floats(-20, 20))
        w = draw(st.floats(2, 15))
        h = draw(st.floats(2, 15))
        ang = draw(st.floats(0, 180))
        kind = draw(st.sampled_from(["box", "tri"]))
        if kind == "box":
            poly = box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        else:
            poly = Polygon([(cx, cy), (cx + w, cy), (cx + w / 3, cy + h)])
        polys.append(affinity.rotate(poly, ang, origin=(cx, cy)))
    obstacle = None
    if draw(st.booleans()):
        ox, oy = draw(st.floats(-20, 20)), draw(st.floats(-20, 20))
        obstacle = box(ox, oy, ox + 1.5, oy + 0.8)
    vx = draw(st.floats(-25, 25))
    vy = draw(st.floats(-25, 25))
    params = PlanParameters(
        min_range_m=draw(st.floats(0, 4)),
        max_range_m=draw(st.floats(15, 70)),
        max_incidence_deg=draw(st.floats(30, 85)),
    )
    return polys, obstacle, (vx, vy), params


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(random_scene())
def test_exact_intervals_match_dense_ray_sampling(scene):
    polys, obstacle, viewer, params = scene
    site = site_from_metric(polys, obstacles=[obstacle] if obstacle is not None else [])
    if shapely.distance(site.blocked(), shapely.Point(viewer)) < 0.05:
        return  # viewer inside or touching a building: not a standpoint
    vis = compute_visibility(site, np.array([viewer]), params)
    step = 0.005
    for w, t, ok in sampled_visibility(site, np.array(viewer), params, step_m=step):
        exact = np.zeros(len(t), bool)
        ends = []
        for a, b in intervals_on(vis, 0, w):
            exact |= (t >= a) & (t <= b)
            ends += [a, b]
        bad = np.flatnonzero(exact != ok)
        if len(bad) == 0:
            continue
        # every disagreement must lie within 1 cm of an exact interval end point
        ends = np.array(ends) if ends else np.array([np.inf])
        dist = np.min(np.abs(t[bad, None] - ends[None, :]), axis=1)
        assert dist.max() <= 0.01, (
            f"wall {w}: samples at t={t[bad][dist > 0.01][:5]} disagree "
            f"(exact={exact[bad][dist > 0.01][:5]})"
        )
