"""Independent evaluation and `planner check` (the expert-comparison use case)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, SAMPLES

from planner.cli.main import main
from planner.errors import ParameterError, SiteFileError
from planner.params import PlanParameters
from planner.pipeline import check, prepare
from planner.plan.planfile import read_standpoints
from planner.site.model import load_site

P = PlanParameters()


@pytest.fixture(scope="module")
def square():
    site = load_site(SAMPLES / "square.geojson")
    return site, prepare(site, P)


def corners(site, d=20.0):
    x0, y0 = site.walls.start.min(axis=0)
    x1, y1 = site.walls.start.max(axis=0)
    return np.array([[x0 - d, y0 - d], [x1 + d, y1 + d], [x1 + d, y0 - d], [x0 - d, y1 + d]])


def test_two_opposite_corners_cover_the_square_but_do_not_register(square):
    site, prep = square
    ev, report = check(site, P, corners(site)[:2], prepared=prep)
    assert ev.coverage_pct == pytest.approx(100.0, abs=1e-6)
    assert len(ev.uncovered) == 0
    assert ev.overlap_m[0, 1] == pytest.approx(0.0)
    assert not ev.connected and len(ev.components) == 2
    assert report["solver"]["status"] == "given" and report["route"] is None
    assert report["network"]["connected"] is False


def test_one_corner_leaves_two_walls_uncovered(square):
    site, prep = square
    ev, _ = check(site, P, corners(site)[:1], prepared=prep)
    assert ev.coverage_pct == pytest.approx(50.0, abs=1e-3)
    assert ev.uncovered_length_m == pytest.approx(40.0, abs=1e-3)
    assert len(ev.uncovered) == 2


def test_summary_is_a_library_function_without_command_line_words(square):
    site, prep = square
    ev, _ = check(site, P, corners(site)[:1], prepared=prep)
    text = ev.summary(site.crs, max_stretches=1)
    assert text.splitlines()[0] == f"1 standpoints ({site.crs})"
    assert "uncovered stretches: 2 (40.0 m)" in text and "... 1 more" in text
    assert "--" not in text


def test_adjacent_corners_share_one_wall(square):
    site, prep = square
    ev, _ = check(site, P, corners(site)[[0, 2]], prepared=prep)
    assert ev.overlap_m[0, 1] == pytest.approx(20.0, abs=0.01)  # the wall, to 1 cm of snapping
    assert len(ev.edges) == 0  # 20 m < 50 m
    ev10, _ = check(site, P.replace(min_overlap_m=10), corners(site)[[0, 2]], prepared=prep)
    assert ev10.connected


def test_clearance_violations_are_named(square):
    site, prep = square
    c = site.walls.start.mean(axis=0)
    bad = np.array([c + [0, 0], c + [10.5, 0], c + [500, 0]])
    ev, _ = check(site, P, bad, prepared=prep)
    reasons = dict((i, r) for i, r in ev.clearance_violations)
    assert "inside a building" in reasons[0]
    assert "0.50 m from a building" in reasons[1]
    assert "outside the site boundary" in reasons[2]


def test_read_standpoints_formats(tmp_path, square):
    site, _ = square
    xy = corners(site)[:2]
    (tmp_path / "a.csv").write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in xy))
    assert np.allclose(read_standpoints(tmp_path / "a.csv", site), xy)
    ll = site.to_lonlat(xy)
    (tmp_path / "b.csv").write_text("id,lon,lat\n" + "\n".join(f"0,{a},{b}" for a, b in ll))
    assert np.allclose(read_standpoints(tmp_path / "b.csv", site), xy, atol=1e-6)
    gj = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": list(p)}}
        for p in ll]}  # fmt: skip
    (tmp_path / "c.geojson").write_text(json.dumps(gj))
    assert np.allclose(read_standpoints(tmp_path / "c.geojson", site), xy, atol=1e-6)


@pytest.mark.parametrize(
    ("name", "content", "words"),
    [
        ("a.csv", "a,b\n1,2\n", "needs a header with x,y"),
        ("b.csv", "x,y\n1,abc\n", "line 2"),
        ("c.csv", "x,y\n", "lists no standpoint"),
        ("d.json", "{", "not valid JSON"),
        ("e.geojson", '{"type": "FeatureCollection", "features": []}', "no Point"),
        ("f.json", '{"format": "scanplan.plan/1"}', "crs must be a string"),
    ],
)
def test_bad_standpoint_files(tmp_path, square, name, content, words):
    site, _ = square
    (tmp_path / name).write_text(content)
    with pytest.raises(SiteFileError, match=words):
        read_standpoints(tmp_path / name, site)


def test_check_needs_a_standpoint(square):
    site, prep = square
    with pytest.raises(ParameterError, match="No standpoint"):
        check(site, P, np.zeros((0, 2)), prepared=prep)


def test_cli_check_json_and_out(tmp_path, capsys):
    site = load_site(SAMPLES / "square.geojson")
    xy = corners(site)
    (tmp_path / "sp.csv").write_text("x,y\n" + "\n".join(f"{x},{y}" for x, y in xy))
    out = tmp_path / "report.json"
    rc = main(["check", str(SAMPLES / "square.geojson"), str(tmp_path / "sp.csv"),
               "--min-overlap-m", "10", "--out", str(out), "--json"])  # fmt: skip
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads(out.read_text())
    assert printed == saved
    assert saved["format"] == "scanplan.plan/1" and saved["crs"] == "EPSG:32632"
    assert saved["coverage"]["coverage_pct"] == pytest.approx(100.0)
    assert saved["network"]["connected"] is True
    assert len(saved["standpoints"]) == 4 and "lon" in saved["standpoints"][0]
    # a plan.json is accepted as standpoints too
    rc = main(["check", str(SAMPLES / "square.geojson"), str(out), "--quiet"])
    assert rc == 0
    assert "100.0 %" in capsys.readouterr().out


def test_cli_errors_are_one_line_not_tracebacks(tmp_path):
    cmd = [sys.executable, "-m", "planner", "check", "nope.geojson", "x.csv"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.startswith("error: Site file 'nope.geojson' does not exist")
    assert "Traceback" not in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "planner", "check", str(SAMPLES / "square.geojson"), "x.csv",
         "--max-incidence-deg", "95"], capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 2 and "strictly between 0 and 90" in r.stderr
