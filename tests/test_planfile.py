"""The typed plan (:class:`planner.plan.Plan`): lossless round trip, validation, immutability."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.errors import InputFileError
from planner.params import PlanParameters
from planner.pipeline import check, make_plan, prepare
from planner.plan import Plan, read_plan, write_plan
from planner.plan.export import export_plan, plan_to_csv, plan_to_geojson
from planner.plan.planfile import read_standpoints
from planner.rehearsal.registration import edges_from_plan, standpoints_from_plan
from planner.site.model import load_site

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_sites"
DATA_PLANS = sorted((ROOT / "tests" / "data").glob("campus_plan*.json"))
FAST = PlanParameters(grid_step_m=3.0, min_overlap_m=10.0)


def spec_example() -> dict[str, Any]:
    """The plan of ``shared/spec/plan-format.md`` (its segment placeholders made numbers)."""
    return {
        "format": "scanplan.plan/1",
        "crs": "EPSG:32632",
        "parameters": {"grid_step_m": 1.5, "min_range_m": 1.0, "max_range_m": 50.0,
                       "max_incidence_deg": 70.0, "min_overlap_m": 50.0, "clearance_m": 1.0,
                       "min_gap_m": 0.05, "walk_model": "free",
                       "connectivity": True, "closed_route": True},
        "standpoints": [{"id": 0, "x": 365175.95, "y": 5620428.37, "lon": 7.09, "lat": 50.72}],
        "overlap_edges": [],
        "route": {"order": [0], "closed": True, "length_m": 0.0,
                  "polyline": [[365175.95, 5620428.37]]},
        "coverage": {"wall_length_m": 812.4, "unobservable_length_m": 3.1,
                     "unreachable_length_m": 0.0, "covered_length_m": 809.3,
                     "uncovered": [[1.0, 2.0, 3.0, 4.0]],
                     "ignored_slivers": {"count": 2, "length_m": 0.031,
                                         "segments": [[1.0, 2.0, 1.0, 2.02]]}},
        "solver": {"status": "optimal", "objective": 8, "bound": 8.0, "gap": 0.0, "seconds": 1.2},
        "timings_s": {"visibility": 0.4, "network": 1.2, "route": 0.1},
    }  # fmt: skip


def with_lonlat(plan: dict[str, Any]) -> dict[str, Any]:
    """The spec example's lon/lat are rounded for show: put the true ones of its x, y."""
    from planner.site.crs import transformer

    out = copy.deepcopy(plan)
    for s in out["standpoints"]:
        s["lon"], s["lat"] = transformer(plan["crs"], "EPSG:4326").transform(s["x"], s["y"])
    return out


@pytest.fixture(scope="module")
def square_plans() -> dict[str, Any]:
    """Plans the planner writes for the square sample: connected with a route, infeasible,
    a checked set (status given)."""
    site = load_site(SAMPLES / "square.geojson")
    prep = prepare(site, FAST)
    ok = make_plan(site, FAST, prepared=prep, time_limit_s=20).plan
    bad = make_plan(site, FAST.replace(min_overlap_m=25.0), prepared=prep, time_limit_s=20).plan
    pts = np.array([[s["x"], s["y"]] for s in ok["standpoints"]])
    _, given = check(site, FAST, pts[:2], prepared=prep)
    ev, _ = check(site, FAST, pts, prepared=prep)
    return {"connected": ok, "infeasible": bad, "given": given, "ev": ev, "crs": site.crs}


def dumps(d: dict[str, Any]) -> str:
    return json.dumps(d, indent=1, allow_nan=False)


@pytest.mark.parametrize("path", DATA_PLANS, ids=lambda p: p.name)
def test_round_trip_of_committed_planner_output_is_byte_identical(path: Path) -> None:
    d = json.loads(path.read_text())
    plan = Plan.from_dict(d)
    assert plan.to_dict() == d
    assert dumps(plan.to_dict()) == dumps(d)  # same keys in the same order
    assert plan.n_standpoints == len(d["standpoints"]) and plan.route_layout in ("single", "null")


def test_round_trip_of_fresh_sample_plans(square_plans: dict[str, Any]) -> None:
    for name in ("connected", "infeasible", "given"):
        d = square_plans[name]
        plan = Plan.from_dict(d)
        assert dumps(plan.to_dict()) == dumps(d), name
    ok = Plan.from_dict(square_plans["connected"])
    assert ok.status == "optimal" and ok.n_standpoints == 3  # the square at 10 m: 3 (notebook 3)
    assert ok.parameters == FAST
    assert len(ok.edges) == 2 and ok.routes[0].closed
    assert Plan.from_dict(square_plans["infeasible"]).n_standpoints == 0
    assert Plan.from_dict(square_plans["given"]).status == "given"


