"""Reachability on the continuous free space, the closed clearance, the free walk model.

Hand-made sites in UTM-sized coordinates (the grid is anchored at multiples of the step, so the
origins below are multiples of it): a 2.6 m street at 30 degrees, a closed courtyard, a street
exactly 2.0 m wide, a fenced yard with a 1.9 m / 2.1 m gate, a 4 m passage whose only candidate
rows lie exactly at the clearance, and a diagonal street for the route.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from shapely import affinity
from shapely.geometry import box

from planner.coverage.grid import CLEARANCE_TOL_M, build_candidates
from planner.coverage.pieces import build_coverage
from planner.coverage.reference import shortest_walks
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.route.route import plan_route
from planner.route.walking import walking_distances
from planner.site.model import site_from_metric

X0, Y0 = 450_000.0, 5_550_000.0  # multiples of 1.5 and of 2.0
PARAMS = PlanParameters(connectivity=False)


def shifted(g):
    return affinity.translate(g, X0, Y0)


def grid_components(c) -> np.ndarray:
    """Components of the octilinear grid graph (the old reachability rule)."""
    n = len(c)
    adj = sp.coo_matrix((np.ones(len(c.edges)), (c.edges[:, 0], c.edges[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)[1]


def street_site(width: float, angle_deg: float = 30.0):
    """Two 60 m x 20 m blocks with a street of ``width`` between them, rotated."""
    a = box(0, 0, 60, 20)
    b = box(0, 20 + width, 60, 40 + width)
    rot = [affinity.rotate(g, angle_deg, origin=(30, 20)) for g in (a, b)]
    boundary = affinity.rotate(box(-15, -15, 75, 55 + width), angle_deg, origin=(30, 20))
    return site_from_metric([shifted(g) for g in rot], boundary=shifted(boundary)), angle_deg


def in_street(xy: np.ndarray, width: float, angle_deg: float) -> np.ndarray:
    """Points inside the (rotated) street between x = 5 and 55, in the block frame."""
    local = shapely.points(xy - [X0, Y0])
    local = affinity.rotate(shapely.multipoints(xy - [X0, Y0]), -angle_deg, origin=(30, 20))
    p = np.asarray([q.coords[0] for q in local.geoms]).reshape(-1, 2)
    return (p[:, 0] > 5) & (p[:, 0] < 55) & (p[:, 1] > 20) & (p[:, 1] < 20 + width)


def test_narrow_diagonal_street_is_reachable_end_to_end_and_both_facades_covered():
    site, ang = street_site(2.6)
    c = build_candidates(site, PARAMS)
    street = in_street(c.xy, 2.6, ang)
    assert street.sum() >= 10
    assert c.reachable[street].all()
    # the old rule (8-neighbour grid components) breaks this street into pockets
    comp = grid_components(c)
    main = np.argmax(np.bincount(comp[c.reachable]))
    assert (comp[street] != main).sum() > 0
    res = make_plan(site, PARAMS, route=False)
    cov = res.plan["coverage"]
    assert cov["unreachable_length_m"] == 0.0
    assert cov["uncovered"] == []
    # both 60 m facades along the street are observable (minus the 1 m corners' shadows)
    walls = site.walls
    mid = (walls.start + walls.end) / 2
    facade = in_street(mid + walls.normal * 0.5, 2.6, ang) & (walls.length > 50)
    assert facade.sum() == 2
    ev = res.evaluation
    assert ev.observable_length_m > ev.wall_length_m - 20.0


def test_closed_courtyard_stays_unreachable():
    ring = shifted(box(0, 0, 30, 30).difference(box(10, 10, 20, 20)))
    site = site_from_metric([ring], boundary=shifted(box(-15, -15, 45, 45)))
    c = build_candidates(site, PARAMS)
    court = shapely.contains_xy(shifted(box(10, 10, 20, 20)), c.xy[:, 0], c.xy[:, 1])
    assert court.sum() > 10 and not c.reachable[court].any()
    assert c.reachable[~court].all()
    cov = build_coverage(site, PARAMS, c)
    assert cov.unreachable_length_m == pytest.approx(40.0, abs=0.5)  # the 4 courtyard walls


def test_street_exactly_two_clearances_wide_is_not_walkable():
    # centre line y = 21 is a grid row: its points are exactly 1 m from both blocks
    a, b = shifted(box(0, 0, 60, 20)), shifted(box(0, 22, 60, 42))
    site = site_from_metric([a, b], boundary=shifted(box(-15, -15, 75, 57)))
    c = build_candidates(site, PARAMS)
    x, y = c.xy[:, 0] - X0, c.xy[:, 1] - Y0
    line = (np.abs(y - 21) < 1e-6) & (x > 5) & (x < 55)
    assert line.sum() > 20  # the closed clearance keeps them as candidates ...
    assert not c.reachable[line].any()  # ... but zero walkable width joins them to nothing
    assert (c.component[line] == -1).all()
    wd = walking_distances(c, np.array([[X0 - 5.0, Y0 + 21.0], [X0 + 65.0, Y0 + 21.0]]))
    # not 70 m through the street: around a block, 2 * hypot(4, 22) + 62 m less the rounding
    assert wd.matrix[0, 1] > 105.0


@pytest.mark.parametrize(("gate", "reachable"), [(1.9, False), (2.1, True)])
def test_fenced_yard_gate_width_decides(gate: float, reachable: bool):
    house = shifted(box(0, 0, 30, 10))
    t = 0.2  # fence thickness; yard 30 x 20 behind the house, gate centred in the far side
    g0, g1 = 15 - gate / 2, 15 + gate / 2
    fence = [box(-t, 10, 0, 30), box(30, 10, 30 + t, 30), box(-t, 30, g0, 30 + t),
             box(g1, 30, 30 + t, 30 + t)]  # fmt: skip
    site = site_from_metric(
        [house], obstacles=[shifted(f) for f in fence], boundary=shifted(box(-15, -15, 45, 45))
    )
    c = build_candidates(site, PARAMS)
    yard = shapely.contains_xy(shifted(box(1, 11, 29, 29)), c.xy[:, 0], c.xy[:, 1])
    assert yard.sum() > 50
    assert c.reachable[yard].all() == reachable and c.reachable[yard].any() == reachable
    inside, outside = c.xy[yard][0], np.array([X0 + 15.0, Y0 + 40.0])
    wd = walking_distances(c, np.array([inside, outside]))
    assert np.isfinite(wd.matrix[0, 1]) == reachable
    if reachable:  # the walk squeezes through the 0.1 m opening, keeping 1 m from the posts
        path = shapely.LineString(wd.path(0, 1))
        posts = shapely.union_all([shifted(f) for f in fence])
        assert shapely.distance(path, posts) >= 1.0 - 2e-3


def passage_site():
    """A 4 m passage (y in [1, 5]) between two blocks; grid step 2: rows y = 2 and y = 4 lie
    exactly 1 m from a block. The boundary (y <= 4.5) makes only the lower facade a target."""
    lower, upper = shifted(box(-20, -20, 80, 1)), shifted(box(-20, 5, 80, 25))
    return site_from_metric([lower, upper], boundary=shifted(box(0, -5, 60, 4.5)))


def test_four_metre_passage_keeps_the_rows_at_the_clearance_and_the_hand_optimum():
    site = passage_site()
    params = PARAMS.replace(grid_step_m=2.0)
    c = build_candidates(site, params)
    d = shapely.distance(site.blocked(), shapely.points(c.xy))
    # every candidate lies exactly at the clearance (rows y = 2 and y = 4, x = 2, 4, ..., 58;
    # x = 0 and 60 lie on the boundary line, which is not inside)
    assert len(c) == 58 and np.all(np.abs(d - 1.0) <= CLEARANCE_TOL_M) and c.reachable.all()
    assert sorted(set(np.round(c.xy[:, 1] - Y0, 6))) == [2.0, 4.0]
    # Hand optimum. A standpoint at distance d from the facade scans |t - x| <= d tan 70 deg:
    # 8.2424 m from row y = 4 (d = 3), 2.7475 m from row y = 2 (d = 1). So each standpoint
    # scans at most 16.485 m of the 60 m facade: at least ceil(60 / 16.485) = 4. Four suffice:
    # x = 8, 24, 40, 56 on row y = 4 scan [-0.24, 16.24], [15.76, 32.24], [31.76, 48.24],
    # [47.76, 64.24] (no candidate x <= 8.24 is further right than 8, and so on).
    res = make_plan(site, params, route=False)
    assert res.plan["solver"]["status"] == "optimal"
    assert len(res.plan["standpoints"]) == 4
    assert res.plan["coverage"]["uncovered"] == []
    hand = np.array([[X0 + x, Y0 + 4.0] for x in (8.0, 24.0, 40.0, 56.0)])
    from planner.plan.evaluate import evaluate_standpoints

    ev = evaluate_standpoints(site, params, res.prepared.coverage, hand)
    assert ev.uncovered_length_m == 0.0 and ev.sliver_count == 0
    assert ev.observable_length_m == pytest.approx(60.0, abs=1e-3)


def test_diagonal_street_route_free_is_shorter_than_grid_and_near_exact():
    site, ang = street_site(6.0, angle_deg=27.0)
    c = build_candidates(site, PlanParameters())
    street = np.flatnonzero(in_street(c.xy, 6.0, ang) & c.reachable)
    local = affinity.rotate(shapely.multipoints(c.xy[street] - [X0, Y0]), -ang, origin=(30, 20))
    lx = np.array([p.x for p in local.geoms])
    ends = c.xy[street[[np.argmin(lx), np.argmax(lx)]]]
    free = plan_route(c, ends, walk_model="free")
    grid = plan_route(c, ends, walk_model="grid")
    exact = 2 * shortest_walks(c.free, ends)[0, 1]
    assert free.length_m < grid.length_m
    assert free.length_m <= exact * 1.01 and free.length_m >= exact - 1e-6
    assert grid.length_m > exact * 1.02  # octilinear moves zig-zag along a 27 degree street
    line = shapely.LineString(free.polyline)
    assert not line.intersects(shapely.buffer(site.blocked(), 1.0 - 0.01))
    assert shapely.buffer(site.boundary, 0.01).covers(line)


# --- property test: reachability equals "same free-space part" (shapely) -------------------

STEP = 0.731  # random sites on a 0.731 m lattice: gaps are never exactly 2 * clearance


@st.composite
def random_site(draw):
    """Random boxes plus 1-2 yards: a ring block with a gate of 1-5 lattice steps (0.73 to
    3.66 m, so the gate is closed or open at 1 m clearance) - pockets and narrow passages."""
    boxes = []
    for _ in range(draw(st.integers(1, 5))):
        x, y = draw(st.integers(0, 50)), draw(st.integers(0, 50))
        w, h = draw(st.integers(3, 20)), draw(st.integers(3, 20))
        boxes.append(box(x * STEP, y * STEP, (x + w) * STEP, (y + h) * STEP))
    for _ in range(draw(st.integers(1, 2))):
        x, y = draw(st.integers(0, 30)), draw(st.integers(0, 30))
        w, h = draw(st.integers(12, 28)), draw(st.integers(12, 28))
        t = draw(st.integers(2, 5))  # wall thickness, lattice steps
        gate = draw(st.integers(1, 5))
        g0 = x + w // 2
        ring = box(x, y, x + w, y + h).difference(box(x + t, y + t, x + w - t, y + h - t))
        ring = ring.difference(box(g0, y - 1, g0 + gate, y + t + 1))  # gate in the south wall
        boxes.append(affinity.scale(ring, STEP, STEP, origin=(0, 0)))
    return boxes, []


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_site())
def test_reachable_iff_in_the_start_part_of_the_free_space(data):
    boxes, fences = data
    union = shapely.union_all(boxes)
    bparts = [p for p in shapely.get_parts(union)]
    boundary = shifted(box(-6, -6, 60 * STEP + 6, 60 * STEP + 6))
    site = site_from_metric([shifted(b) for b in bparts], obstacles=[shifted(f) for f in fences],
                            boundary=boundary)  # fmt: skip
    c = build_candidates(site, PlanParameters(grid_step_m=1.5))
    # independent free space: shapely, from the site's raw polygons
    raw = shapely.union_all([*site.buildings, *site.obstacles])
    free = shapely.difference(boundary, shapely.buffer(raw, 1.0, quad_segs=16))
    parts = [p for p in shapely.get_parts(free) if p.area > 0]
    start = c.xy[np.flatnonzero(c.reachable)[0]]
    home = [p for p in parts if shapely.dwithin(p, shapely.Point(start), 1e-3)]
    assert home, "the start candidate lies in no free-space part"
    same = shapely.dwithin(shapely.union_all(home), shapely.points(c.xy), 1e-3)
    assert np.array_equal(c.reachable, same)
    # and every reachable candidate is joined to the start by a walk (brute-force shortest
    # path in the free polygon), every other one is not
    rng = np.random.default_rng(0)
    pick = rng.choice(len(c), min(len(c), 8), replace=False)
    d = shortest_walks(free, np.vstack([start, c.xy[pick]]))[0, 1:]
    assert np.array_equal(np.isfinite(d), c.reachable[pick])


def test_grid_walk_model_names_the_cut_off_street_and_free_joins_it():
    from planner.errors import UnreachableError

    site, ang = street_site(2.6)
    c = build_candidates(site, PARAMS)
    comp = grid_components(c)
    main = np.argmax(np.bincount(comp[c.reachable]))
    cut = np.flatnonzero(in_street(c.xy, 2.6, ang) & (comp != main))[0]
    pts = np.vstack([c.xy[np.flatnonzero(comp == main)[0]], c.xy[cut]])
    with pytest.raises(UnreachableError, match="walk_model 'free'"):
        plan_route(c, pts, walk_model="grid")
    route = plan_route(c, pts)  # free (default)
    assert np.isfinite(route.length_m) and route.length_m > 0
