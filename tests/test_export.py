"""Export of a plan to GeoJSON, CSV and GPX, each read back and checked."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
import pytest
from shapely.geometry import LineString, Point, shape

from planner.cli.main import main
from planner.coverage.grid import build_candidates
from planner.errors import SiteFileError, SiteNotFoundError
from planner.params import PlanParameters
from planner.plan.export import CSV_COLUMNS, GPX_NS, export_plan
from planner.route.route import plan_route
from planner.site.model import load_site

SAMPLES = Path(__file__).resolve().parents[1] / "sample_sites"
G = f"{{{GPX_NS}}}"
# GPX 1.1 (gpx.xsd) child order of the elements we write; any subset in this order is valid.
GPX_ORDER = {
    "gpx": ["metadata", "wpt", "rte", "trk", "extensions"],
    "metadata": [
        "name",
        "desc",
        "author",
        "copyright",
        "link",
        "time",
        "keywords",
        "bounds",
        "extensions",
    ],
    "wpt": [
        "ele",
        "time",
        "magvar",
        "geoidheight",
        "name",
        "cmt",
        "desc",
        "src",
        "link",
        "sym",
        "type",
        "fix",
        "sat",
        "hdop",
        "vdop",
        "pdop",
        "ageofdgpsdata",
        "dgpsid",
        "extensions",
    ],
    "rte": ["name", "cmt", "desc", "src", "link", "number", "type", "extensions", "rtept"],
    "trk": ["name", "cmt", "desc", "src", "link", "number", "type", "extensions", "trkseg"],
    "trkseg": ["trkpt", "extensions"],
}
GPX_ORDER["rtept"] = GPX_ORDER["trkpt"] = GPX_ORDER["wpt"]
REPEATABLE = {"wpt", "rte", "trk", "link", "rtept", "trkseg", "trkpt"}


def make_plan(*, seed: int = 0, k: int = 6, closed: bool = True) -> dict[str, Any]:
    """A plan.json dict as the spec defines it, with a real route on the block sample."""
    site = load_site(SAMPLES / "block.geojson")
    c = build_candidates(site, PlanParameters())
    rng = np.random.default_rng(seed)
    pts = c.xy[rng.choice(np.flatnonzero(c.reachable), k, replace=False)]
    route = plan_route(c, pts, closed=closed)
    ll = site.to_lonlat(pts)
    return {
        "format": "scanplan.plan/1",
        "crs": site.crs,
        "standpoints": [
            {
                "id": i,
                "x": round(float(x), 3),
                "y": round(float(y), 3),
                "lon": float(lo),
                "lat": float(la),
            }
            for i, ((x, y), (lo, la)) in enumerate(zip(pts, ll, strict=True))
        ],
        "overlap_edges": [{"a": 0, "b": 1, "overlap_m": 61.2}, {"a": 1, "b": 2, "overlap_m": 55}],
        "route": route.to_json(),
    }


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    plan = make_plan()
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    path.write_text(json.dumps(plan))
    return path, plan


def check_gpx_schema(el: ET.Element, name: str = "gpx") -> None:
    """Child order and attributes as gpx.xsd requires (for the elements we use)."""
    assert el.tag == G + name
    allowed = GPX_ORDER.get(name)
    if allowed is None:
        return
    last = -1
    seen: set[str] = set()
    for child in el:
        tag = child.tag.removeprefix(G)
        assert tag in allowed, f"<{tag}> is not allowed in <{name}>"
        pos = allowed.index(tag)
        assert pos >= last, f"<{tag}> out of order in <{name}>"
        assert tag in REPEATABLE or tag not in seen, f"<{tag}> repeated in <{name}>"
        seen.add(tag)
        last = pos
        check_gpx_schema(child, tag)
    if name in ("wpt", "rtept", "trkpt"):
        lat, lon = float(el.attrib["lat"]), float(el.attrib["lon"])
        assert -90 <= lat <= 90 and -180 <= lon < 180
    if name == "gpx":
        assert el.attrib["version"] == "1.1" and el.attrib["creator"]


def to_site(crs: str, lonlat: np.ndarray) -> np.ndarray:
    tr = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = tr.transform(lonlat[:, 0], lonlat[:, 1])
    return np.stack([x, y], axis=1)


def test_geojson_reads_back_with_shapely(
    plan_file: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, plan = plan_file
    out = tmp_path / "plan.geojson"
    export_plan(path, geojson=out)
    data = json.loads(out.read_text())
    assert data["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in data["features"]]
    assert kinds.count("standpoint") == 6 and kinds.count("route") == 1
    assert kinds.count("overlap_edge") == 2
    geoms = {
        k: [shape(f["geometry"]) for f in data["features"] if f["properties"]["kind"] == k]
        for k in set(kinds)
    }
    assert all(isinstance(g, Point) for g in geoms["standpoint"])
    line = geoms["route"][0]
    assert isinstance(line, LineString) and line.is_valid
    # WGS84 back to the site CRS: the polyline within a millimetre
    back = to_site(plan["crs"], np.asarray(line.coords))
    assert np.abs(back - np.array(plan["route"]["polyline"])).max() < 1e-3
    # numbered by visit
    order = plan["route"]["order"]
    visits = {
        f["properties"]["id"]: f["properties"]["visit"]
        for f in data["features"]
        if f["properties"]["kind"] == "standpoint"
    }
    assert [visits[i] for i in order] == list(range(1, 7))
    sp0 = next(f for f in data["features"] if f["properties"].get("id") == 0)
    assert (
        shape(sp0["geometry"]).distance(
            Point(plan["standpoints"][0]["lon"], plan["standpoints"][0]["lat"])
        )
        < 1e-7
    )
    edge = geoms["overlap_edge"][0]
    assert edge.coords[0] == pytest.approx(shape(sp0["geometry"]).coords[0])


def test_csv_reads_back(plan_file: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    path, plan = plan_file
    out = tmp_path / "plan.csv"
    export_plan(path, csv_path=out)
    with out.open(newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    order = plan["route"]["order"]
    assert [int(r["id"]) for r in rows] == order + [order[0]]  # closed: back to the start
    assert [int(r["order"]) for r in rows] == list(range(1, len(order) + 2))
    legs = np.array([float(r["leg_length_m"]) for r in rows])
    cum = np.array([float(r["cumulative_m"]) for r in rows])
    assert legs[0] == 0 and np.allclose(np.cumsum(legs), cum, atol=0.005)
    assert cum[-1] == pytest.approx(plan["route"]["length_m"], abs=0.01)
    assert np.allclose(legs[1:], plan["route"]["leg_length_m"], atol=0.01)
    sp = {s["id"]: s for s in plan["standpoints"]}
    for r in rows:
        s = sp[int(r["id"])]
        assert float(r["x"]) == pytest.approx(s["x"], abs=1e-3)
        assert float(r["lon"]) == pytest.approx(s["lon"], abs=1e-7)
        assert float(r["lat"]) == pytest.approx(s["lat"], abs=1e-7)


def test_gpx_parses_and_follows_the_schema(
    plan_file: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, plan = plan_file
    out = tmp_path / "plan.gpx"
    export_plan(path, gpx=out)
    assert out.read_text().startswith('<?xml version="1.0" encoding="UTF-8"?>')
    root = ET.parse(out).getroot()
    check_gpx_schema(root)
    wpts = root.findall(G + "wpt")
    assert len(wpts) == 6
    rtepts = root.findall(f"{G}rte/{G}rtept")
    assert len(rtepts) == 7  # closed: back to the start
    assert rtepts[0].find(G + "name").text == rtepts[-1].find(G + "name").text
    order = plan["route"]["order"]
    assert [p.find(G + "name").text for p in rtepts[:-1]] == [
        f"{i + 1:02d} SP{sid}" for i, sid in enumerate(order)
    ]
    trkpts = root.findall(f"{G}trk/{G}trkseg/{G}trkpt")
    ll = np.array([[float(p.attrib["lon"]), float(p.attrib["lat"])] for p in trkpts])
    back = to_site(plan["crs"], ll)
    assert np.abs(back - np.array(plan["route"]["polyline"])).max() < 1e-3


def test_open_route_and_no_route(tmp_path: Path) -> None:
    plan = make_plan(seed=1, k=4, closed=False)
    export_plan(plan, csv_path=tmp_path / "a.csv", gpx=tmp_path / "a.gpx")
    rows = list(csv.DictReader((tmp_path / "a.csv").open(newline="")))
    assert [int(r["id"]) for r in rows] == plan["route"]["order"]
    assert float(rows[-1]["cumulative_m"]) == pytest.approx(plan["route"]["length_m"], abs=0.01)
    assert len(ET.parse(tmp_path / "a.gpx").getroot().findall(f"{G}rte/{G}rtept")) == 4

    plan["route"] = None
    export_plan(
        plan, geojson=tmp_path / "b.geojson", csv_path=tmp_path / "b.csv", gpx=tmp_path / "b.gpx"
    )
    kinds = [
        f["properties"]["kind"]
        for f in json.loads((tmp_path / "b.geojson").read_text())["features"]
    ]
    assert "route" not in kinds and kinds.count("standpoint") == 4
    rows = list(csv.DictReader((tmp_path / "b.csv").open(newline="")))
    assert [int(r["id"]) for r in rows] == [0, 1, 2, 3] and rows[0]["leg_length_m"] == ""
    root = ET.parse(tmp_path / "b.gpx").getroot()
    check_gpx_schema(root)
    assert root.find(G + "rte") is None and len(root.findall(G + "wpt")) == 4


def test_split_routes_export_one_line_each(tmp_path: Path) -> None:
    a, b = make_plan(seed=2, k=3), make_plan(seed=3, k=3)
    plan = dict(a)
    shift = {s["id"]: s["id"] + 3 for s in b["standpoints"]}
    plan["standpoints"] = a["standpoints"] + [dict(s, id=shift[s["id"]]) for s in b["standpoints"]]
    second = dict(b["route"], order=[shift[i] for i in b["route"]["order"]])
    plan["route"] = {"groups": [a["route"], second], **a["route"]}
    export_plan(plan, geojson=tmp_path / "s.geojson", csv_path=tmp_path / "s.csv")
    feats = json.loads((tmp_path / "s.geojson").read_text())["features"]
    assert sum(f["properties"]["kind"] == "route" for f in feats) == 2
    rows = list(csv.DictReader((tmp_path / "s.csv").open(newline="")))
    assert [r["route"] for r in rows] == ["1"] * 4 + ["2"] * 4


def test_cli_export(
    plan_file: tuple[Path, dict[str, Any]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = plan_file
    g, c, x = tmp_path / "o.geojson", tmp_path / "o.csv", tmp_path / "o.gpx"
    assert main(["export", str(path), "--geojson", str(g), "--csv", str(c), "--gpx", str(x)]) == 0
    assert g.exists() and c.exists() and x.exists()
    assert "wrote" in capsys.readouterr().out
    assert main(["export", str(path)]) == 2
    assert "at least one" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing.json"), "--csv", str(c)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bad_plans_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(SiteNotFoundError):
        export_plan(tmp_path / "nope.json", csv_path=tmp_path / "x.csv")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SiteFileError, match="not valid JSON"):
        export_plan(bad, csv_path=tmp_path / "x.csv")
    plan = make_plan(seed=4, k=3)
    wrong = dict(plan, route=dict(plan["route"], polyline=[[0.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(SiteFileError, match="does not pass through standpoint"):
        export_plan(wrong, csv_path=tmp_path / "x.csv")
    with pytest.raises(SiteFileError, match="crs must be a string"):
        export_plan({"format": "scanplan.plan/1", "standpoints": []}, csv_path=tmp_path / "x.csv")
    with pytest.raises(SiteFileError, match="format"):
        export_plan({"crs": "EPSG:32632", "standpoints": []}, csv_path=tmp_path / "x.csv")
    with pytest.raises(SiteFileError, match="Nothing to export"):
        export_plan(plan)