def test_round_trip_of_the_spec_example_and_unknown_keys() -> None:
    d = with_lonlat(spec_example())
    assert Plan.from_dict(d).to_dict() == d
    d["note"] = {"by": "surveyor", "list": [1, [2, 3]]}  # unknown keys at every level stay
    d["standpoints"][0]["label"] = "gate"
    d["coverage"]["forbidden_only_length_m"] = 1.5
    d["parameters"]["future_knob"] = 3
    d["route"]["leg_length_m"] = [0.0]
    plan = Plan.from_dict(d)
    assert plan.to_dict() == d and dumps(plan.to_dict()) == dumps(d)
    assert plan.extra["note"]["list"] == (1, (2, 3))  # frozen: tuples, read-only mappings
    with pytest.raises(TypeError):
        plan.extra["note"]["by"] = "x"  # type: ignore[index]


def test_route_groups_and_lists_round_trip() -> None:
    d = with_lonlat(spec_example())
    d["standpoints"].append({"id": 5, "x": 365185.95, "y": 5620428.37})
    d = with_lonlat(d)
    r0 = d["route"]
    r1 = {"order": [5], "closed": True, "length_m": 0.0, "polyline": [[365185.95, 5620428.37]]}
    d["route"] = {"groups": [r0, r1], **r0}
    plan = Plan.from_dict(d)
    assert plan.route_layout == "groups" and len(plan.routes) == 2
    assert plan.to_dict() == d
    assert plan.visit_of() == {0: 1, 5: 1}
    d["route"] = [r0, r1]
    assert Plan.from_dict(d).to_dict() == d


def test_a_plan_is_frozen() -> None:
    plan = Plan.from_dict(with_lonlat(spec_example()))
    for a in (plan.ids, plan.xy, plan.lonlat, plan.edges, plan.overlap_m, plan.routes[0].polyline):
        assert not a.flags.writeable
        with pytest.raises(ValueError):
            a[...] = 0
    assert plan.coverage is not None and plan.coverage.uncovered is not None
    assert not plan.coverage.uncovered.flags.writeable
    with pytest.raises(AttributeError):
        plan.crs = "EPSG:4326"  # type: ignore[misc]
    with pytest.raises(TypeError):
        plan.timings_s["route"] = 0.0  # type: ignore[index]
    d = plan.to_dict()  # a fresh, mutable copy
    d["standpoints"][0]["x"] = 0.0
    assert plan.xy[0, 0] == 365175.95


def test_edges_are_indices_and_ids() -> None:
    d = with_lonlat(spec_example())
    d["standpoints"] = [dict(d["standpoints"][0], id=7)]
    d["standpoints"].append({"id": 3, "x": 365185.95, "y": 5620428.37})
    d = with_lonlat(d)
    d["overlap_edges"] = [{"a": 3, "b": 7, "overlap_m": 51.0}]
    d["route"] = None
    plan = Plan.from_dict(d)
    assert plan.edges.tolist() == [[1, 0]] and plan.edge_ids().tolist() == [[3, 7]]
    assert plan.overlap_m.tolist() == [51.0] and plan.routes == () and plan.route_layout == "null"
    assert plan.to_dict() == d


def bad(mutate: Any) -> dict[str, Any]:
    d = with_lonlat(spec_example())
    mutate(d)
    return d


