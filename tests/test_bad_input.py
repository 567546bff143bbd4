"""Hostile and careless input to the CLI (issue 16): one ``error:`` line, exit 2, nothing written.

Every case is a command line built from fixtures generated here (no stored blobs). Each must
give exit code 2 and exactly one stderr line starting with ``error:``, no traceback, write no
new file, and leave the previous output file byte-for-byte intact. The CLI runs in-process
(``planner.cli.main.main``) with ``capsys``; one subprocess measures the memory of a
decompression bomb.
"""

from __future__ import annotations

import bz2
import gzip
import json
import math
import os
import resource
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import shapely

from planner.cli.main import main

LON0, LAT0 = 7.1, 50.7
PREVIOUS = "PREVIOUS CONTENT\n"


def lonlat(x: float, y: float) -> list[float]:
    """Metres east/north of (LON0, LAT0) -> [lon, lat] (local approximation)."""
    return [LON0 + x / (111320 * math.cos(math.radians(LAT0))), LAT0 + y / 110540]


def rect(x0: float, y0: float, w: float, h: float) -> list[list[float]]:
    return [
        lonlat(x, y) for x, y in ((x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h), (x0, y0))
    ]


def feature(coords: Any, **props: Any) -> dict[str, Any]:
    return {
        "type": "Feature",
        "properties": props,
        "geometry": {"type": "Polygon", "coordinates": coords},
    }


