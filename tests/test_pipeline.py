"""`planner plan` end to end: the plan format contract, pins, forbidden areas, infeasibility."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from conftest import SAMPLES

from planner.cli.main import main
from planner.errors import ParameterError
from planner.params import PlanParameters
from planner.pipeline import make_plan, prepare
from planner.site.model import load_site

SPEC_KEYS = {"format", "crs", "parameters", "standpoints", "overlap_edges", "route", "coverage",
             "solver", "timings_s"}  # fmt: skip
COVERAGE_KEYS = {"wall_length_m", "unobservable_length_m", "unreachable_length_m",
                 "covered_length_m", "uncovered"}  # fmt: skip


@pytest.fixture(scope="module")
def square():
    return load_site(SAMPLES / "square.geojson")


def test_plan_json_follows_the_contract(tmp_path, capsys):
    out = tmp_path / "plan.json"
    rc = main(["plan", str(SAMPLES / "square.geojson"), "--min-overlap-m", "10",
               "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0
    summary = capsys.readouterr().out
    assert "3 standpoints (optimal" in summary
    plan = json.loads(out.read_text())
    assert set(plan) >= SPEC_KEYS
    assert set(plan["coverage"]) >= COVERAGE_KEYS
    assert plan["format"] == "scanplan.plan/1" and plan["crs"] == "EPSG:32632"
    assert plan["parameters"]["min_overlap_m"] == 10.0 and plan["parameters"]["connectivity"]
    assert {"id", "x", "y", "lon", "lat"} <= set(plan["standpoints"][0])
    assert plan["solver"]["status"] == "optimal" and plan["solver"]["objective"] == 3
    assert plan["solver"]["bound"] == pytest.approx(3.0) and plan["solver"]["gap"] == 0
    assert plan["coverage"]["uncovered"] == []
    # overlap edges connect all standpoints and each has >= min_overlap_m
    assert len(plan["overlap_edges"]) >= 2
    assert all(e["overlap_m"] >= 10.0 for e in plan["overlap_edges"])
    r = plan["route"]
    assert r["closed"] is True and sorted(r["order"]) == [0, 1, 2]
    assert r["polyline"][0] == r["polyline"][-1]
    assert r["length_m"] == pytest.approx(shapely.LineString(r["polyline"]).length, abs=0.01)
    assert set(plan["timings_s"]) >= {"visibility", "network", "route"}


def test_plan_json_stdout(capsys):
    rc = main(["plan", str(SAMPLES / "square.geojson"), "--no-connectivity", "--json"])
    assert rc == 0
    plan = json.loads(capsys.readouterr().out)
    assert len(plan["standpoints"]) == 2
    assert plan["parameters"]["connectivity"] is False


def test_infeasible_connectivity_is_explained(tmp_path, capsys):
    out = tmp_path / "plan.json"
    # --min-gap-m 0: every piece is a target, so each unlinked group is one whole 40 m corner
    rc = main(["plan", str(SAMPLES / "square.geojson"), "--min-overlap-m", "25",
               "--min-gap-m", "0", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 3
    text = capsys.readouterr().out
    assert "INFEASIBLE" in text and "20" in text
    plan = json.loads(out.read_text())
    assert plan["solver"]["status"] == "infeasible"
    assert plan["standpoints"] == [] and plan["route"] is None
    assert plan["solver"]["max_connectable_overlap_m"] == pytest.approx(20.0, abs=0.02)
    groups = plan["solver"]["unlinked_wall_groups"]
    assert len(groups) == 4 and all(g["length_m"] == pytest.approx(40.0, abs=0.02) for g in groups)


def test_pins_are_kept_and_forbidden_areas_avoided(square):
    params = PlanParameters(connectivity=False)
    centre = np.array(square.walls.start.mean(axis=0))
    pin = centre + np.array([0.3, -17.2])  # off the grid, in front of the south wall
    res = make_plan(square, params, pins_xy=pin[None], route=False)
    xy = np.array([[s["x"], s["y"]] for s in res.plan["standpoints"]])
    assert np.min(np.hypot(*(xy - pin).T)) < 1e-3
    assert res.plan["coverage"]["uncovered"] == []
    # forbid the west half: every standpoint is east of the centre, and the west wall (seen
    # only from the west) is reported as coverable only from the forbidden area
    forbid = shapely.box(centre[0] - 100, centre[1] - 100, centre[0], centre[1] + 100)
    res2 = make_plan(square, params, forbid=forbid, route=False)
    xy2 = np.array([[s["x"], s["y"]] for s in res2.plan["standpoints"]])
    assert (xy2[:, 0] > centre[0]).all()
    cov = res2.plan["coverage"]
    assert cov["forbidden_only_length_m"] == pytest.approx(20.0, abs=0.02)
    assert cov["covered_length_m"] == pytest.approx(60.0, abs=0.02)
    assert "forbidden" in res2.plan["solver"]["message"]


def test_bad_pins_and_limits(square):
    centre = np.array(square.walls.start.mean(axis=0))
    with pytest.raises(ParameterError, match=r"Pinned standpoint .* inside a building"):
        make_plan(square, PlanParameters(), pins_xy=centre[None])
    with pytest.raises(ParameterError, match="time_limit_s"):
        make_plan(square, PlanParameters(), time_limit_s=0)


def test_prepared_geometry_is_reused(square):
    prep = prepare(square, PlanParameters(connectivity=False))
    res = make_plan(square, PlanParameters(connectivity=False), prepared=prep, route=False)
    assert res.prepared is prep
    assert len(res.plan["standpoints"]) == 2


def test_one_standpoint_site_writes_valid_json(tmp_path):
    # only the south wall of a lone building lies inside the boundary: one standpoint suffices,
    # so the largest connectable overlap is unbounded and must not break the JSON
    from shapely.geometry import box

    from planner.plan.planfile import write_plan
    from planner.site.model import site_from_metric

    site = site_from_metric([box(0, 0, 20, 20)], boundary=box(1, -30, 19, 0.2))
    res = make_plan(site, PlanParameters(), route=False)
    assert res.plan["solver"]["status"] == "optimal"
    assert len(res.plan["standpoints"]) == 1
    if "max_connectable_overlap_m" in res.plan["solver"]:
        assert res.plan["solver"]["max_connectable_overlap_m"] is None
        assert res.plan["solver"]["single_standpoint_suffices"] is True
    write_plan(res.plan, tmp_path / "plan.json")
    assert json.loads((tmp_path / "plan.json").read_text())["standpoints"]


def test_released_coverage_gives_the_same_plan(square):
    params = PlanParameters(connectivity=False)
    kept = make_plan(square, params, route=False)
    slim = make_plan(square, params, route=False, lean=True)
    assert kept.prepared.coverage.has_matrices and not slim.prepared.coverage.has_matrices
    assert slim.plan["standpoints"] == kept.plan["standpoints"]
    assert slim.plan["coverage"] == kept.plan["coverage"]
    # a caller's own geometry is never released
    prep = prepare(square, params)
    res = make_plan(square, params, route=False, prepared=prep, lean=True)
    assert res.prepared is prep and prep.coverage.has_matrices