MALFORMED = {
    "format": (lambda d: d.update(format="scanplan.plan/0"), "not a plan file"),
    "crs type": (lambda d: d.update(crs=32632), "crs must be a string"),
    "crs unknown": (lambda d: d.update(crs="EPSG:99999999"), "crs 'EPSG:99999999' is not a CRS"),
    "standpoints": (lambda d: d.update(standpoints={}), "standpoints must be a list"),
    "standpoint x": (lambda d: d["standpoints"][0].update(x="1"), r"standpoints\[0\]\.x must be"),
    "standpoint y missing": (
        lambda d: d["standpoints"][0].pop("y"),
        r"standpoints\[0\] has no 'y'",
    ),
    "standpoint id": (
        lambda d: d["standpoints"][0].update(id=1.5),
        r"standpoints\[0\]\.id must be an integer",
    ),
    "duplicate id": (lambda d: d["standpoints"].append(dict(d["standpoints"][0])), "appears twice"),
    "lat range": (
        lambda d: d["standpoints"][0].update(lat=95.0),
        r"standpoints\[0\]\.lat must be WGS84",
    ),
    "lonlat far": (
        lambda d: d["standpoints"][0].update(lon=7.2),
        r"lon, lat lie .* m from its x, y",
    ),
    "edges": (lambda d: d.update(overlap_edges={}), "overlap_edges must be a list"),
    "edge end": (
        lambda d: d.update(overlap_edges=[{"a": 0, "b": 9}]),
        r"overlap_edges\[0\]\.b must be the id",
    ),
    "edge overlap": (
        lambda d: d.update(overlap_edges=[{"a": 0, "b": 0, "overlap_m": "x"}]),
        r"overlap_edges\[0\]\.overlap_m",
    ),
    "route order": (lambda d: d["route"].update(order=[4]), r"route\.order names id 4"),
    "route closed": (
        lambda d: d["route"].update(closed="yes"),
        r"route\.closed must be true or false",
    ),
    "route polyline": (
        lambda d: d["route"].update(polyline=[[1, 2, 3]]),
        r"route\.polyline must be a list",
    ),
    "route misses": (
        lambda d: d["route"].update(polyline=[[0.0, 0.0]]),
        "does not pass through standpoint 0",
    ),
    "route key": (lambda d: d["route"].pop("closed"), r"route has no 'closed'"),
    "groups": (lambda d: d.update(route={"groups": []}), r"route\.groups must be a non-empty list"),
    "parameters": (
        lambda d: d["parameters"].update(max_incidence_deg=95.0),
        "parameters: max_incidence_deg",
    ),
    "coverage number": (
        lambda d: d["coverage"].update(wall_length_m=None),
        r"coverage\.wall_length_m must be a finite number",
    ),
    "coverage segments": (
        lambda d: d["coverage"].update(uncovered=[[1, 2]]),
        r"coverage\.uncovered must be a list of \[x0",
    ),
    "slivers": (
        lambda d: d["coverage"]["ignored_slivers"].update(count=1.0),
        r"ignored_slivers\.count must be an integer",
    ),
    "solver": (
        lambda d: d["solver"].update(bound="8"),
        r"solver\.bound must be a finite number or null",
    ),
    "solver object": (lambda d: d.update(solver=[1]), "solver must be a JSON object"),
    "network": (
        lambda d: d.update(network={"connected": 1}),
        r"network\.connected must be true or false",
    ),
    "timings": (
        lambda d: d["timings_s"].update(route=[1]),
        r"timings_s\.route must be a finite number",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_each_malformed_field_is_named(case: str) -> None:
    mutate, message = MALFORMED[case]
    with pytest.raises(InputFileError, match=message) as info:
        Plan.from_dict(bad(mutate), "Plan 'p.json'")
    text = str(info.value)
    assert text.startswith("Plan 'p.json'") or case == "format"
    assert "planner plan" in text or case in ("format", "duplicate id")


def test_read_and_write_plan_files(tmp_path: Path) -> None:
    d = json.loads(DATA_PLANS[0].read_text())
    plan = read_plan(DATA_PLANS[0])
    assert isinstance(plan, Plan)
    out = write_plan(plan, tmp_path / "a.json")
    write_plan(d, tmp_path / "b.json")  # a dict is written as it is
    assert out.read_bytes() == (tmp_path / "b.json").read_bytes()
    assert json.loads(out.read_text()) == d
    (tmp_path / "bad.json").write_text(json.dumps(dict(d, crs=None)))
    with pytest.raises(InputFileError, match=r"bad\.json'.*crs must be a string"):
        read_plan(tmp_path / "bad.json")


def test_consumers_accept_a_plan(tmp_path: Path) -> None:
    d = json.loads(DATA_PLANS[0].read_text())
    plan = Plan.from_dict(d)
    ids, xy = standpoints_from_plan(plan)
    assert ids.tolist() == [s["id"] for s in d["standpoints"]]
    assert (standpoints_from_plan(d)[1] == xy).all()
    edges, overlap = edges_from_plan(plan)
    e2, o2 = edges_from_plan(d)
    assert (edges == e2).all() and (overlap == o2).all()
    assert plan_to_csv(plan) == plan_to_csv(Plan.from_dict(copy.deepcopy(d)))
    gj = plan_to_geojson(plan, name="x")
    assert gj["name"] == "x" and sum(
        f["properties"]["kind"] == "standpoint" for f in gj["features"]
    ) == len(ids)
    site = load_site(SAMPLES / "campus.geojson")
    (tmp_path / "p.json").write_text(json.dumps(d))
    assert np.allclose(read_standpoints(tmp_path / "p.json", site), xy)
    a = export_plan(plan, csv_path=tmp_path / "a.csv", gpx=tmp_path / "a.gpx")
    b = export_plan(d, csv_path=tmp_path / "b.csv", gpx=tmp_path / "b.gpx")
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    text = plan.summary()
    assert text.startswith(f"{len(ids)} standpoints (optimal") and "overlap graph:" in text


def test_plan_and_check_summaries_share_their_coverage_lines(square_plans: dict[str, Any]) -> None:
    """``planner plan`` prints Plan.summary(), ``planner check`` Evaluation.summary(): for the
    same standpoints the coverage and overlap-graph lines are the same text."""
    plan_lines = Plan.from_dict(square_plans["connected"]).summary().splitlines()
    check_lines = square_plans["ev"].summary(square_plans["crs"]).splitlines()
    assert check_lines[0] == f"3 standpoints ({square_plans['crs']})"
    assert plan_lines[0].startswith("3 standpoints (optimal; lower bound 3")
    assert plan_lines[1 : len(check_lines)] == check_lines[1:]
    assert check_lines[1].startswith("coverage of observable walls: 100.0 %")
    assert "overlap graph: 2 edges, 1 component(s)" in check_lines
    # both links of the square's plan share one straight facade: the same link lines follow
    assert any("2 of 2 links predicted to slide; 3 rigid groups" in ln for ln in check_lines)
    assert plan_lines[len(check_lines)].startswith("route: closed loop of ")