def collection(*features: Any) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def good_site() -> dict[str, Any]:
    return collection(
        feature([rect(0, 0, 20, 12)], kind="building", height_m=10),
        feature([rect(35, 5, 15, 15)], kind="building"),
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Good inputs (site, plan, standpoints) shared by the cases, made once."""
    d = tmp_path_factory.mktemp("good")
    site = d / "site.geojson"
    site.write_text(json.dumps(good_site()))
    from planner.site import load_site

    s = load_site(site)
    x0, y0 = s.walls.start[:, 0].min(), s.walls.start[:, 1].min()
    plan = {
        "format": "scanplan.plan/1",
        "crs": s.crs,
        "standpoints": [
            {"id": 0, "x": float(x0 - 5), "y": float(y0 - 5)},
            {"id": 1, "x": float(x0 + 60), "y": float(y0 - 5)},
        ],
        "overlap_edges": [{"a": 0, "b": 1, "overlap_m": 20.0}],
        "route": {
            "order": [0, 1],
            "closed": False,
            "length_m": 65.0,
            "polyline": [[float(x0 - 5), float(y0 - 5)], [float(x0 + 60), float(y0 - 5)]],
        },
    }
    (d / "plan.json").write_text(json.dumps(plan))
    (d / "sp.csv").write_text(f"x,y\n{x0 - 5},{y0 - 5}\n")
    (d / "scans").mkdir()
    return {
        "dir": d,
        "site": site,
        "plan": plan,
        "crs": s.crs,  # type: ignore[dict-item]
        "inside": ((x0 + 10), (y0 + 6)),
    }


# ---------------------------------------------------------------------------------------------
# Fixture makers: each returns the path of a bad file written into ``d``
# ---------------------------------------------------------------------------------------------


def text(name: str, content: str | bytes) -> Callable[[Path, dict[str, Any]], Path]:
    def make(d: Path, good: dict[str, Any]) -> Path:
        p = d / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
        return p

    return make


def site_json(obj: Any, name: str = "bad.geojson") -> Callable[[Path, dict[str, Any]], Path]:
    return text(name, json.dumps(obj))


def plan_with(**changes: Any) -> Callable[[Path, dict[str, Any]], Path]:
    def make(d: Path, good: dict[str, Any]) -> Path:
        plan = json.loads(json.dumps(good["plan"]))
        for k, v in changes.items():
            if k.startswith("sp0_"):
                plan["standpoints"][0][k[4:]] = v
            elif k.startswith("route_"):
                plan["route"][k[6:]] = v
            elif v is ...:
                del plan[k]
            else:
                plan[k] = v
        p = d / "badplan.json"
        p.write_text(json.dumps(plan).replace('"__NaN__"', "NaN"))
        return p

    return make


GOOD = collection(feature([rect(0, 0, 20, 12)]))
NAN_VERTEX = json.dumps(GOOD).replace(
    str(GOOD["features"][0]["geometry"]["coordinates"][0][2][0]), "NaN", 1
)
HUGE_VERTEX = json.dumps(GOOD).replace(
    str(GOOD["features"][0]["geometry"]["coordinates"][0][2][0]), "1e400", 1
)
FAR_VERTEX = json.dumps(GOOD).replace(
    str(GOOD["features"][0]["geometry"]["coordinates"][0][2][0]), "1e300", 1
)
NESTED = "[" * 100_000 + "]" * 100_000
SITE_CASES: list[tuple[str, Callable[[Path, dict[str, Any]], Path], str]] = [
    ("nan-vertex", text("nan.geojson", NAN_VERTEX), "NaN"),
    ("inf-vertex", text("inf.geojson", HUGE_VERTEX), "non-finite"),
    ("huge-vertex", text("far.geojson", FAR_VERTEX), "vertex 1 [1e+300"),
    (
        "properties-list",
        site_json(collection({**feature([rect(0, 0, 9, 9)]), "properties": [1]})),
        "properties must be a JSON object",
    ),
    ("coords-strings", site_json(collection(feature([[["7.1", "50.7"]] * 4]))), "non-numeric"),
    ("coords-null", site_json(collection(feature(None))), "malformed coordinates"),
    (
        "vertex-null",
        site_json(collection(feature([[None, None, None, None]]))),
        "malformed coordinates",
    ),
    ("feature-string", site_json(collection("building")), "geometry object"),
    ("features-dict", site_json({"type": "FeatureCollection", "features": {}}), "features"),
    ("deep-nesting", text("deep.geojson", NESTED), "nested too deeply"),
    ("deep-but-parsable", text("deep2.geojson", "[" * 500 + "]" * 500), "FeatureCollection"),
    ("not-json", text("x.geojson", "{not json"), "not valid JSON"),
    ("not-utf8", text("x.geojson", b"\xff\xfe\x00garbage"), "UTF-8"),
    ("empty", text("x.geojson", ""), "not valid JSON"),
    ("array", site_json([1, 2]), "FeatureCollection"),
    ("kind-list", site_json(collection(feature([rect(0, 0, 9, 9)], kind=["building"]))), "kind"),
    (
        "height-inf",
        text(
            "h.geojson",
            json.dumps(collection(feature([rect(0, 0, 9, 9)], height_m=123.25))).replace(
                "123.25", "1e400"
            ),
        ),
        "height_m",
    ),
    ("ring-2-vertices", site_json(collection(feature([rect(0, 0, 9, 9)[:2]]))), "at least 4"),
    (
        "geometry-type",
        site_json(collection({**feature(None), "geometry": {"type": 5}})),
        "unsupported geometry",
    ),
    ("no-building", site_json(collection()), "no building"),
    ("suffix", text("site.txt", "x"), "Cannot tell the format"),
    ("missing", lambda d, g: d / "missing.geojson", "does not exist"),
    ("directory", lambda d, g: d, "not a file"),
    (
        "complex-polygon",
        site_json(
            collection(
                feature(
                    [
                        [
                            lonlat(20 * math.cos(t / 1000), 20 * math.sin(t / 1000))
                            for t in range(6284)
                        ]
                        + [lonlat(20, 0)]
                    ]
                )
            )
        ),
        "vertices",
    ),
    ("osm-not-gzip", text("x.osm.gz", b"not gzip at all"), "Cannot read the OpenStreetMap"),
    ("osm-not-xml", text("x.osm", "hello"), "OpenStreetMap XML"),
]


def _bad_site_argv(make: Callable[..., Path]) -> Callable[[Path, dict[str, Any]], list[str]]:
    return lambda d, g: ["plan", str(make(d, g)), "--quiet", "--no-route"]


def _argv(*parts: Any) -> Callable[[Path, dict[str, Any]], list[str]]:
    """A command line whose parts may be callables (d, good) -> str."""
    return lambda d, g: [str(p(d, g)) if callable(p) else str(p) for p in parts]


SITE = lambda d, g: g["site"]  # noqa: E731
PLAN = lambda d, g: g["dir"] / "plan.json"  # noqa: E731
SP = lambda d, g: g["dir"] / "sp.csv"  # noqa: E731
SCANS = lambda d, g: g["dir"] / "scans"  # noqa: E731


def forbid_file(content: str) -> Callable[[Path, dict[str, Any]], Path]:
    return text("forbid.geojson", content)


def sp_file(name: str, content: str) -> Callable[[Path, dict[str, Any]], Path]:
    return text(name, content)


def points(*coords: Any) -> str:
    return json.dumps(
        collection(
            *[
                {
                    "type": "Feature",
                    "properties": {},
                    "geometry": {"type": "Point", "coordinates": c},
                }
                for c in coords
            ]
        )
    )


CLI_CASES: list[tuple[str, Callable[[Path, dict[str, Any]], list[str]], str]] = [
    *[(f"site:{n}", _bad_site_argv(m), w) for n, m, w in SITE_CASES],
    # boundaries, bbox, forbid
    ("bbox-negative-out-of-range", _argv("plan", SITE, "--bbox", "-200,50,7.2,50.8"), "bbox"),
    ("bbox-nan", _argv("plan", SITE, "--bbox", "nan,50,7.2,50.8"), "finite"),
    ("bbox-3-numbers", _argv("plan", SITE, "--bbox", "7,50,7.2"), "four numbers"),
    ("boundary-nan", _argv("plan", SITE, "--boundary", text("b.geojson", NAN_VERTEX)), "NaN"),
    (
        "boundary-missing",
        _argv("plan", SITE, "--boundary", "/nonexistent/b.geojson"),
        "does not exist",
    ),
    ("forbid-nan", _argv("plan", SITE, "--no-route", "--forbid", forbid_file(NAN_VERTEX)), "NaN"),
    (
        "forbid-props-list",
        _argv(
            "plan",
            SITE,
            "--forbid",
            forbid_file(json.dumps(collection({**feature([rect(0, 0, 5, 5)]), "properties": []}))),
        ),
        "properties",
    ),
    # parameters and options
    ("param-nan", _argv("plan", SITE, "--max-incidence-deg", "nan"), "finite"),
    ("param-negative", _argv("plan", SITE, "--grid-step-m", "-1"), "grid_step_m"),
    ("param-incidence-0", _argv("plan", SITE, "--max-incidence-deg", "0"), "max_incidence_deg"),
    ("unknown-option", _argv("plan", SITE, "--frobnicate"), "unrecognized"),
    ("missing-site", _argv("plan"), "required"),
    ("no-command", _argv(), "required"),
    ("bad-choice", _argv("plan", SITE, "--connectivity-model", "magic"), "invalid choice"),
    ("start-nan", _argv("plan", SITE, "--start", "nan,nan"), "finite"),
    ("start-far", _argv("plan", SITE, "--start", "5000000,5000000"), "km from the site"),
    (
        "start-in-building",
        _argv("plan", SITE, "--start", lambda d, g: f"{g['inside'][0]},{g['inside'][1]}"),
        "inside a building",
    ),
    ("end-without-open", _argv("plan", SITE, "--end", "0"), "--open-route"),
    ("pin-far", _argv("plan", SITE, "--pin", "-5000000,3"), "km from the site"),
    ("crs-geographic", _argv("plan", SITE, "--crs", "EPSG:4326"), "not a projected CRS"),
    ("crs-unknown", _argv("plan", SITE, "--crs", "EPSG:999999"), "Unknown CRS"),
    ("max-input-tiny", _argv("plan", SITE, "--max-input-mb", "0.0001"), "once decompressed"),
    ("max-input-negative", _argv("plan", SITE, "--max-input-mb", "-1"), "positive"),
    ("simplify-nan", _argv("plan", SITE, "--simplify-m", "nan"), "finite"),
    ("simplify-negative", _argv("plan", SITE, "--simplify-m", "-1"), "simplify_m"),
    (
        "incidence-1e-9",
        _argv("plan", SITE, "--no-route", "--no-connectivity", "--max-incidence-deg", "1e-9"),
        "nothing to plan",
    ),
    # unwritable outputs, refused before any work
    ("out-is-dir", _argv("plan", SITE, "--out", lambda d, g: d), "is a folder"),
    (
        "out-under-file",
        _argv("plan", SITE, "--out", lambda d, g: d / "prev.json" / "x.json"),
        "is a file, not a folder",
    ),
    ("out-dev-full", _argv("plan", SITE, "--out", "/dev/full"), "not a regular file"),
    ("out-proc", _argv("plan", SITE, "--out", "/proc/plan.json"), "not writable"),
    ("check-out-dir", _argv("check", SITE, SP, "--out", lambda d, g: d), "is a folder"),
    # standpoint files (check)
    ("sp-csv-nan", _argv("check", SITE, sp_file("s.csv", "x,y\nnan,1\n")), "finite"),
    ("sp-csv-header", _argv("check", SITE, sp_file("s.csv", "1,2\n3,4\n")), "header"),
    ("sp-csv-text", _argv("check", SITE, sp_file("s.csv", "x,y\na,b\n")), "must be numbers"),
    ("sp-lonlat-range", _argv("check", SITE, sp_file("s.csv", "lon,lat\n500,50\n")), "WGS84"),
    (
        "sp-point-strings",
        _argv("check", SITE, sp_file("s.geojson", points(["7.1", "50.7"]))),
        "non-numeric",
    ),
    (
        "sp-point-null",
        _argv("check", SITE, sp_file("s.geojson", points(None))),
        "malformed coordinates",
    ),
    (
        "sp-point-nan",
        _argv("check", SITE, sp_file("s.geojson", points([1, 2]).replace("1, 2", "NaN, 2"))),
        "NaN",
    ),
    (
        "sp-feature-string",
        _argv("check", SITE, sp_file("s.geojson", json.dumps(collection("x")))),
        "JSON object",
    ),
    (
        "sp-no-points",
        _argv("check", SITE, sp_file("s.geojson", json.dumps(collection()))),
        "no Point",
    ),
    ("sp-plan-v2", _argv("check", SITE, plan_with(format="scanplan.plan/2")), "not a plan file"),
    ("sp-plan-id-list", _argv("check", SITE, plan_with(sp0_id=[0])), "integer"),
    ("sp-deep", _argv("check", SITE, sp_file("s.json", NESTED)), "nested too deeply"),
    # plans (export; the same reader serves check, simulate, register)
    ("export-no-format", _argv("export", plan_with(format=...), "--csv", "prev.json"), "format"),
    (
        "export-format-2",
        _argv("export", plan_with(format="scanplan.plan/2"), "--csv", "o.csv"),
        "scanplan.plan/1",
    ),
    (
        "export-closed-string",
        _argv("export", plan_with(route_closed="false"), "--gpx", "o.gpx"),
        "true or false",
    ),
    ("export-id-list", _argv("export", plan_with(sp0_id=[0]), "--csv", "o.csv"), "integer"),
    ("export-x-nan", _argv("export", plan_with(sp0_x="__NaN__"), "--csv", "o.csv"), "NaN"),
    ("export-x-string", _argv("export", plan_with(sp0_x="12"), "--csv", "o.csv"), "number"),
    ("export-x-huge", _argv("export", plan_with(sp0_x=1e300), "--csv", "o.csv"), "plausible"),
    (
        "export-edge-list",
        _argv("export", plan_with(overlap_edges=[{"a": [0], "b": 1}]), "--csv", "o.csv"),
        "integer",
    ),
    (
        "export-order-nested",
        _argv("export", plan_with(route_order=[[0], [1]]), "--csv", "o.csv"),
        "integer",
    ),
    (
        "export-standpoints-dict",
        _argv("export", plan_with(standpoints={}), "--csv", "o.csv"),
        "standpoints",
    ),
    (
        "export-not-object",
        _argv("export", text("p.json", "[1]"), "--csv", "o.csv"),
        "not a plan file",
    ),
    ("export-out-dir", _argv("export", PLAN, "--geojson", lambda d, g: d), "is a folder"),
    ("export-nothing", _argv("export", PLAN), "at least one"),
    # simulate
    (
        "simulate-out-file",
        _argv("simulate", PLAN, SITE, "--out", lambda d, g: d / "prev.json"),
        "not a folder",
    ),
    (
        "simulate-step-1e-4",
        _argv("simulate", PLAN, SITE, "--out", "sim", "--angular-step-deg", "1e-4"),
        "rays per station",
    ),
    (
        "simulate-step-nan",
        _argv("simulate", PLAN, SITE, "--out", "sim", "--angular-step-deg", "nan"),
        "finite",
    ),
    (
        "simulate-incidence-0",
        _argv("simulate", PLAN, SITE, "--out", "sim", "--max-incidence-deg", "0"),
        "max_incidence_deg",
    ),
    (
        "simulate-plan-v2",
        _argv("simulate", plan_with(format="scanplan.plan/2"), SITE, "--out", "sim"),
        "not a plan file",
    ),
    (
        "simulate-plan-missing",
        _argv("simulate", "nope.json", SITE, "--out", "sim"),
        "does not exist",
    ),
    # register and compare: outputs checked before reading anything
    ("register-out-dir", _argv("register", SCANS, "--out", lambda d, g: d), "is a folder"),
    (
        "register-report-dir",
        _argv("register", SCANS, "--out", "r.ply", "--report", lambda d, g: d),
        "is a folder",
    ),
    (
        "register-plan-v2",
        _argv("register", SCANS, "--out", "r.ply", "--plan", plan_with(format="scanplan.plan/2")),
        "not a plan file",
    ),
    (
        "compare-report-dir",
        _argv("compare", "c.ply", "r.ply", "--report", lambda d, g: d),
        "is a folder",
    ),
    ("compare-missing-cloud", _argv("compare", "c.ply", SITE), "does not exist"),
]


@pytest.mark.parametrize(("argv", "words"), [pytest.param(a, w, id=n) for n, a, w in CLI_CASES])
def test_bad_input_is_one_error_line(
    argv: Callable[[Path, dict[str, Any]], list[str]],
    words: str,
    files: dict[str, Any],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    prev = tmp_path / "prev.json"
    prev.write_text(PREVIOUS)
    args = argv(tmp_path, files)
    if args and args[0] in ("plan", "check"):
        args += ["--quiet"] + ([] if "--out" in args else ["--out", str(prev)])
    before = {p.name for p in tmp_path.iterdir()}
    capsys.readouterr()
    rc = main(args)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and "Traceback" not in out
    assert words.lower() in lines[0].lower(), lines[0]
    assert prev.read_text() == PREVIOUS
    after = {p.name for p in tmp_path.iterdir()}
    assert after == before, after ^ before  # nothing written (no temporary left either)


# ---------------------------------------------------------------------------------------------
# Atomic writes: failure and interruption leave the previous file
# ---------------------------------------------------------------------------------------------


def test_file_size_limit_leaves_previous_export(
    files: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o.geojson"
    out.write_text(PREVIOUS)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (512, hard))
    try:
        rc = main(["export", str(files["dir"] / "plan.json"), "--geojson", str(out)])
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: Cannot write"), err
    assert out.read_text() == PREVIOUS
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.geojson"]  # no temporary left
    assert main(["export", str(files["dir"] / "plan.json"), "--geojson", str(out)]) == 0
    assert json.loads(out.read_text())["type"] == "FeatureCollection"


def test_interrupted_write_leaves_previous_file(tmp_path: Path) -> None:
    from planner._files import atomic_open, write_json
    from planner.errors import OutputFileError

    target = tmp_path / "plan.json"
    target.write_text(PREVIOUS)
    with pytest.raises(KeyboardInterrupt), atomic_open(target, "w") as fh:
        fh.write('{"half": ')
        raise KeyboardInterrupt
    assert target.read_text() == PREVIOUS
    with pytest.raises(OutputFileError, match=r"\$\.a\[1\]\.b"):
        write_json(target, {"a": [1, {"b": float("nan")}]})
    assert target.read_text() == PREVIOUS
    assert [p.name for p in tmp_path.iterdir()] == ["plan.json"]
    target.chmod(0o640)
    write_json(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    assert target.stat().st_mode & 0o777 == 0o640  # the replaced file's permissions are kept
    umask = os.umask(0o022)
    os.umask(umask)
    write_json(tmp_path / "new.json", [])
    assert (tmp_path / "new.json").stat().st_mode & 0o777 == 0o666 & ~umask


def test_json_stdout_is_strict(files: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    from planner._files import dumps_json
    from planner.errors import OutputFileError

    with pytest.raises(OutputFileError, match="inf"):
        dumps_json({"x": {"inf": math.inf}})
    assert json.loads(dumps_json({"x": [1.5, None]})) == {"x": [1.5, None]}


# ---------------------------------------------------------------------------------------------
# Decompression bombs
# ---------------------------------------------------------------------------------------------


def gzip_bomb(path: Path, inflated_mb: int, prefix: bytes = b"") -> Path:
    """A gzip file inflating to ``inflated_mb`` MiB (mostly spaces), made in chunks."""
    comp = zlib.compressobj(9, zlib.DEFLATED, 31)
    chunk = b" " * 2**20
    with path.open("wb") as fh:
        fh.write(comp.compress(prefix))
        for _ in range(inflated_mb):
            fh.write(comp.compress(chunk))
        fh.write(comp.flush())
    return path


def test_bombs_are_refused_past_the_limit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    from planner.errors import InputTooLargeError
    from planner.site import load_site, site_from_geojson

    private = tmp_path / "tmp"  # the reader's temporary files, apart from other processes'
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))

    gz = gzip_bomb(tmp_path / "bomb.osm.gz", 64, b"<?xml version='1.0'?><osm>")
    bz = tmp_path / "bomb.osm.bz2"
    bz.write_bytes(bz2.compress(b"<osm>" + b" " * 64 * 2**20))
    js = gzip_bomb(tmp_path / "bomb.geojson", 64, b'{"type": "FeatureCollection", "features": [')
    assert gz.stat().st_size < 2**20 and bz.stat().st_size < 2**20
    for path in (gz, bz, js):
        t = time.perf_counter()
        with pytest.raises(InputTooLargeError, match="32 MiB once decompressed"):
            load_site(path, max_input_bytes=32 * 2**20)
        assert time.perf_counter() - t < 30
    assert not list(private.rglob("*")), "a refused input left temporary files behind"
    with pytest.raises(InputTooLargeError, match="100 bytes"):
        site_from_geojson(json.dumps(good_site()), max_input_bytes=100)
    # a gzip-compressed GeoJSON within the limit is read
    (tmp_path / "ok.geojson").write_bytes(gzip.compress(json.dumps(good_site()).encode()))
    assert len(load_site(tmp_path / "ok.geojson").buildings) == 2


def test_bomb_memory_is_bounded_in_a_subprocess(tmp_path: Path) -> None:
    """A 1 MB .osm.gz inflating to 1 GiB: refused within seconds, with bounded memory."""
    bomb = gzip_bomb(tmp_path / "bomb.osm.gz", 1024, b"<?xml version='1.0'?><osm>")
    assert bomb.stat().st_size < 2 * 2**20
    code = (
        "import resource, sys\n"
        "from planner.cli.main import main\n"
        f"rc = main(['plan', {str(bomb)!r}, '--max-input-mb', '100', '--quiet'])\n"
        "print(rc, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    t = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    seconds = time.perf_counter() - t
    rc, rss_kb = res.stdout.split()
    assert rc == "2", res.stderr
    assert "once decompressed" in res.stderr and "Traceback" not in res.stderr
    assert int(rss_kb) < 600 * 1024, f"peak RSS {int(rss_kb) / 1024:.0f} MiB"
    assert seconds < 120


# ---------------------------------------------------------------------------------------------
# CRS, geometry limits, argparse
# ---------------------------------------------------------------------------------------------


def test_self_intersecting_building_keeps_the_utm_zone(tmp_path: Path) -> None:
    from planner.site import load_site, utm_crs_for

    # A bow-tie whose two lobes nearly cancel: the centroid of the raw (invalid) polygon lies
    # far away (its signed area is almost 0), the repaired footprint's lies on the site.
    bowtie = [lonlat(0, 0), lonlat(20, 20), lonlat(20, 0.001), lonlat(0, 20), lonlat(0, 0)]
    raw = shapely.Polygon(bowtie).centroid
    assert utm_crs_for(raw.x, raw.y) != "EPSG:32632"  # the trap the old code fell into
    p = tmp_path / "bowtie.geojson"
    p.write_text(json.dumps(collection(feature([bowtie]), feature([rect(40, 0, 10, 10)]))))
    site = load_site(p)
    assert site.crs == "EPSG:32632"
    assert any("invalid polygon" in n for n in site.notes)


def test_far_crs_is_accepted_with_a_warning(files: dict[str, Any]) -> None:
    from planner.site import load_site

    for crs in ("EPSG:32601", "EPSG:32639"):
        notes = load_site(files["site"], crs=crs).notes
        assert any(n.startswith("warning: the CRS " + crs) and "EPSG:32632" in n for n in notes)
    assert not any(n.startswith("warning") for n in load_site(files["site"]).notes)
    assert not any(
        n.startswith("warning") for n in load_site(files["site"], crs="EPSG:25832").notes
    )


def test_complex_polygon_needs_force_or_simplify(tmp_path: Path) -> None:
    from planner.errors import GeometryTooComplexError
    from planner.site import MAX_POLYGON_VERTICES, load_site

    n = MAX_POLYGON_VERTICES + 500
    ring = [
        lonlat(20 * math.cos(2 * math.pi * k / n), 20 * math.sin(2 * math.pi * k / n))
        for k in range(n)
    ]
    p = tmp_path / "circle.geojson"
    p.write_text(json.dumps(collection(feature([[*ring, ring[0]]]))))
    with pytest.raises(GeometryTooComplexError, match="--simplify-m"):
        load_site(p)
    simplified = load_site(p, simplify_m=0.05)
    assert shapely.get_num_coordinates(simplified.buildings).sum() < 1000
    assert any("simplified" in note for note in simplified.notes)
    forced = load_site(p, force=True)
    assert shapely.get_num_coordinates(forced.buildings).sum() > MAX_POLYGON_VERTICES


def test_negative_option_values_and_one_line_errors(
    files: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    from planner.cli.main import build_parser

    parser = build_parser()
    args = parser.parse_args(["plan", "s.geojson", "--bbox", "-200,50,7,51", "--start", "-5,3"])
    assert args.bbox == (-200.0, 50.0, 7.0, 51.0) and args.start == (-5.0, 3.0)
    assert main(["plan", str(files["site"]), "--bbox", "-200,50,7.2,50.8"]) == 2
    err = capsys.readouterr().err
    assert "expected one argument" not in err and "bbox" in err
    assert main(["plan", "--nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: python -m planner plan:")
    assert main(["--help"]) == 0


def test_out_of_range_error_quotes_the_bad_vertex(tmp_path: Path) -> None:
    from planner.errors import CRSError
    from planner.site import load_site

    ring = rect(0, 0, 10, 10)
    ring[2] = [200.0, 50.7]
    p = tmp_path / "s.geojson"
    p.write_text(json.dumps(collection(feature([ring]))))
    with pytest.raises(CRSError, match=r"vertex 2 \[200\.0, 50\.7\]"):
        load_site(p)


def test_check_writable_rejects_before_work(tmp_path: Path) -> None:
    from planner._files import check_writable, check_writable_dir
    from planner.errors import OutputFileError

    (tmp_path / "f").write_text("x")
    check_writable(tmp_path / "new" / "deeper" / "plan.json")  # missing folders: created later
    assert not (tmp_path / "new").exists()
    for bad in (tmp_path, tmp_path / "f" / "x.json", Path("/dev/full"), Path("/proc/x.json")):
        with pytest.raises(OutputFileError):
            check_writable(bad)
    with pytest.raises(OutputFileError, match="not a folder"):
        check_writable_dir(tmp_path / "f")
    assert check_writable_dir(tmp_path / "sim") == tmp_path / "sim"
