"""planner.plan.links: every link of a plan rated by the geometry of its shared walls."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from planner.errors import InputFileError
from planner.params import PlanParameters
from planner.pipeline import prepare
from planner.plan.evaluate import evaluate_standpoints, plan_summary
from planner.plan.links import rigid_groups
from planner.plan.model import Plan
from planner.plan.planfile import plan_dict
from planner.site.model import site_from_metric


def _lens_m2(r: float, d: float) -> float:
    return 2 * r * r * math.acos(d / (2 * r)) - 0.5 * d * math.sqrt(4 * r * r - d * d)


@pytest.fixture(scope="module")
def facade():  # type: ignore[no-untyped-def]
    """A 40 m x 10 m box; standpoints (10, -15) and (30, -15) in front of its south facade.

    By hand: each sees only the south wall (the others face away), all 40 m of it (incidence
    atan(30 / 15) = 63.4 deg <= 70, range 33.5 m <= 50), so they share 40 m of one straight
    facade: lambda_t = 0 (eq. (4); the slide is east-west, bearing 90 deg), lambda_r =
    l^3 / 12 / R^2 = 40^3 / 12 / 25^2 = 8.53 m (eq. (6)), and the ground both see is the lens
    of two discs of r_out = 17.145 m whose centres are 20 m apart, 278.8 m^2 (south of the
    building, nothing occludes it).
    """
    site = site_from_metric([box(0, 0, 40, 10)], boundary=box(-30, -40, 70, 40))
    params = PlanParameters(min_overlap_m=20.0)
    xy = np.array([[10.0, -15.0], [30.0, -15.0]])
    return site, params, xy, evaluate_standpoints(site, params, prepare(site, params).coverage, xy)


def test_one_straight_facade_is_predicted_to_slide_along_it(facade) -> None:  # type: ignore[no-untyped-def]
    _, _, _, ev = facade
    assert ev.edges.tolist() == [[0, 1]] and ev.overlap_m[0, 1] == pytest.approx(40.0, abs=1e-6)
    lg = ev.links
    assert lg is not None
    assert lg.constraint_m[0] == pytest.approx(0.0, abs=1e-6)
    assert lg.rotation_m[0] == pytest.approx(40**3 / 12 / 25**2, rel=1e-6)
    assert lg.ground_m2[0] == pytest.approx(_lens_m2(17.145078, 20.0), abs=3.0)  # 0.5 m cells
    assert lg.slide_bearing_deg[0] == pytest.approx(90.0, abs=1e-6)
    assert lg.pose_fixed.tolist() == [False] and lg.n_sliding == 1
    assert [g.tolist() for g in lg.rigid_groups] == [[0], [1]]
    text = ev.summary("EPSG:32632")
    assert "1 of 1 links predicted to slide; 2 rigid groups" in text
    assert "0–1: walls facing one way (0.0 m across); slides along bearing 90°" in text
    assert "heading" not in text and "shared ground" not in text.split("0–1:")[1].split("\n")[0]
    assert "--registrability geometry" in text


def test_perpendicular_walls_far_apart_fail_only_on_the_ground() -> None:
    """The L-shaped building of test_registrability's ground test: (55, 20) and (20, 55) share
    14.3 m of each inner wall (lambda_t = 14.3 m, lambda_r = 0.775 m) but stand 49.5 m apart,
    beyond 2 r_out = 34.3 m: no shared ground. With min_constraint_m 0.5 the link slides only
    for want of ground; with min_ground_m2 0 it fixes the pose, and the two are one group."""
    site = site_from_metric(
        [box(0, 0, 60, 10).union(box(0, 0, 10, 60))], boundary=box(-5, -5, 70, 70)
    )
    xy = np.array([[55.0, 20.0], [20.0, 55.0]])
    params = PlanParameters(min_overlap_m=20.0, min_constraint_m=0.5)
    cov = prepare(site, params).coverage
    lg = evaluate_standpoints(site, params, cov, xy).links
    assert lg is not None
    assert lg.constraint_m[0] == pytest.approx(20 + 21.794 - 27.5, abs=0.05)
    assert lg.ground_m2.tolist() == [0.0] and lg.pose_fixed.tolist() == [False]
    lines = evaluate_standpoints(site, params, cov, xy).summary("local")
    assert "0–1: 0 m² shared ground" in lines and "bearing" not in lines
    free = params.replace(min_ground_m2=0.0)
    lg0 = evaluate_standpoints(site, free, cov, xy).links
    assert lg0 is not None and lg0.pose_fixed.tolist() == [True]
    assert [g.tolist() for g in lg0.rigid_groups] == [[0, 1]]
    assert "all 1 links fix the pose" in evaluate_standpoints(site, free, cov, xy).summary("x")
    # Under geometry the re-check keeps exactly the pose-fixing links.
    geo = free.replace(registrability="geometry")
    ev = evaluate_standpoints(site, geo, cov, xy)
    assert ev.edges.tolist() == [[0, 1]] and ev.links is not None and ev.links.pose_fixed.all()


def test_rigid_groups_by_hand() -> None:
    edges = np.array([[0, 1], [1, 2], [3, 4], [2, 3]])
    fixed = np.array([True, True, True, False])
    assert [g.tolist() for g in rigid_groups(6, edges, fixed)] == [[0, 1, 2], [3, 4], [5]]
    assert rigid_groups(0, edges[:0], fixed[:0]) == ()


def test_plan_carries_the_link_geometry_losslessly(facade) -> None:  # type: ignore[no-untyped-def]
    site, params, _, ev = facade
    doc = plan_dict(site, params, ev, solver={"status": "optimal", "objective": 2, "bound": 2.0})
    edge = doc["overlap_edges"][0]
    assert edge["pose_fixed"] is False and edge["constraint_m"] == 0.0
    assert edge["slide_bearing_deg"] == 90.0 and edge["rotation_m"] == 8.53
    assert doc["network"]["rigid_groups"] == [[0], [1]]
    plan = Plan.from_dict(doc)
    assert plan.links is not None and plan.links.pose_fixed.tolist() == [False]
    assert plan.links.ground_m2[0] == edge["ground_m2"]
    assert plan.network is not None and plan.network.rigid_groups is not None
    assert plan.to_dict() == doc
    assert "slides along bearing 90°" in plan_summary(plan)
    bad = {**doc, "overlap_edges": [{**edge, "pose_fixed": "no"}]}
    with pytest.raises(InputFileError, match=r"overlap_edges\[0\]\.pose_fixed"):
        Plan.from_dict(bad)
    with pytest.raises(InputFileError, match=r"overlap_edges\[0\]\.constraint_m"):
        Plan.from_dict({**doc, "overlap_edges": [{**edge, "constraint_m": "x"}]})
    with pytest.raises(InputFileError, match=r"network\.rigid_groups"):
        Plan.from_dict({**doc, "network": {**doc["network"], "rigid_groups": [[0.5]]}})
    # A plan written before the geometry fields: no links, the summary does not invent them.
    old = {**doc, "overlap_edges": [{"a": 0, "b": 1, "overlap_m": 40.0}]}
    assert Plan.from_dict(old).links is None
    assert "link geometry" not in plan_summary(Plan.from_dict(old))
